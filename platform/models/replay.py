"""Episode replay: bounded by stored frames, oldest episodes evicted, sequences sampled across episodes.

Episodes follow the dataset frame convention (constants.py): an episode of N
env steps is N + 1 frames; frame 0 has is_first = True and a zero action and
reward; frame t holds o_t, a_{t-1} and r_t; the last frame has is_last = True
and is_terminal = True if the episode terminated.

Sequences of k frames are cut from the concatenation of the stored episodes
(oldest to newest), so short episodes (an early out-of-area termination)
still contribute; where a window crosses into the next episode, its is_first
frame resets the RSSM state (DreamerV3's approach).

Episodes are kept as dicts of numpy arrays and saved one ``.npz`` file per
episode, each written once, atomically, so a checkpoint only lists episode ids.
"""

from __future__ import annotations

import bisect
import io
import json
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

from simreal.constants import KEY_ACTION, KEY_IMAGE, KEY_IS_FIRST, KEY_IS_LAST, KEY_IS_TERMINAL, KEY_REWARD

from .checkpoint import atomic_write_bytes

EPISODE_KEYS = ("image", KEY_ACTION, KEY_REWARD, KEY_IS_FIRST, KEY_IS_LAST, KEY_IS_TERMINAL)
_DTYPES = {"image": np.uint8, KEY_ACTION: np.float32, KEY_REWARD: np.float32, KEY_IS_FIRST: bool, KEY_IS_LAST: bool,
           KEY_IS_TERMINAL: bool}


