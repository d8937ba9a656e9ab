"""``SafetyLayer``: the guard every bridge is driven through.

It is itself a ``RobotBridge`` wrapping another one, and for every command:

1. rejects malformed input with a ``ValueError`` naming the problem: a missing
   key, a wrong shape, NaN or inf;
2. clamps each velocity component to ``max_speed_m_s``;
3. keeps the EE inside the safety box: with the EE position from Pinocchio FK
   on the *measured* joints, each velocity component is limited so that the
   position predicted one control period ahead stays inside the box shrunk by
   ``guard_margin_m`` (the margin absorbs the engines' tracking lag);
4. runs a watchdog in real-time mode: when no command arrives for
   ``watchdog_timeout_s``, the arm is stopped.

Nothing is clamped silently: every clamp is counted in ``events`` and returned
in the applied command, so a study can report how often the layer intervened.
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from simreal.kinematics import PandaKinematics, panda_kinematics
from simreal.real_bridge.bridge import ACTION_EE_VEL, Feature, RobotBridge
from simreal.tasks import ACTION_SCALE_M_S, InitialState


class SafetyLayer(RobotBridge):
    """Validate, clamp and box-limit every command to ``bridge``; stop it when commands stop."""

    def __init__(
        self,
        bridge: RobotBridge,
        safety_lo_m: np.ndarray,
        safety_hi_m: np.ndarray,
        max_speed_m_s: float = ACTION_SCALE_M_S,
        guard_margin_m: float = 0.01,
        watchdog_timeout_s: float = 0.3,
        kin: PandaKinematics | None = None,
    ) -> None:
        lo, hi = np.asarray(safety_lo_m, float), np.asarray(safety_hi_m, float)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi - lo <= 2 * guard_margin_m):
            raise ValueError(f"safety box must be (3,) bounds with hi - lo > 2 * guard_margin_m, got {lo} and {hi}")
        if max_speed_m_s <= 0:
            raise ValueError(f"max_speed_m_s must be positive, got {max_speed_m_s}")
        self.bridge = bridge
        self.ctrl_dt_s = bridge.ctrl_dt_s
        self.safety_lo_m, self.safety_hi_m = lo, hi
        self.max_speed_m_s = float(max_speed_m_s)
        self.guard_margin_m = float(guard_margin_m)
        self.watchdog_timeout_s = float(watchdog_timeout_s)
        self.kin = kin or panda_kinematics()
        self.events: collections.Counter[str] = collections.Counter()
        """Counts of interventions: 'speed_clamp', 'box_clamp', 'watchdog_stop'."""
        self._last_command_s = time.monotonic()
        self._lock = threading.Lock()
        self._watchdog: threading.Thread | None = None
        self._watchdog_stop = threading.Event()
        self._stopped_by_watchdog = False

    # -- pass-through features --------------------------------------------------------

    @property
    def observation_features(self) -> dict[str, Feature]:
        return self.bridge.observation_features

    @property
    def action_features(self) -> dict[str, Feature]:
        return self.bridge.action_features

    @property
    def is_connected(self) -> bool:
        return self.bridge.is_connected

    @property
    def real_time(self) -> bool:
        return bool(getattr(self.bridge, "real_time", False))

    def connect(self) -> None:
        self.bridge.connect()
        self._last_command_s = time.monotonic()
        if self.real_time and self._watchdog is None:
            self._watchdog_stop.clear()
            self._watchdog = threading.Thread(target=self._watch, name="simreal-watchdog", daemon=True)
            self._watchdog.start()

    def disconnect(self) -> None:
        if self._watchdog is not None:
            self._watchdog_stop.set()
            self._watchdog.join(timeout=2.0)
            self._watchdog = None
        if self.bridge.is_connected:
            with self._lock:
                self.bridge.stop()
        self.bridge.disconnect()

    def reset_scene(self, state: InitialState) -> None:
        lo, hi = self.safety_lo_m + self.guard_margin_m, self.safety_hi_m - self.guard_margin_m
        p = np.asarray(state.ee_pos_m, float)
        if p.shape != (3,) or not np.all(np.isfinite(p)) or np.any(p < lo) or np.any(p > hi):
            raise ValueError(f"reset_scene: ee_pos_m {p.tolist()} is outside the safety box [{lo.tolist()}, {hi.tolist()}]")
        with self._lock:
            self.bridge.reset_scene(state)
            self._last_command_s = time.monotonic()

    def get_observation(self) -> dict[str, np.ndarray]:
        with self._lock:
            return self.bridge.get_observation()

    def read_joint_pos(self) -> np.ndarray:
        with self._lock:
            return self.bridge.read_joint_pos()

    def stop(self) -> None:
        with self._lock:
            self.bridge.stop()

    def ground_truth(self) -> dict[str, np.ndarray]:
        with self._lock:
            return self.bridge.ground_truth()

    # -- the guard ------------------------------------------------------------------

    def validate(self, action: object) -> np.ndarray:
        """The velocity (3,) from ``action``; ValueError naming the problem when malformed."""
        if not isinstance(action, dict) or ACTION_EE_VEL not in action:
            raise ValueError(f"action must be a dict with key {ACTION_EE_VEL!r}, got {type(action).__name__}")
        try:
            v = np.asarray(action[ACTION_EE_VEL], dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise ValueError(f"action[{ACTION_EE_VEL!r}] is not numeric: {e}") from None
        if v.shape != (3,):
            raise ValueError(f"action[{ACTION_EE_VEL!r}] must have shape (3,), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"action[{ACTION_EE_VEL!r}] must be finite, got {v.tolist()}")
        return v

    def limit(self, v_m_s: np.ndarray, joint_pos: np.ndarray) -> np.ndarray:
        """Clamp speed per axis, then limit each axis so FK-predicted position stays in the guarded box."""
        v = np.clip(v_m_s, -self.max_speed_m_s, self.max_speed_m_s)
        if np.any(v != v_m_s):
            self.events["speed_clamp"] += 1
        p = self.kin.ee_pos(joint_pos)
        lo, hi = self.safety_lo_m + self.guard_margin_m, self.safety_hi_m - self.guard_margin_m
        # Outside the guarded box, only motion back toward it is allowed (bound relaxed to 0).
        v_lo = np.minimum((lo - p) / self.ctrl_dt_s, 0.0)
        v_hi = np.maximum((hi - p) / self.ctrl_dt_s, 0.0)
        v_box = np.clip(v, v_lo, v_hi)
        if np.any(v_box != v):
            self.events["box_clamp"] += 1
        return v_box

    def send_action(self, action: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        v = self.validate(action)
        with self._lock:
            v_safe = self.limit(v, self.bridge.read_joint_pos())
            applied = self.bridge.send_action({ACTION_EE_VEL: v_safe})
            self._last_command_s = time.monotonic()
            self._stopped_by_watchdog = False
        return applied

    def _watch(self) -> None:
        period = min(0.05, self.watchdog_timeout_s / 4)
        while not self._watchdog_stop.wait(period):
            if self._stopped_by_watchdog:
                continue
            if time.monotonic() - self._last_command_s > self.watchdog_timeout_s:
                with self._lock:
                    if self.bridge.is_connected:
                        self.bridge.stop()
                        self.events["watchdog_stop"] += 1
                        self._stopped_by_watchdog = True
