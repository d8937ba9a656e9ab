"""Control steps per second of every env, with the step split into physics, render and controller.

Runs each env single-threaded for a number of random-action steps and prints a table:
the full ``env.step`` rate (what an agent sees: safety layer, QP, physics, render, FK, reward)
and the per-stage milliseconds the bridge measured. Targets (DESIGN.md, one core of the 2-core
CPU): reality >= 300 steps/s, sim >= 200 steps/s.

    python3 benchmarks/envs.py [--steps 400] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from simreal.envs import ENV_IDS, PandaTaskEnv  # noqa: E402

TARGET_STEPS_S = {"sim": 200.0, "real": 300.0}


def bench_env(env_id: str, steps: int, repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` timing of ``steps`` random-action steps (episodes reset as they end)."""
    task, world = env_id.split("/")[1].rsplit("-", 2)[0].lower(), env_id.split("-")[-2]
    env = PandaTaskEnv(task, world)
    rng = np.random.default_rng(0)
    best = None
    try:
        env.reset(seed=0)
        for _ in range(repeats):
            inner = env.bridge.bridge
            inner.timings_s = {k: 0.0 for k in inner.timings_s}
            actions = rng.uniform(-1, 1, (steps, env.action_space.shape[0])).astype(np.float32)
            resets = 0
            t0 = time.perf_counter()
            for a in actions:
                _, _, term, trunc, _ = env.step(a)
                if term or trunc:
                    env.reset(seed=int(rng.integers(1 << 30)))
                    resets += 1
            wall = time.perf_counter() - t0
            row = {
                "steps_s": steps / wall,
                "total_ms": 1e3 * wall / steps,
                **{f"{k}_ms": 1e3 * v / steps for k, v in inner.timings_s.items()},
                "resets": resets,
            }
            if best is None or row["steps_s"] > best["steps_s"]:
                best = row
    finally:
        env.close()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--env", action="append", help="env id(s); default all six")
    args = parser.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    ids = args.env or list(ENV_IDS)
    header = f"{'env':26s} {'steps/s':>8s} {'target':>7s} {'total ms':>9s} {'physics':>8s} {'render':>7s} {'QP':>6s} {'other':>6s}"
    print(header)
    print("-" * len(header))
    for env_id in ids:
        r = bench_env(env_id, args.steps, args.repeats)
        world = env_id.split("-")[-2]
        other = r["total_ms"] - r["physics_ms"] - r["render_ms"] - r["controller_ms"]
        ok = "ok" if r["steps_s"] >= TARGET_STEPS_S[world] else "MISS"
        print(
            f"{env_id:26s} {r['steps_s']:8.0f} {TARGET_STEPS_S[world]:6.0f}{ok[0]} {r['total_ms']:9.2f} "
            f"{r['physics_ms']:8.2f} {r['render_ms']:7.2f} {r['controller_ms']:6.2f} {other:6.2f}"
        )
    print("(ms per control step; 'other' = safety layer, FK, reward, Python; o = target met, M = missed)")


if __name__ == "__main__":
    main()
