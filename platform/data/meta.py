"""Dataset-level metadata: which world, task, env and gap produced the episodes.

Stored in info.json under the ``"simreal"`` key. Everything is plain JSON, and
floats survive the round trip exactly (``json`` writes the shortest repr that
parses back to the same double).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from simreal import constants as C

ROBOT_TYPE = "franka_panda"
SIMREAL_FORMAT_VERSION = 1  # version of the "simreal" block in info.json


def installed_simreal_version() -> str:
    """The installed simreal distribution's version, or ``"0+unknown"`` when run from an uninstalled tree."""
    try:
        return importlib.metadata.version("simreal")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


def to_plain_json(value: Any, field_name: str) -> Any:
    """Return ``value`` as plain JSON data (dict / list / str / int / float / bool / None).

    Dataclasses become dicts, tuples become lists, numpy scalars become Python
    numbers. NaN and infinity are refused (JSON has no spelling for them, and
    NaN != NaN would break the equality check between appends).
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)

    def bad(obj: Any) -> None:
        raise ValueError(f"{field_name}: value {obj!r} is not plain JSON (expected dict, list, str, int, float, bool or None)")

    def check(obj: Any) -> None:
        if isinstance(obj, float) and not math.isfinite(obj):
            raise ValueError(f"{field_name}: non-finite float {obj!r}; expected a finite number")
        if isinstance(obj, dict):
            for k, v in obj.items():
                if not isinstance(k, str):
                    raise ValueError(f"{field_name}: key {k!r} is not a string")
                check(v)
        elif isinstance(obj, list):
            for v in obj:
                check(v)

    def default(obj: Any) -> Any:
        if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "shape", None) == ():
            return obj.item()  # numpy scalar
        if hasattr(obj, "tolist") and callable(obj.tolist):
            return obj.tolist()  # numpy array
        if isinstance(obj, Mapping):
            return dict(obj)
        bad(obj)

    plain = json.loads(json.dumps(value, default=default, allow_nan=True))
    check(plain)
    return plain


def first_difference(old: Any, new: Any, path: str) -> tuple[str, Any, Any] | None:
    """The first place two JSON values differ as ``(path, old, new)``, or None when equal.

    ``path`` uses subscript syntax, e.g. ``gap['joint_damping'][0]``. Types
    matter: ``1`` and ``1.0`` differ, because they round-trip differently.
    """
    if isinstance(old, dict) and isinstance(new, dict):
        for k in list(old) + [k for k in new if k not in old]:
            if k not in old or k not in new:
                return (f"{path}[{k!r}]", old.get(k, "<absent>"), new.get(k, "<absent>"))
            diff = first_difference(old[k], new[k], f"{path}[{k!r}]")
            if diff:
                return diff
        return None
    if isinstance(old, list) and isinstance(new, list):
        if len(old) != len(new):
            return (f"{path} length", len(old), len(new))
        for i, (a, b) in enumerate(zip(old, new)):
            diff = first_difference(a, b, f"{path}[{i}]")
            if diff:
                return diff
        return None
    if type(old) is not type(new) or old != new:
        return (path, old, new)
    return None


@dataclass(frozen=True)
class DatasetMeta:
    """What produced a dataset. Written once at creation, checked on every append.

    Appending is refused when ``world``, ``task``, ``env_id``, ``gap`` or
    ``camera`` differ from the dataset's. ``policy`` and ``seeds`` may differ between
    writers; each episode row records its own policy and reset seed.
    """

    world: str
    """``"sim"`` or ``"real"`` (see :data:`simreal.constants.WORLDS`)."""
    task: str
    """Task name, e.g. ``"reach"``; also the dataset's single LeRobot task string."""
    env_id: str
    """Gymnasium id, e.g. ``"simreal/Reach-real-v0"``."""
    gap: Mapping[str, Any] = field(default_factory=dict)
    """The full GapSpec values as a plain dict (a dataclass is converted); empty for sim. Stored exactly."""
    camera: Mapping[str, Any] = field(default_factory=dict)
    """The nominal camera the frames were rendered from (``CameraSpec`` fields); empty where unknown."""
    seeds: Mapping[str, Any] = field(default_factory=dict)
    """Named seeds of the collection run, e.g. ``{"env": 0, "policy": 0}``. Per-episode reset seeds live in the episodes index."""
    policy: str = ""
    """Description of the policy of the creating writer, e.g. ``"random"`` or a checkpoint path."""
    extra: Mapping[str, Any] = field(default_factory=dict)
    """Free-form JSON, e.g. pairing links ``{"pair": {"dataset": "../sim", "episode_map": {...}}}``."""
    simreal_version: str = field(default_factory=installed_simreal_version)
    """Version of simreal that created the dataset."""

    def __post_init__(self) -> None:
        if self.world not in C.WORLDS:
            raise ValueError(f"world: expected one of {C.WORLDS}, got {self.world!r}")
        for name in ("task", "env_id"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value:
                raise ValueError(f"{name}: expected a non-empty string, got {value!r}")
        if not isinstance(self.policy, str):
            raise ValueError(f"policy: expected a string, got {self.policy!r}")
        for name in ("gap", "camera", "seeds", "extra"):
            plain = to_plain_json(getattr(self, name), name)
            if not isinstance(plain, dict):
                raise ValueError(f"{name}: expected a dict, got {type(getattr(self, name)).__name__}")
            object.__setattr__(self, name, plain)

    def to_json(self) -> dict[str, Any]:
        """The info.json ``"simreal"`` block."""
        return {
            "format_version": SIMREAL_FORMAT_VERSION,
            "world": self.world,
            "task": self.task,
            "env_id": self.env_id,
            "gap": self.gap,
            "camera": self.camera,
            "seeds": self.seeds,
            "policy": self.policy,
            "simreal_version": self.simreal_version,
            "extra": self.extra,
        }

    @classmethod
    def from_json(cls, block: Mapping[str, Any]) -> DatasetMeta:
        """Parse the info.json ``"simreal"`` block (raises KeyError / ValueError on bad input)."""
        return cls(
            world=block["world"],
            task=block["task"],
            env_id=block["env_id"],
            gap=block.get("gap", {}),
            camera=block.get("camera", {}),
            seeds=block.get("seeds", {}),
            policy=block.get("policy", ""),
            extra=block.get("extra", {}),
            simreal_version=block.get("simreal_version", "0+unknown"),
        )
