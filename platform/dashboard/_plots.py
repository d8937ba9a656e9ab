"""uPlot charts of one episode (viser ``gui.add_uplot``) with a marker at the current frame.

uPlot has no persistent "current x" cursor that the server can set, so each
chart carries one extra series, ``now``, that is NaN everywhere except at
the current frame, drawn as a large point with no line. Moving through time
only swaps that series; the other arrays are built once per episode.

Every y scale gets a fixed range computed here from the finite data. viser
sends the series as Float64Arrays, where a gap can only be NaN, and NaN
poisons uPlot's automatic ranging (its min / max skip null, not NaN), which
would leave the chart empty. With a fixed range, NaN points are simply not
drawn (canvas ignores NaN coordinates).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import viser
import viser.uplot as uplot

from simreal.dashboard._episode import EpisodeView

PLOT_HEIGHT_PX = 150
PLOT_PADDING_PX = (10, 24, 0, 0)
"""Top, right, bottom, left: room above the plot for the topmost y tick label."""
TRACK_COLORS = {"episode": "#1c7ed6", "real": "#1c7ed6", "sim": "#4dabf7"}
ACTION_COLORS = ("#1c7ed6", "#37b24d", "#f59f00")
MARKER_COLOR = "#e03131"
ACTION_NAMES = ("a_x", "a_y", "a_z")


@dataclasses.dataclass
class _Chart:
    """One chart's fixed arrays; the marker follows ``ys[marker_of]``."""

    title: str
    x: np.ndarray
    ys: list[np.ndarray]
    series: list[uplot.Series]
    marker_of: int = 0
    axes: tuple[uplot.Axis, ...] | None = None
    handle: viser.GuiUplotHandle | None = None

    def fixed_scales(self) -> dict[str, uplot.Scale]:
        """x over the frames, and each y scale locked to its series' finite range (see the module docstring)."""
        scales: dict[str, uplot.Scale] = {"x": uplot.Scale(time=False, auto=False, range=(0.0, float(max(1, len(self.x) - 1))))}
        by_scale: dict[str, list[np.ndarray]] = {}
        for y, series in zip(self.ys, self.series):
            by_scale.setdefault(series.get("scale", "y"), []).append(y)
        for key, ys in by_scale.items():
            scales[key] = uplot.Scale(auto=False, range=value_range(ys))
        return scales

    def data(self, t: int) -> tuple[np.ndarray, ...]:
        marker = np.full(len(self.x), np.nan)
        if 0 <= t < len(self.x):
            marker[t] = self.ys[self.marker_of][t]
        return (self.x, *self.ys, marker)


def _line(label: str, color: str, *, dash: bool = False, scale: str | None = None) -> uplot.Series:
    s = uplot.Series(label=label, stroke=color, width=1.5)
    if dash:
        s["dash"] = [6, 4]
    if scale:
        s["scale"] = scale
    return s


def _marker(scale: str | None = None) -> uplot.Series:
    s = uplot.Series(label="now", stroke=MARKER_COLOR, width=0, points=uplot.Series_Points(show=True, size=9, fill=MARKER_COLOR, stroke=MARKER_COLOR))
    if scale:
        s["scale"] = scale
    return s


def value_range(arrays: list[np.ndarray], pad_fraction: float = 0.06) -> tuple[float, float]:
    """A ``(lo, hi)`` y range covering the finite values of ``arrays`` with a margin; (0, 1) when there are none."""
    finite = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)
    if finite.size == 0:
        return (0.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    pad = (hi - lo) * pad_fraction if hi > lo else max(abs(lo) * 0.1, 0.5)
    return (lo - pad, hi + pad)


def _pad(y: np.ndarray, n: int) -> np.ndarray:
    """``y`` as float64 of length ``n``, NaN past its end (a track shorter than the timeline)."""
    out = np.full(n, np.nan)
    out[: min(n, len(y))] = y[:n]
    return out


def charts_for(view: EpisodeView) -> list[_Chart]:
    """The charts of one episode: reward, return to date, distances, actions, and the sim/real divergence of a pair."""
    n = view.num_frames
    x = np.arange(n, dtype=np.float64)
    tracks = view.tracks

    def per_track(title: str, fn) -> _Chart:  # type: ignore[no-untyped-def]
        ys = [_pad(fn(tr), n) for tr in tracks]
        series = [_line(tr.name if view.paired else title, TRACK_COLORS[tr.name], dash=tr.name == "sim") for tr in tracks]
        return _Chart(title, x, ys, series)

    charts = [
        per_track("reward", lambda tr: tr.reward()),
        per_track("return to date", lambda tr: tr.return_to_date()),
    ]
    dist = per_track("EE-goal distance (mm)", lambda tr: tr.ee_goal_mm())
    cube_goal = view.main.cube_goal_mm()
    if np.any(np.isfinite(cube_goal)):
        dist.ys.append(_pad(cube_goal, n))
        dist.series.append(_line(f"cube-goal{' (real)' if view.paired else ''}", "#ae3ec9"))
    charts.append(dist)
    actions = view.main.actions()
    charts.append(
        _Chart(
            "action (normalised)",
            x,
            [_pad(actions[:, i], n) for i in range(actions.shape[1])],
            [_line(ACTION_NAMES[i], ACTION_COLORS[i]) for i in range(actions.shape[1])],
        )
    )
    if view.divergence is not None:
        d = view.divergence
        ys = [d.ee_mm]
        series = [_line("EE mm", "#1c7ed6", scale="mm")]
        if np.any(np.isfinite(d.cube_mm)):
            ys.append(d.cube_mm)
            series.append(_line("cube mm", "#ae3ec9", scale="mm"))
        ys.append(d.image_mad)
        series.append(_line("image MAD", "#f59f00", scale="mad"))
        charts.append(
            _Chart(
                "sim vs real divergence",
                x,
                ys,
                series,
                axes=(uplot.Axis(), uplot.Axis(scale="mm"), uplot.Axis(scale="mad", side=1, grid=uplot.Axis_Grid(show=False))),
            )
        )
    return charts


class PlotPanel:
    """The charts inside one client's "Plots" folder; rebuilt per episode, marker moved per frame."""

    def __init__(self, gui: viser.GuiApi, folder: viser.GuiFolderHandle) -> None:
        self._gui = gui
        self._folder = folder
        self._charts: list[_Chart] = []

    def set_view(self, view: EpisodeView | None, t: int = 0) -> None:
        """Replace the charts with those of ``view`` (none for None)."""
        for c in self._charts:
            if c.handle is not None:
                c.handle.remove()
        self._charts = [] if view is None else charts_for(view)
        with self._folder:
            for i, c in enumerate(self._charts):
                scale = c.series[c.marker_of].get("scale")
                c.handle = self._gui.add_uplot(
                    c.data(t),
                    (uplot.Series(label="frame"), *c.series, _marker(scale)),
                    title=c.title,
                    scales=c.fixed_scales(),
                    axes=c.axes,
                    height=PLOT_HEIGHT_PX,
                    padding=PLOT_PADDING_PX,
                    order=float(i),
                )

    def set_frame(self, t: int) -> None:
        """Move every chart's marker to frame ``t``."""
        for c in self._charts:
            if c.handle is not None:
                c.handle.data = c.data(t)

    def marker_frames(self) -> list[int]:
        """The frame each chart's marker is at (-1 where it is hidden); for tests."""
        out = []
        for c in self._charts:
            marker = c.handle.data[-1] if c.handle is not None else np.array([])
            hits = np.flatnonzero(np.isfinite(marker))
            out.append(int(hits[0]) if len(hits) else -1)
        return out
