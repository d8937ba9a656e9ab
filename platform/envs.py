"""Gymnasium environments: one task on one world, driven through a ``SafetyLayer``.

Ids: ``simreal/{Reach,Position,Push}-{sim,real}-v0``. The real ids take ``gap=``
(a preset name or a ``GapSpec``). Both worlds share the observation and action
spaces, the task logic and the controller; only the bridge behind the safety
layer differs (PyBullet for ``sim``, MuJoCo for ``real``).

Per step: the normalised action (``task.action_dim``,) in [-1, 1] becomes an EE
velocity (planar tasks add the z-velocity that holds the plane), the safety
layer validates and limits it, the bridge applies it for ``CTRL_DT_S``, and the
observation is read: ``image`` from the camera, ``joint_pos`` measured, and
``ee_pos`` by Pinocchio FK on the measured joints. The reward is eq. (11) on the
measured EE (reach, position) or on the cube seen by the camera (push).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium as gym
import numpy as np

from simreal import constants as C
from simreal import scene
from simreal.kinematics import panda_kinematics, workspace_bounds
from simreal.real_bridge.bridge import ACTION_EE_VEL, RobotBridge
from simreal.real_bridge.safety import SafetyLayer
from simreal.tasks import OUT_OF_AREA_REWARD, InitialState, TaskSpec, get_task

ENV_IDS = tuple(
    f"simreal/{task.capitalize()}-{world}-v0" for task in ("reach", "position", "push") for world in C.WORLDS
)


def make_bridge(
    world: str,
    task: TaskSpec,
    camera: scene.CameraSpec,
    gap: Any = None,
    gap_seed: int = 0,
    real_time: bool = False,
) -> RobotBridge:
    """The bridge of ``world`` ("sim": PyBullet, "real": MuJoCo with ``gap``), not yet connected."""
    if world == C.WORLD_SIM:
        if gap not in (None, "none"):
            raise ValueError(f"gap={gap!r} applies to the real world only; the sim world has no gap")
        from simreal.sim import PyBulletBridge

        return PyBulletBridge(task, camera=camera, real_time=real_time)
    if world == C.WORLD_REAL:
        from simreal.real_bridge import MujocoBridge

        return MujocoBridge(task, camera=camera, gap="default" if gap is None else gap, gap_seed=gap_seed, real_time=real_time)
    raise ValueError(f"unknown world {world!r}: expected one of {list(C.WORLDS)}")


class PandaTaskEnv(gym.Env):
    """One DayDreaming task in one world, with the gymnasium API.

    Args:
        task: "reach", "position" or "push" (or a ``TaskSpec``).
        world: "sim" (PyBullet) or "real" (MuJoCo reality behind a ``RobotBridge``).
        gap: for ``world="real"``, a gap preset name or ``GapSpec`` (default "default").
        gap_seed: seed of the one draw of the gap's distributions that defines this reality.
        image_size: side of the square camera image in pixels (64 in the paper).
        real_time: pace each step to the wall clock at 10 Hz (and arm the watchdog).
        max_episode_steps: truncation horizon (200 in the paper).
        bridge: an already built bridge to drive instead (e.g. a physical arm's driver).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str | TaskSpec = "reach",
        world: str = C.WORLD_SIM,
        gap: Any = None,
        gap_seed: int = 0,
        image_size: int = 64,
        real_time: bool = False,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        bridge: RobotBridge | None = None,
    ) -> None:
        super().__init__()
        self.task = get_task(task) if isinstance(task, str) else task
        if world not in C.WORLDS:
            raise ValueError(f"unknown world {world!r}: expected one of {list(C.WORLDS)}")
        if not isinstance(image_size, (int, np.integer)) or image_size <= 0:
            raise ValueError(f"image_size must be a positive integer, got {image_size!r}")
        if max_episode_steps is not None and max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be positive, got {max_episode_steps}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.world = world
        self.render_mode = render_mode
        self.max_episode_steps = int(max_episode_steps or self.task.max_episode_steps)
        self.camera = dataclasses.replace(self.task.camera, width_px=int(image_size), height_px=int(image_size))
        self.kin = panda_kinematics()
        self.bounds = workspace_bounds(self.task)
        inner = bridge if bridge is not None else make_bridge(world, self.task, self.camera, gap, gap_seed, real_time)
        self.bridge = SafetyLayer(inner, self.bounds.safety_lo_m, self.bounds.safety_hi_m, kin=self.kin)
        self.gap = getattr(inner, "gap", None)
        s = int(image_size)
        self.observation_space = gym.spaces.Dict(
            {
                C.OBS_IMAGE: gym.spaces.Box(0, 255, (s, s, 3), np.uint8),
                C.OBS_EE_POS: gym.spaces.Box(-2.0, 2.0, (3,), np.float32),
                C.OBS_JOINT_POS: gym.spaces.Box(-4.0, 4.0, (7,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.task.action_dim,), np.float32)
        self._state: InitialState | None = None
        self._steps = 0
        self._last_obs: dict[str, np.ndarray] | None = None

    # -- gymnasium API ----------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if not self.bridge.is_connected:
            self.bridge.connect()
        # Two independent streams from one seed: the initial state (identical in both
        # worlds) and the world's own per-episode noise (sensor noise in reality).
        state_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(
            int(self.np_random.integers(2**63))).spawn(2))
        self._state = self.task.sample_initial_state(state_rng)
        set_noise_seed = getattr(self.bridge.bridge, "set_noise_seed", None)
        if set_noise_seed is not None:
            set_noise_seed(int(noise_rng.integers(2**63)))
        self.bridge.reset_scene(self._state)
        self._steps = 0
        obs = self._observe()
        info = self._info(obs)
        if self._state.cube_pos_m is not None:
            # Where the scene script placed the cube: known to an operator-calibrated robot.
            info[C.INFO_CUBE_START_POS] = np.array(self._state.cube_pos_m, dtype=np.float64)
        return obs, info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        ee_pos = self._last_obs[C.OBS_EE_POS].astype(np.float64)
        v = self.task.action_to_ee_vel(a, ee_pos)
        self.bridge.send_action({ACTION_EE_VEL: v})
        self._steps += 1
        obs = self._observe()
        info = self._info(obs)
        out = info[C.INFO_OUT_OF_AREA]
        if out:
            reward = OUT_OF_AREA_REWARD
        else:
            reward = self.task.reward(obs[C.OBS_EE_POS], self._state.goal_pos_m, obs[C.OBS_IMAGE], self.camera)
        terminated = bool(out)
        truncated = bool(self._steps >= self.max_episode_steps and not terminated)
        return obs, float(reward), terminated, truncated, info

    def render(self):
        if self._last_obs is None:
            return None
        return self._last_obs[C.OBS_IMAGE].copy()

    def close(self) -> None:
        if self.bridge.is_connected:
            self.bridge.disconnect()

    # -- helpers -----------------------------------------------------------------------

    @property
    def initial_state(self) -> InitialState | None:
        """The state drawn by the last ``reset``."""
        return self._state

    @property
    def safety_events(self):
        """Interventions of the safety layer so far (speed and box clamps, watchdog stops)."""
        return self.bridge.events

    def _observe(self) -> dict[str, np.ndarray]:
        raw = self.bridge.get_observation()
        q = np.asarray(raw["joint_pos"], dtype=np.float64)
        obs = {
            C.OBS_IMAGE: np.ascontiguousarray(raw["image"], dtype=np.uint8),
            C.OBS_EE_POS: self.kin.ee_pos(q).astype(np.float32),
            C.OBS_JOINT_POS: q.astype(np.float32),
        }
        self._last_obs = obs
        return obs

    def _info(self, obs: dict[str, np.ndarray]) -> dict[str, Any]:
        gt = self.bridge.ground_truth()
        cube = gt["cube_pos_true"] if self.task.has_cube else None
        ee = obs[C.OBS_EE_POS]
        return {
            C.INFO_SUCCESS: self.task.success(gt["ee_pos_true"] if np.all(np.isfinite(gt["ee_pos_true"])) else ee,
                                              self._state.goal_pos_m, cube),
            C.INFO_OUT_OF_AREA: self.task.out_of_area(ee),
            C.INFO_EE_POS_TRUE: np.array(gt["ee_pos_true"], dtype=np.float64),
            C.INFO_CUBE_POS_TRUE: np.array(gt["cube_pos_true"], dtype=np.float64),
            C.INFO_GOAL_POS: np.array(self._state.goal_pos_m, dtype=np.float64),  # a fresh copy per call
        }


def make_env(task: str, world: str, **kwargs) -> PandaTaskEnv:
    """Entry point used by the gymnasium registry."""
    return PandaTaskEnv(task=task, world=world, **kwargs)


def register_envs() -> None:
    """Register the six ``simreal/...`` ids with gymnasium (idempotent)."""
    from simreal._gym_plugin import register_envs as _register

    _register()


register_envs()