def episode_from_dataset(frames: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Thin adapter from a dataset episode (LeRobot keys, e.g. ``observation.images.front``) to replay keys.

    Accepts either the replay key ``image`` or the dataset key ``observation.images.front``; other keys
    are dropped.
    """
    out = {}
    for key in EPISODE_KEYS:
        if key == "image" and "image" not in frames and KEY_IMAGE in frames:
            out[key] = np.asarray(frames[KEY_IMAGE])
        elif key in frames:
            out[key] = np.asarray(frames[key])
        else:
            raise ValueError(f"episode lacks key {key!r}; it has {sorted(frames)}")
    return out


def validate_episode(episode: Mapping[str, np.ndarray], action_dim: int | None = None) -> dict[str, np.ndarray]:
    """Check keys, dtypes, lengths and the frame convention; return a clean copy with the replay dtypes."""
    missing = [k for k in EPISODE_KEYS if k not in episode]
    if missing:
        raise ValueError(f"episode lacks keys {missing}; it has {sorted(episode)}")
    ep = {k: np.asarray(episode[k]).astype(_DTYPES[k], copy=False) for k in EPISODE_KEYS}
    n = len(ep["image"])
    for k, v in ep.items():
        if len(v) != n:
            raise ValueError(f"episode key {k!r} has {len(v)} frames, image has {n}")
    if n < 2:
        raise ValueError(f"episode has {n} frames; at least 2 (reset + one step) are needed")
    if ep["image"].ndim != 4 or ep["image"].shape[-1] != 3:
        raise ValueError(f"episode image must be uint8 (N, H, W, 3), got shape {ep['image'].shape}")
    if ep[KEY_ACTION].ndim != 2 or (action_dim is not None and ep[KEY_ACTION].shape[1] != action_dim):
        raise ValueError(f"episode action must be (N, {action_dim}), got shape {ep[KEY_ACTION].shape}")
    for k in (KEY_REWARD, KEY_IS_FIRST, KEY_IS_LAST, KEY_IS_TERMINAL):
        if ep[k].shape != (n,):
            raise ValueError(f"episode {k!r} must be ({n},), got shape {ep[k].shape}")
    if not ep[KEY_IS_FIRST][0] or ep[KEY_IS_FIRST][1:].any():
        raise ValueError("episode is_first must be True at frame 0 only")
    if not ep[KEY_IS_LAST][-1] or ep[KEY_IS_LAST][:-1].any():
        raise ValueError("episode is_last must be True at the last frame only")
    if ep[KEY_IS_TERMINAL][:-1].any():
        raise ValueError("episode is_terminal may only be True at the last frame")
    if np.abs(ep[KEY_ACTION][0]).max() > 0 or ep[KEY_REWARD][0] != 0:
        raise ValueError("episode frame 0 must have a zero action and zero reward")
    return ep


class Replay:
    """Bounded episode store. ``capacity_steps`` counts stored frames (N + 1 per N-step episode)."""

    def __init__(self, capacity_steps: int, seed: int = 0, action_dim: int | None = None):
        if capacity_steps <= 0:
            raise ValueError(f"Replay capacity_steps must be > 0, got {capacity_steps=}")
        self.capacity_steps = capacity_steps
        self.action_dim = action_dim
        self.rng = np.random.default_rng(seed)
        self._episodes: list[dict[str, np.ndarray]] = []
        self._ids: list[int] = []
        self._starts: list[int] = []  # global frame index of each episode's frame 0 in the concatenation
        self._num_steps = 0
        self._next_id = 0
        self._index_cache: dict[Any, np.ndarray] = {}  # index arrays derived from the contents; cleared on change

    # ----- contents ----------------------------------------------------------------------------------------------
    @property
    def num_steps(self) -> int:
        """Stored frames."""
        return self._num_steps

    @property
    def num_episodes(self) -> int:
        return len(self._episodes)

    @property
    def episode_ids(self) -> list[int]:
        return list(self._ids)

    def iter_episodes(self) -> Iterator[dict[str, np.ndarray]]:
        """The stored episodes, oldest first (the arrays themselves: do not modify them)."""
        return iter(self._episodes)

    def add_episode(self, episode: Mapping[str, np.ndarray], episode_id: int | None = None) -> int:
        """Store one episode (validated); evict the oldest while over capacity. Returns its id."""
        ep = validate_episode(episode, self.action_dim)
        if self.action_dim is None:
            self.action_dim = ep[KEY_ACTION].shape[1]
        eid = self._next_id if episode_id is None else int(episode_id)
        self._next_id = max(self._next_id, eid + 1)
        self._episodes.append(ep)
        self._ids.append(eid)
        self._num_steps += len(ep["image"])
        while self._num_steps > self.capacity_steps and len(self._episodes) > 1:
            old = self._episodes.pop(0)
            self._ids.pop(0)
            self._num_steps -= len(old["image"])
        self._reindex()
        return eid

    def ingest(self, episodes: Iterable[Mapping[str, np.ndarray]]) -> int:
        """Add dataset episodes (dataset or replay keys, see :func:`episode_from_dataset`); returns how many."""
        count = 0
        for frames in episodes:
            self.add_episode(episode_from_dataset(frames))
            count += 1
        return count

    def _reindex(self) -> None:
        self._starts = list(np.cumsum([0] + [len(e["image"]) for e in self._episodes[:-1]]).tolist())
        self._index_cache = {}

    def _window(self, start: int, length: int) -> dict[str, np.ndarray]:
        """Frames [start, start + length) of the concatenation of the stored episodes."""
        idx = bisect.bisect_right(self._starts, start) - 1
        offset = start - self._starts[idx]
        pieces: list[dict[str, np.ndarray]] = []
        remaining = length
        while remaining > 0:
            ep = self._episodes[idx]
            take = min(remaining, len(ep["image"]) - offset)
            pieces.append({k: v[offset: offset + take] for k, v in ep.items()})
            remaining -= take
            idx, offset = idx + 1, 0
        if len(pieces) == 1:
            return pieces[0]
        return {k: np.concatenate([p[k] for p in pieces]) for k in EPISODE_KEYS}

    # ----- sampling ----------------------------------------------------------------------------------------------
    def sample_sequences(self, batch: int, seq_len: int, reward_priority: float = 0.0,
                         priority_quantile: float = 0.98) -> dict[str, np.ndarray]:
        """``batch`` windows of ``seq_len`` frames: dict of (B, T, ...) arrays.

        Windows start uniformly over start frames, except ``round(batch * reward_priority)`` of them (the first
        rows), each drawn to contain one of the high-reward frames (:meth:`high_reward_frames`), the frame chosen
        uniformly among those and its position in the window uniformly. The heads' targets (reward, next state
        given state and action) do not depend on how often a state is drawn, so no importance weights; what
        changes is how often the high-reward states are fitted and start imagined rollouts. 0 (the default, the
        paper's uniform sampling) draws exactly the uniform stream.
        """
        if self._num_steps < seq_len:
            raise ValueError(f"replay holds {self._num_steps} frames, fewer than seq_len={seq_len}")
        last_start = self._num_steps - seq_len
        num_high = int(round(batch * reward_priority))
        starts = self.rng.integers(0, last_start + 1, size=batch - num_high)
        if num_high:
            candidates = self.high_reward_frames(priority_quantile)
            frames = candidates[self.rng.integers(0, len(candidates), size=num_high)]
            earliest, latest = np.maximum(frames - seq_len + 1, 0), np.minimum(frames, last_start)
            starts = np.concatenate([earliest + self.rng.integers(0, latest - earliest + 1), starts])
        windows = [self._window(int(s), seq_len) for s in starts]
        return {k: np.stack([w[k] for w in windows]) for k in EPISODE_KEYS}

    def high_reward_frames(self, quantile: float) -> np.ndarray:
        """Global indices of the stored frames whose reward is at least the ``quantile`` of all stored rewards
        (never empty; cached until the contents change)."""
        key = ("reward_quantile", quantile)
        frames = self._index_cache.get(key)
        if frames is None:
            rewards = np.concatenate([e[KEY_REWARD] for e in self._episodes])
            frames = np.flatnonzero(rewards >= np.quantile(rewards, quantile))
            self._index_cache[key] = frames
        return frames

    def sample_nstep(self, batch: int, n_step: int, discount: float) -> dict[str, np.ndarray]:
        """n-step transitions for DrQ-v2, never crossing an episode boundary.

        A start frame s is any frame that is not an episode's last. The return is
        sum_{j=1..m} discount^{j-1} r_{s+j} with m = min(n, frames left in the
        episode); ``discount`` out is discount^m, or 0 when frame s+m is terminal.
        Returns image (B, H, W, 3), action (B, A) = a_s (stored at frame s+1),
        reward (B,), discount (B,), next_image (B, H, W, 3).
        """
        valid = self._index_cache.get(n_step)
        if valid is None:
            is_last = np.concatenate([e[KEY_IS_LAST] for e in self._episodes])
            valid = np.flatnonzero(~is_last)
            self._index_cache[n_step] = valid
        if len(valid) == 0:
            raise ValueError("replay holds no transitions")
        starts = valid[self.rng.integers(0, len(valid), size=batch)]
        images, next_images, actions, rewards, discounts = [], [], [], [], []
        for s in starts:
            idx = bisect.bisect_right(self._starts, int(s)) - 1
            ep = self._episodes[idx]
            t = int(s) - self._starts[idx]
            m = min(n_step, len(ep["image"]) - 1 - t)
            r = ep[KEY_REWARD][t + 1: t + 1 + m]
            rewards.append(float(np.sum(r * discount ** np.arange(m))))
            discounts.append(0.0 if ep[KEY_IS_TERMINAL][t + m] else discount**m)
            images.append(ep["image"][t])
            next_images.append(ep["image"][t + m])
            actions.append(ep[KEY_ACTION][t + 1])
        return {"image": np.stack(images), "next_image": np.stack(next_images), "action": np.stack(actions),
                "reward": np.asarray(rewards, np.float32), "discount": np.asarray(discounts, np.float32)}

    # ----- persistence -------------------------------------------------------------------------------------------
    def save(self, directory: Path) -> dict[str, Any]:
        """Write every episode not yet on disk as ``ep_{id:08d}.npz`` (atomically); return the manifest.

        The manifest (ids, step count, sampler RNG state) goes into the checkpoint;
        files of evicted episodes are removed by :meth:`prune` once the checkpoint
        that no longer lists them is in place.
        """
        directory.mkdir(parents=True, exist_ok=True)
        for eid, ep in zip(self._ids, self._episodes):
            path = directory / f"ep_{eid:08d}.npz"
            if not path.exists():
                buffer = io.BytesIO()
                np.savez(buffer, **ep)
                atomic_write_bytes(path, buffer.getvalue())
        return {"episode_ids": list(self._ids), "num_steps": self._num_steps, "next_id": self._next_id,
                "capacity_steps": self.capacity_steps, "rng_state": json.dumps(self.rng.bit_generator.state)}

    @staticmethod
    def prune(directory: Path, keep_ids: Iterable[int]) -> None:
        """Delete episode files in ``directory`` whose id is not in ``keep_ids``."""
        keep = set(int(i) for i in keep_ids)
        for path in directory.glob("ep_*.npz"):
            if int(path.stem[3:]) not in keep:
                path.unlink(missing_ok=True)

    @classmethod
    def load(cls, directory: Path, manifest: Mapping[str, Any], action_dim: int | None = None) -> "Replay":
        """Rebuild the replay a checkpoint manifest describes; a missing episode file raises naming it."""
        replay = cls(int(manifest["capacity_steps"]), action_dim=action_dim)
        for eid in manifest["episode_ids"]:
            path = directory / f"ep_{int(eid):08d}.npz"
            if not path.exists():
                raise FileNotFoundError(f"replay episode file missing: {path}")
            with np.load(path) as data:
                ep = {k: data[k] for k in EPISODE_KEYS}
            replay._episodes.append(validate_episode(ep, action_dim))
            replay._ids.append(int(eid))
            replay._num_steps += len(ep["image"])
        replay._next_id = int(manifest["next_id"])
        replay._reindex()
        if replay._num_steps != int(manifest["num_steps"]):
            raise ValueError(f"replay in {directory} has {replay._num_steps} frames, manifest says {manifest['num_steps']}")
        replay.rng.bit_generator.state = json.loads(manifest["rng_state"])
        return replay
