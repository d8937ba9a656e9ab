"""Speed of the PyBullet sim control step: physics, render, controller and the whole step.

One control step is what an environment step costs the sim world:
``send_action`` (read joints, solve the casadi QP, ``SUBSTEPS`` physics substeps)
plus ``get_observation`` (64x64 render, read joints), plus the FK on the measured
joints that the planar tasks' height hold needs. Resets are not timed.

Two action streams:

- ``random``: seeded uniform actions, a reset every ``max_episode_steps`` steps
  (what prefill and exploration look like; the fingers rarely touch the cube);
- ``push_contact`` (push only): from a start right behind the cube, the EE pushes
  it forward at 0.03 m/s, resetting every 40 steps, so fingers and cube are in
  contact nearly all the time; the physics worst case.

The machine is shared, so each figure is the best of ``repeats`` runs (the
least-disturbed one), and the per-stage times come from that same run.
Target (DESIGN.md): the whole sim control step >= 200 steps/s on one core.

Run: ``python benchmarks/_sim_bench.py [--steps N] [--repeats R] [--renderer auto|tiny|egl]``.
"""

from __future__ import annotations

import argparse
import time
from typing import Literal

import numpy as np

from simreal import tasks
from simreal.real_bridge.bridge import ACTION_EE_VEL
from simreal.sim import PyBulletBridge

ActionStream = Literal["random", "push_contact"]
_PUSH_CONTACT_EPISODE_STEPS = 40
_PUSH_CONTACT_START = tasks.InitialState(
    ee_pos_m=np.array([0.44, 0.0, tasks.PUSH.plane_z_m]),
    goal_pos_m=np.array(tasks.PUSH.goal_pos_m),
    cube_pos_m=np.array([0.48, 0.0, 0.02]),
)


def _one_run(bridge: PyBulletBridge, task: tasks.TaskSpec, steps: int, seed: int, actions: ActionStream) -> dict[str, float]:
    """Seconds spent per stage over ``steps`` control steps, with the whole step's wall time as ``total``."""
    rng = np.random.default_rng(seed)
    if actions == "push_contact":
        episode_steps, new_state = _PUSH_CONTACT_EPISODE_STEPS, lambda: _PUSH_CONTACT_START
    else:
        episode_steps, new_state = task.max_episode_steps, lambda: task.sample_initial_state(rng)
    bridge.reset_scene(new_state())
    for key in bridge.timings_s:
        bridge.timings_s[key] = 0.0
    total_s = cpu_s = 0.0
    for i in range(steps):
        if i > 0 and i % episode_steps == 0:
            bridge.reset_scene(new_state())
        action = np.array([0.6, 0.0]) if actions == "push_contact" else rng.uniform(-1.0, 1.0, task.action_dim)
        t0, c0 = time.perf_counter(), time.thread_time()
        ee_pos_m = bridge.kin.ee_pos(bridge.read_joint_pos())
        bridge.send_action({ACTION_EE_VEL: task.action_to_ee_vel(action, ee_pos_m)})
        bridge.get_observation()
        total_s += time.perf_counter() - t0
        cpu_s += time.thread_time() - c0
    return {**bridge.timings_s, "total": total_s, "cpu_total": cpu_s}


def bench_sim(
    task_name: str, steps: int, repeats: int = 3, renderer: str = "auto", actions: ActionStream = "random"
) -> dict[str, float | str]:
    """Per-step milliseconds of the sim control step for ``task_name``, best of ``repeats`` runs.

    Returns ``physics_ms`` (the substeps with their motor updates), ``render_ms``
    (one 64x64 frame), ``controller_ms`` (joint read + QP), ``total_ms`` (the
    whole step: those three, the FK for the height hold, and bookkeeping),
    ``steps_per_s`` (1000 / total_ms), and ``cpu_total_ms``, the CPU time of the
    calling thread per step (the least run-to-run noise on a shared machine:
    time spent preempted does not count), plus ``task``, ``actions``,
    ``renderer`` and ``steps``. Stage times are wall clock.
    """
    if steps <= 0 or repeats <= 0:
        raise ValueError(f"steps and repeats must be positive, got steps={steps}, repeats={repeats}")
    if actions == "push_contact" and task_name != "push":
        raise ValueError(f"actions='push_contact' needs task_name='push', got {task_name!r}")
    task = tasks.get_task(task_name)
    with PyBulletBridge(task, renderer=renderer) as bridge:  # type: ignore[arg-type]
        _one_run(bridge, task, min(steps, 10), seed=0, actions=actions)  # warm-up
        runs = [_one_run(bridge, task, steps, seed=r, actions=actions) for r in range(repeats)]
        used = bridge.engine_info()["renderer"]
    best = min(runs, key=lambda r: r["total"])
    ms = {f"{k}_ms": 1e3 * v / steps for k, v in best.items()}
    return {"task": task_name, "actions": actions, "renderer": used, "steps": steps, **ms, "steps_per_s": 1e3 / ms["total_ms"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--renderer", default="auto", choices=["auto", "tiny", "egl"])
    args = parser.parse_args()
    cols = ("physics_ms", "render_ms", "controller_ms", "total_ms", "steps_per_s", "cpu_total_ms")
    print(f"PyBullet sim control step, best of {args.repeats} x {args.steps} steps (target: >= 200 steps/s)")
    print(f"{'task':<10}{'actions':<14}{'renderer':<10}" + "".join(f"{c:>15}" for c in cols))
    runs = [(name, "random") for name in tasks.TASK_NAMES] + [("push", "push_contact")]
    for name, actions in runs:
        r = bench_sim(name, args.steps, args.repeats, args.renderer, actions)  # type: ignore[arg-type]
        print(f"{name:<10}{actions:<14}{r['renderer']:<10}" + "".join(f"{r[c]:>15.2f}" for c in cols))


if __name__ == "__main__":
    main()
