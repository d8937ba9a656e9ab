"""Feature statistics: per episode (stored in the episodes index) and aggregated (meta/stats.json).

Per-episode stats are ``min``, ``max``, ``mean``, ``std`` (population) and
``count``, each an array over the feature's dimensions. NaN values (e.g.
``cube_pos_true`` in tasks without a cube) are left out, so ``count`` is the
number of finite values per dimension. Images get per-channel stats on the
[0, 1] scale with shape (3, 1, 1), as LeRobot stores them.

Because per-episode stats live in the episodes index (the commit point),
``stats.json`` can always be recomputed exactly from committed episodes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from simreal.data._schema import FrameField

STAT_NAMES = ("min", "max", "mean", "std", "count")
EpisodeStats = dict[str, dict[str, np.ndarray]]  # key -> stat name -> (D,) float64


def stat_shape(f: FrameField) -> tuple[int, ...]:
    """Shape of each statistic in stats.json: (C, 1, 1) for images, (D,) for vectors, (1,) for scalars."""
    if f.is_video:
        return (f.shape[-1], 1, 1)
    return f.shape if f.shape else (1,)


def _as_rows(f: FrameField, values: np.ndarray) -> np.ndarray:
    """Reshape an episode's array to ``(samples, dims)`` float64 for reduction."""
    if f.is_video:
        return values.reshape(-1, f.shape[-1]).astype(np.float64) / 255.0
    return values.reshape(values.shape[0], -1).astype(np.float64)


def _image_stats(images: np.ndarray) -> dict[str, np.ndarray]:
    """Exact per-channel stats of uint8 ``(..., C)`` pixels on the [0, 1] scale, from 256-bin histograms.

    A histogram pass is ~6x faster than float reductions over every pixel,
    and integer moments make mean and std exact.
    """
    pixels = images.reshape(-1, images.shape[-1])
    hist = np.stack([np.bincount(pixels[:, c], minlength=256) for c in range(pixels.shape[1])]).astype(np.int64)  # (C, 256)
    levels = np.arange(256, dtype=np.int64)
    n = hist.sum(axis=1)  # (C,)
    s1 = hist @ levels
    s2 = hist @ (levels * levels)
    mean = s1 / n
    var = np.maximum(s2 / n - mean**2, 0.0)
    nonzero = hist > 0
    lo = nonzero.argmax(axis=1)
    hi = 255 - nonzero[:, ::-1].argmax(axis=1)
    return {"min": lo / 255.0, "max": hi / 255.0, "mean": mean / 255.0, "std": np.sqrt(var) / 255.0, "count": n.astype(np.float64)}


def compute_episode_stats(fields: Mapping[str, FrameField], arrays: Mapping[str, np.ndarray]) -> EpisodeStats:
    """Stats of one episode's arrays for every field in ``fields``."""
    out: EpisodeStats = {}
    for key, f in fields.items():
        if f.is_video and len(arrays[key]):
            out[key] = _image_stats(np.asarray(arrays[key]))
            continue
        rows = _as_rows(f, np.asarray(arrays[key]))
        if not f.allow_nan:  # validated finite on write: plain reductions
            out[key] = {
                "min": rows.min(axis=0),
                "max": rows.max(axis=0),
                "mean": rows.mean(axis=0),
                "std": rows.std(axis=0),
                "count": np.full(rows.shape[1], float(rows.shape[0])),
            }
            continue
        finite = np.isfinite(rows)
        count = finite.sum(axis=0).astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            masked = np.where(finite, rows, 0.0)
            mean = masked.sum(axis=0) / count
            var = (np.where(finite, rows - mean, 0.0) ** 2).sum(axis=0) / count
            lo = np.where(finite, rows, np.inf).min(axis=0, initial=np.inf)
            hi = np.where(finite, rows, -np.inf).max(axis=0, initial=-np.inf)
        empty = count == 0
        nan = np.full_like(mean, np.nan)
        out[key] = {
            "min": np.where(empty, nan, lo),
            "max": np.where(empty, nan, hi),
            "mean": np.where(empty, nan, mean),
            "std": np.where(empty, nan, np.sqrt(np.maximum(var, 0.0))),
            "count": count,
        }
    return out


def aggregate_stats(fields: Mapping[str, FrameField], per_episode: Sequence[EpisodeStats]) -> EpisodeStats:
    """Combine per-episode stats into dataset stats (exact pooled mean and variance)."""
    out: EpisodeStats = {}
    for key in fields:
        eps = [e[key] for e in per_episode if key in e]
        if not eps:
            continue
        n = np.stack([e["count"] for e in eps])  # (E, D)
        m = np.stack([e["mean"] for e in eps])
        s = np.stack([e["std"] for e in eps])
        has = n > 0
        total = n.sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(has, n * m, 0.0).sum(axis=0) / total
            var = np.where(has, n * (s**2 + (m - mean) ** 2), 0.0).sum(axis=0) / total
        lo = np.where(has, np.stack([e["min"] for e in eps]), np.inf).min(axis=0)
        hi = np.where(has, np.stack([e["max"] for e in eps]), -np.inf).max(axis=0)
        empty = total == 0
        out[key] = {
            "min": np.where(empty, np.nan, lo),
            "max": np.where(empty, np.nan, hi),
            "mean": np.where(empty, np.nan, mean),
            "std": np.where(empty, np.nan, np.sqrt(np.maximum(var, 0.0))),
            "count": total,
        }
    return out


def stats_to_json(fields: Mapping[str, FrameField], stats: EpisodeStats, num_frames: int) -> dict[str, Any]:
    """stats.json content: nested lists in :func:`stat_shape`, NaN written as null.

    ``count`` is ``[num_frames]`` as in LeRobot; fields that may hold NaN also
    get ``simreal.finite_count``, the number of finite values per dimension.
    """

    def listify(a: np.ndarray) -> Any:
        return [listify(x) for x in a] if a.ndim else (None if not np.isfinite(a) else float(a))

    doc: dict[str, Any] = {}
    for key, per_stat in stats.items():
        shape = stat_shape(fields[key])
        doc[key] = {}
        for name in STAT_NAMES:
            values = per_stat[name].reshape(shape)
            if name == "count":
                doc[key][name] = [int(num_frames)]
                if fields[key].allow_nan:
                    doc[key]["simreal.finite_count"] = [int(c) for c in per_stat[name]]
            else:
                doc[key][name] = listify(values)
    return doc
