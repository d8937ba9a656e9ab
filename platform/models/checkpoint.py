"""Atomic checkpoints: tmp file + fsync + os.replace, a ``latest.json`` pointer, replay episodes beside them.

Layout of a run directory::

    config.json                     resolved config and train args
    checkpoints/ckpt_{step}.pt      state_dicts, optimizer states, counters, RNG states, replay manifest
    checkpoints/latest.json         {"file": "ckpt_{step}.pt", "step": step}, replaced atomically
    replay/ep_{id}.npz              one file per stored episode, written once
    snapshots/ckpt_{step}.pt        copies of earlier checkpoints, kept (``loop.keep_checkpoint_every_episodes``)

A kill at any point leaves ``latest.json`` naming a complete checkpoint whose
replay episodes all exist: new episode files and the checkpoint are written
first, the pointer is replaced next, and only then are older checkpoints and
evicted episode files deleted.

A snapshot is the run at an earlier point, for ``simreal evaluate --checkpoint`` and the diagnosis scripts; runs
resume only from ``latest.json``. Its replay manifest names the episodes stored when it was written, which are
still on disk unless the replay has since evicted them (beyond ``loop.replay_capacity_steps``).
"""

from __future__ import annotations

import dataclasses
import io
import json
from pathlib import Path
from typing import Any

import torch

from simreal.data.meta import first_difference
from simreal.fsio import atomic_write_bytes, atomic_write_text

CHECKPOINT_DIR = "checkpoints"
REPLAY_DIR = "replay"
LATEST = "latest.json"
SNAPSHOT_DIR = "snapshots"


def save_checkpoint(run_dir: Path, step: int, payload: dict[str, Any], snapshot: bool = False) -> Path:
    """Write ``payload`` (torch-serialisable) as the checkpoint for ``step`` and point ``latest.json`` at it; with
    ``snapshot``, also keep a copy as ``snapshots/ckpt_{step}.pt``, which later checkpoints leave in place."""
    ckpt_dir = Path(run_dir) / CHECKPOINT_DIR
    name = f"ckpt_{step:010d}.pt"
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    atomic_write_bytes(ckpt_dir / name, buffer.getvalue())
    atomic_write_text(ckpt_dir / LATEST, json.dumps({"file": name, "step": step}))
    for old in ckpt_dir.glob("ckpt_*.pt"):
        if old.name != name:
            old.unlink(missing_ok=True)
    if snapshot:
        atomic_write_bytes(Path(run_dir) / SNAPSHOT_DIR / name, buffer.getbuffer())
    return ckpt_dir / name


def find_checkpoint(path: Path) -> Path | None:
    """The checkpoint file for a run directory (via latest.json), a checkpoints/ directory, or a .pt file."""
    path = Path(path)
    if path.is_file():
        return path
    for ckpt_dir in (path / CHECKPOINT_DIR, path):
        pointer = ckpt_dir / LATEST
        if pointer.exists():
            name = json.loads(pointer.read_text())["file"]
            target = ckpt_dir / name
            if not target.exists():
                raise FileNotFoundError(f"{pointer} names {name}, which does not exist")
            return target
    return None


def load_checkpoint(path: Path) -> dict[str, Any]:
    """Load the checkpoint that ``path`` designates (see :func:`find_checkpoint`); raises if there is none."""
    target = find_checkpoint(path)
    if target is None:
        raise FileNotFoundError(f"no checkpoint under {path} (expected {CHECKPOINT_DIR}/{LATEST} or a .pt file)")
    return torch.load(target, map_location="cpu", weights_only=False)


def run_dir_of(checkpoint_file: Path) -> Path:
    """The run directory that holds ``checkpoints/ckpt_*.pt`` or ``snapshots/ckpt_*.pt`` (its replay, config)."""
    checkpoint_file = Path(checkpoint_file)
    in_run = checkpoint_file.parent.name in (CHECKPOINT_DIR, SNAPSHOT_DIR)
    return checkpoint_file.parent.parent if in_run else checkpoint_file.parent


def default_eval_dir(checkpoint_file: Path) -> Path:
    """Where ``simreal evaluate`` writes eval.json and eval.md by default: the run directory for its latest
    checkpoint (or a loose .pt file's folder), ``snapshots/ckpt_{step}/`` for a snapshot, so that evaluating
    earlier points of a run never replaces the final evaluation or each other's."""
    checkpoint_file = Path(checkpoint_file)
    if checkpoint_file.parent.name == SNAPSHOT_DIR:
        return checkpoint_file.parent / checkpoint_file.stem
    return run_dir_of(checkpoint_file)


def env_camera(env: Any) -> dict[str, Any] | None:
    """The nominal camera ``env`` renders from, as plain JSON (``CameraSpec`` fields); None if it has none."""
    cam = getattr(getattr(env, "unwrapped", env), "camera", None)
    if cam is None or not dataclasses.is_dataclass(cam):
        return None
    return json.loads(json.dumps(dataclasses.asdict(cam)))


def check_same_camera(trained: dict[str, Any] | None, now: dict[str, Any] | None, source: str, env_id: str) -> None:
    """Refuse to run an image-only agent on images from another nominal camera than it was trained on.

    ``trained`` is the checkpoint's ``meta["camera"]`` (None for checkpoints that predate it: not checked).
    Reality's gap offsets the pose inside the bridge and is not a different nominal camera.
    """
    diff = None if trained is None or now is None else first_difference(trained, now, "camera")
    if diff is None:
        return
    path, old, new = diff
    raise ValueError(f"{source} was trained on images from a camera with {path}={old!r}, but {env_id} renders with "
                     f"{path}={new!r}: the agent sees only the image; use a checkpoint trained with this camera")
