"""Speed of one reality control step: MuJoCo physics + the casadi QP + the 64×64 EGL render.

``bench_real`` drives a ``MujocoBridge`` with random actions (resetting when the
EE leaves the motion area or an episode's 200 steps are up), and reports
per-step milliseconds for each stage and the whole step. The lead assembles it
into ``benchmarks/envs.py``; run it alone with ``python benchmarks/_real_bench.py``.

The machine is shared, so the figures are those of the fastest chunk of 25
steps (the least-disturbed stretch), with the median chunk reported beside them.
With ``one_core=True`` the process, llvmpipe's threads included, is pinned to
one CPU, which is what the ≥ 300 steps/s target is stated for.
"""

from __future__ import annotations

import os
import time

import numpy as np


def bench_real(
    task_name: str,
    steps: int,
    gap: str = "default",
    chunk: int = 25,
    one_core: bool = True,
    seed: int = 0,
) -> dict[str, float | str | int]:
    """Per-step timings of reality's control step for ``task_name``, over ``steps`` steps.

    The steps run in chunks of ``chunk``; the figures are those of the fastest
    chunk (the least-disturbed stretch on a shared machine), with the median
    chunk's total alongside for honesty. Returns ``physics_ms``, ``render_ms``
    (render + sensor gap), ``controller_ms`` (the QP), ``total_ms`` (wall clock
    of send_action + get_observation + the FK the env does, all overheads
    included), ``steps_per_s`` = 1000 / total_ms, ``median_total_ms`` and the settings.
    """
    from simreal.real_bridge.mujoco_backend import MujocoBridge
    from simreal.tasks import get_task

    if steps <= 0 or chunk <= 0:
        raise ValueError(f"steps and chunk must be positive, got steps={steps}, chunk={chunk}")
    cpus = None
    if one_core and hasattr(os, "sched_setaffinity"):
        cpus = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(cpus)})
    try:
        task = get_task(task_name)
        rng = np.random.default_rng(seed)
        bridge = MujocoBridge(task, gap=gap)
        chunks: list[dict[str, float]] = []
        with bridge:
            bridge.reset_scene(task.sample_initial_state(rng))
            episode_step = 0
            n_chunks = max(1, steps // chunk)
            for c in range(n_chunks + 1):  # chunk 0 is a warm-up
                before = dict(bridge.timings_s)
                n, episode_over = 0, False
                t0 = time.perf_counter()
                while n < chunk and not episode_over:
                    ee = bridge.kin.ee_pos(bridge.read_joint_pos())
                    v = task.action_to_ee_vel(rng.uniform(-1.0, 1.0, task.action_dim), ee)
                    bridge.send_action({"ee_vel_m_s": v})
                    bridge.get_observation()
                    n += 1
                    episode_step += 1
                    episode_over = episode_step >= task.max_episode_steps or task.out_of_area(ee)
                total_s = time.perf_counter() - t0
                if episode_over:
                    bridge.reset_scene(task.sample_initial_state(rng))  # outside the timed stretch
                    episode_step = 0
                if c == 0:
                    continue
                stages = {f"{k}_ms": 1e3 * (bridge.timings_s[k] - before[k]) / n for k in before}
                chunks.append(stages | {"total_ms": 1e3 * total_s / n})
        info = bridge.engine_info()
    finally:
        if cpus is not None:
            os.sched_setaffinity(0, cpus)
    best = min(chunks, key=lambda r: r["total_ms"])
    return {
        "task": task_name,
        "gap": gap,
        "steps": steps,
        "one_core": bool(cpus is not None),
        **{k: round(v, 3) for k, v in best.items()},
        "steps_per_s": round(1e3 / best["total_ms"], 1),
        "median_total_ms": round(float(np.median([r["total_ms"] for r in chunks])), 3),
        "substeps": info["substeps"],
        "renderer": info["renderer"],
    }


def bench_render_settings(task_name: str = "push", frames: int = 30, repeats: int = 3) -> dict[str, float]:
    """Milliseconds per 64×64 frame (best of ``repeats`` × ``frames``) as each of our render settings is applied.

    Starts from MuJoCo's defaults (640×480 offscreen buffer, 4× multisampling,
    4096² shadow map with a shadow-casting light, headlight on) and switches
    them off one at a time; the last row is simreal's configuration. (Drawing
    the collision instead of the visual meshes is a build-time choice not
    toggled here: about 3 ms per frame more with the visual meshes.)
    """
    import mujoco

    from simreal.real_bridge._mj_render import OffscreenRenderer
    from simreal.real_bridge.mujoco_backend import MujocoBridge
    from simreal.tasks import get_task

    task = get_task(task_name)
    bridge = MujocoBridge(task, gap="none")
    m = bridge.model
    steps = [
        (
            "mujoco defaults: 640x480 buffer, 4x MSAA, 4096² shadows, headlight",
            dict(off=(640, 480), samples=4, shadow=4096, head=1),
        ),
        ("+ 64x64 offscreen buffer, no MSAA", dict(off=(64, 64), samples=0, shadow=4096, head=1)),
        ("+ no shadow map", dict(off=(64, 64), samples=0, shadow=0, head=1)),
        ("+ no headlight (simreal)", dict(off=(64, 64), samples=0, shadow=0, head=0)),
    ]
    out: dict[str, float] = {}
    for label, cfg in steps:
        m.vis.global_.offwidth, m.vis.global_.offheight = cfg["off"]
        m.vis.quality.offsamples = cfg["samples"]
        m.vis.quality.shadowsize = cfg["shadow"]
        m.light_castshadow[:] = cfg["shadow"] > 0
        m.vis.headlight.active = cfg["head"]
        m.vis.headlight.ambient[:] = 0.1
        m.vis.headlight.diffuse[:] = 0.4
        renderer = OffscreenRenderer(m, bridge.camera.width_px, bridge.camera.height_px)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = cfg["shadow"] > 0
        camera = mujoco.MjvCamera()
        camera.type, camera.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, bridge.layout.camera_id
        best = float("inf")
        for _ in range(repeats + 1):
            t0 = time.perf_counter()
            for _ in range(frames):
                renderer.update_scene(bridge.data, camera)
                renderer.render()
            best = min(best, (time.perf_counter() - t0) / frames)
        renderer.close()
        out[label] = round(1e3 * best, 3)
    return out


def main() -> None:
    """Print the reality step table for every task at gap 'none' and 'default'."""
    rows = [bench_real(t, 500, g) for t in ("reach", "position", "push") for g in ("none", "default")]
    cols = ("task", "gap", "physics_ms", "controller_ms", "render_ms", "total_ms", "steps_per_s", "median_total_ms")
    print(" | ".join(f"{c:>13}" for c in cols))
    for row in rows:
        print(" | ".join(f"{row[c]:>13}" for c in cols))
    r0 = rows[0]
    print(f"renderer: {r0['renderer']}; one core: {r0['one_core']}; fastest 25-step chunk of {r0['steps']} steps")
    print()
    print("64x64 frame, ms, as each render setting is applied:")
    for label, ms in bench_render_settings().items():
        print(f"  {ms:8.2f}  {label}")


if __name__ == "__main__":
    main()
