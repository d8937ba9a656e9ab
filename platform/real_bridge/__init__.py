"""Reality behind the robot interface: ``RobotBridge``, the ``SafetyLayer``, the gap and the MuJoCo backend.

- ``RobotBridge`` is what a driver for a physical arm implements;
  ``ControlledPandaBridge`` is the shared base of the simulated Panda bridges.
- ``SafetyLayer`` wraps every bridge (validation, clamps, safety box, watchdog).
- ``GapSpec`` / ``GAP_PRESETS`` / ``resolve_gap`` describe how reality differs
  from the nominal scene; ``GapSample`` is one concrete draw.
- ``MujocoBridge`` is reality: a MuJoCo Panda with the gap applied.

Importing this package sets ``MUJOCO_GL=egl`` (unless already set) before
mujoco is imported, so headless rendering works without a display.
"""

from simreal.real_bridge.mujoco_backend import MujocoBridge  # first: sets MUJOCO_GL before mujoco loads
from simreal.real_bridge.bridge import ControlledPandaBridge, Feature, RobotBridge
from simreal.real_bridge.gap import GAP_PRESETS, GapSample, GapSpec, resolve_gap
from simreal.real_bridge.safety import SafetyLayer

__all__ = [
    "GAP_PRESETS",
    "ControlledPandaBridge",
    "Feature",
    "GapSample",
    "GapSpec",
    "MujocoBridge",
    "RobotBridge",
    "SafetyLayer",
    "resolve_gap",
]
