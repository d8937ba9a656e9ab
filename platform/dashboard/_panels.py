"""The GUI of one client: pickers, filters, timeline, camera image, readouts, plots, error messages.

The panels only create and update widgets; :class:`~simreal.dashboard.app.ClientSession`
attaches the callbacks and owns the state. No widget takes a path: the
dataset and episode pickers are dropdowns whose labels map to indices in the
server's own catalog.
"""

from __future__ import annotations

import html
import math

import numpy as np
import viser

from simreal import constants as C

from simreal.dashboard._catalog import SORT_KEYS, EpisodeFilter, SortKey
from simreal.dashboard._episode import EpisodeView
from simreal.dashboard._plots import PlotPanel

NO_EPISODE = "(no episode matches the filter)"
SORT_LABELS: dict[str, SortKey] = {"index": "index", "return (high first)": "return", "length (long first)": "length"}
assert tuple(SORT_LABELS.values()) == SORT_KEYS
SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
STEP_BACK, PLAY, PAUSE, STEP_FWD = "◀ -1", "▶ play", "❚❚ pause", "+1 ▶"
TRANSPORT = (STEP_BACK, PLAY, PAUSE, STEP_FWD)
IMAGE_SCALE = 4
"""Upscaling of the 64x64 camera image of an unpaired episode."""
PAIR_IMAGE_SCALE = 3
"""Upscaling of each of the three tiles (sim, real, difference) of a pair."""


def _fmt(x: float, unit: str = "", digits: int = 1) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.{digits}f}{unit}"


def md_code(text: str) -> str:
    """``text`` as one inline markdown code span: shown literally, never parsed as markdown or HTML.

    viser renders markdown with raw HTML enabled and unsanitised, and the
    text shown here (paths, exception messages, dataset metadata) comes from
    files on disk. Inside a code span HTML is inert; backticks and line
    breaks, which could end the span, are replaced.
    """
    flat = " ".join(str(text).split()).replace("`", "'")
    return f"`{flat}`"


_MD_SPECIAL = "\\`*_{}[]()#+-.!|~"


def md_text(text: str) -> str:
    """``text`` escaped for markdown prose: HTML special characters as entities, markdown punctuation backslashed."""
    flat = " ".join(str(text).split())
    flat = html.escape(flat, quote=False)
    return "".join("\\" + ch if ch in _MD_SPECIAL else ch for ch in flat)


