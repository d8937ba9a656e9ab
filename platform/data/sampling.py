"""Fixed-length sequence sampling for replay, batch-major ``(B, T, ...)``.

Sequences never cross episode boundaries: a sequence of length T is a window
``[s, s + T)`` inside one episode, so the stored ``is_first`` is already
correct (True only where a window starts at the episode's frame 0). Episodes
shorter than T frames are skipped. Every window of every eligible episode is
equally likely, so long episodes are sampled in proportion to their windows.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from simreal import constants as C


def sample_sequences(
    episodes: Sequence[Mapping[str, np.ndarray]],
    batch: int,
    length: int,
    rng: np.random.Generator,
    keys: Iterable[str] | None = None,
) -> dict[str, np.ndarray]:
    """Draw ``batch`` windows of ``length`` consecutive frames, uniformly over all in-episode windows.

    Args:
        episodes: episode dicts as returned by ``EpisodeDataset.load_episode``.
        batch: B, number of sequences.
        length: T, frames per sequence.
        rng: source of randomness (same generator state, same batch).
        keys: which per-frame keys to return (default: all keys of the first episode).

    Returns:
        ``{key: array (B, T, ...)}``, including ``episode_index`` and
        ``frame_index`` when present so each sequence can be traced.
    """
    if batch <= 0 or length <= 0:
        raise ValueError(f"batch, length: expected positive integers, got batch={batch}, length={length}")
    if not episodes:
        raise ValueError("episodes: expected at least one episode, got none")
    lengths = np.array([len(ep[C.KEY_IS_FIRST]) for ep in episodes], np.int64)
    windows = np.maximum(lengths - length + 1, 0)  # valid start positions per episode
    total = int(windows.sum())
    if total == 0:
        raise ValueError(f"length: no episode has at least {length} frames (longest has {int(lengths.max())}); shorter episodes are skipped")
    keys = list(episodes[0]) if keys is None else list(keys)
    draws = rng.integers(0, total, size=batch)
    ends = np.cumsum(windows)
    which = np.searchsorted(ends, draws, side="right")  # (B,) episode of each draw
    starts = draws - (ends[which] - windows[which])  # (B,) start frame within that episode
    out = {}
    for key in keys:
        out[key] = np.stack([episodes[e][key][s : s + length] for e, s in zip(which, starts)])  # (B, T, ...)
    B, T = out[keys[0]].shape[:2]
    assert (B, T) == (batch, length), f"sampled {(B, T)}, expected {(batch, length)}"
    return out