class ClientPanels:
    """Every widget of one client's control panel."""

    def __init__(self, client: viser.ClientHandle, dataset_labels: list[str], load_errors: list[str]) -> None:
        gui = client.gui
        self.gui = gui
        # No share button: it would open a public tunnel to this server (the dashboard serves localhost only).
        gui.configure_theme(control_width="large", dark_mode=False, show_logo=False, show_share_button=False)
        gui.add_markdown("**simreal dashboard**: episodes, cameras, arm and plots")
        self.load_errors = gui.add_markdown(self._errors_md(load_errors), visible=bool(load_errors))
        """Datasets that could not be opened at start-up (always visible while there are any)."""
        self.status = gui.add_markdown("", visible=False)
        """The latest problem with the selected dataset or episode, or hidden."""

        with gui.add_folder("Dataset and episode"):
            self.dataset = gui.add_dropdown("dataset", dataset_labels or ["(no dataset)"], hint="Datasets named on the command line")
            self.success_only = gui.add_checkbox("success only", False)
            self.out_of_area_only = gui.add_checkbox("out-of-area only", False)
            self.use_min_return = gui.add_checkbox("min return filter", False)
            self.min_return = gui.add_number("min return", 0.0, step=0.1)
            self.sort_by = gui.add_dropdown("sort by", list(SORT_LABELS))
            self.episode = gui.add_dropdown("episode", [NO_EPISODE], hint="Filtered and sorted episodes of the dataset")
            self.episode_summary = gui.add_markdown("")
        with gui.add_folder("Timeline"):
            self.frame = gui.add_slider("frame", min=0, max=1, step=1, initial_value=0)
            self.transport = gui.add_button_group("play", TRANSPORT)
            self.speed = gui.add_dropdown("speed", list(SPEEDS), initial_value="1x")
            self.readout = gui.add_markdown("")
        with gui.add_folder("Camera"):
            self.image = gui.add_image(np.zeros((64 * IMAGE_SCALE, 64 * IMAGE_SCALE, 3), np.uint8), label="camera", format="png")
            self.image_caption = gui.add_markdown("")
            self.divergence = gui.add_markdown("", visible=False)
        self.plots_folder = gui.add_folder("Plots")
        self.plots = PlotPanel(gui, self.plots_folder)

    # ------------------------------------------------------------------ reading controls

    def episode_filter(self) -> EpisodeFilter:
        """The filter and sort order the controls describe."""
        min_return = float(self.min_return.value) if self.use_min_return.value else None
        return EpisodeFilter(
            success_only=bool(self.success_only.value),
            out_of_area_only=bool(self.out_of_area_only.value),
            min_return=min_return,
            sort_by=SORT_LABELS.get(self.sort_by.value, "index"),
        )

    def speed_factor(self) -> float:
        return SPEEDS.get(self.speed.value, 1.0)

    # ------------------------------------------------------------------ messages

    @staticmethod
    def _errors_md(errors: list[str]) -> str:
        if not errors:
            return ""
        lines = "\n".join(f"- {md_code(e)}" for e in errors)
        return f"**Unreadable datasets** (the others are served):\n\n{lines}"

    def show_status(self, message: str | None) -> None:
        """Show a one-line problem in the page, or hide the status line."""
        if message:
            self.status.content = f"**Problem:** {md_code(message)}"
            self.status.visible = True
        else:
            self.status.visible = False

    # ------------------------------------------------------------------ episode

    def set_timeline(self, num_frames: int) -> None:
        """Range the slider over ``0 .. num_frames - 1`` (viser needs max > min, so a 1-frame episode gets 0..1)."""
        self.frame.max = max(1, num_frames - 1)

    def show_view(self, view: EpisodeView | None) -> None:
        """The parts of the page that change per episode (caption, plots)."""
        if view is None:
            self.image_caption.content = ""
            self.divergence.visible = False
            self.plots.set_view(None)
            return
        if view.paired:
            self.image_caption.content = "left: **sim** · middle: **reality** · right: |sim − real| ×4"
        else:
            h, w = view.main.arrays[C.KEY_IMAGE].shape[1:3]
            self.image_caption.content = f"{md_text(view.title)}: camera {w}×{h} px, shown ×{IMAGE_SCALE}"
        self.divergence.visible = view.paired
        self.plots.set_view(view)

    def show_frame(self, view: EpisodeView, t: int) -> None:
        """Image, readouts and plot markers of timeline frame ``t``."""
        self.image.image = view.camera_image(t, PAIR_IMAGE_SCALE if view.paired else IMAGE_SCALE)
        main = view.main
        i = main.clamp(t)
        flags = []
        if main.arrays[C.KEY_SUCCESS][i]:
            flags.append("success")
        if main.arrays[C.KEY_OUT_OF_AREA][i]:
            flags.append("out of area")
        ee = main.ee_pos(t)
        self.readout.content = (
            f"**{md_text(view.title)}** frame {t} / {view.num_frames - 1}  \n"
            f"reward {_fmt(float(main.reward()[i]), digits=3)} · return {_fmt(float(main.return_to_date()[i]), digits=2)}"
            f"{' · ' + ', '.join(flags) if flags else ''}  \n"
            f"EE ({ee[0]:.3f}, {ee[1]:.3f}, {ee[2]:.3f}) m · EE-goal {_fmt(float(main.ee_goal_mm()[i]), ' mm')}"
            + "".join(f"  \n{md_code(n)}" for n in view.notes)
        )
        if view.divergence is not None:
            d = view.divergence
            self.divergence.content = (
                f"**sim vs reality** at frame {t}: EE Δ {_fmt(float(d.ee_mm[t]), ' mm')} · "
                f"cube Δ {_fmt(float(d.cube_mm[t]), ' mm')} · image MAD {_fmt(float(d.image_mad[t]), digits=2)} / 255"
            )
        self.plots.set_frame(t)
