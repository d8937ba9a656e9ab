"""``simreal demo``: the scripted experts in both worlds, a results table, camera strips and small gap reports."""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np

from simreal import constants as C
from simreal.fsio import atomic_write_bytes


@dataclasses.dataclass
class DemoArgs:
    """Run each task's scripted expert in sim and in reality; print a table and save camera strips."""

    out: pathlib.Path = pathlib.Path("runs/demo")
    """Directory for the PNG strips and the gap reports (``gap_<task>/``)."""
    episodes: int = 3
    """Episodes per task and world."""
    gap: str = "default"
    """Gap preset of the reality world: none, mild, default or hard."""
    tasks: tuple[str, ...] = ("reach", "position", "push")
    """Tasks to run."""
    seed: int = 0
    """Seed of the first episode; episode i uses seed + i in both worlds."""
    gap_episodes: int = 2
    """Paired episodes of each task's small gap report (``<out>/gap_<task>/``); 0 skips the reports."""
    gap_steps: int = 60
    """Env steps of each paired episode of the gap reports."""

    def __post_init__(self) -> None:
        if self.episodes <= 0:
            raise ValueError(f"episodes must be positive, got {self.episodes}")
        if self.gap_episodes < 0 or self.gap_steps <= 0:
            raise ValueError(f"gap_episodes must be >= 0 and gap_steps > 0, got {self.gap_episodes=}, {self.gap_steps=}")


@dataclasses.dataclass
class EpisodeResult:
    task: str
    world: str
    seed: int
    episode_return: float
    success: bool
    out_of_area: bool
    steps: int
    frames: list[np.ndarray]


def run_expert_episode(env, task: str, seed: int, keep_frames: bool = True) -> EpisodeResult:
    """One episode of the task's scripted expert; ``env`` is a ``PandaTaskEnv``."""
    from simreal.experts import make_expert

    expert = make_expert(task, env.camera)
    obs, info = env.reset(seed=seed)
    expert.reset(obs, info)
    frames = [obs[C.OBS_IMAGE]] if keep_frames else []
    total, steps, out = 0.0, 0, False
    while True:
        obs, r, terminated, truncated, info = env.step(expert(obs))
        total += r
        steps += 1
        out = out or info[C.INFO_OUT_OF_AREA]
        if keep_frames:
            frames.append(obs[C.OBS_IMAGE])
        if terminated or truncated:
            break
    return EpisodeResult(task, env.world, seed, total, bool(info[C.INFO_SUCCESS]), out, steps, frames)


def save_strip(path: pathlib.Path, sim_frames: list[np.ndarray], real_frames: list[np.ndarray], n: int = 8) -> None:
    """A PNG: ``n`` evenly spaced frames, sim on the top row, reality below, written atomically."""
    import cv2

    idx = np.linspace(0, min(len(sim_frames), len(real_frames)) - 1, n).round().astype(int)
    top = np.concatenate([sim_frames[i] for i in idx], axis=1)
    bottom = np.concatenate([real_frames[i] for i in idx], axis=1)
    strip = np.concatenate([top, bottom], axis=0)
    strip = cv2.resize(strip, (strip.shape[1] * 2, strip.shape[0] * 2), interpolation=cv2.INTER_NEAREST)
    ok, png = cv2.imencode(".png", cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    if not ok:
        raise RuntimeError(f"could not encode the camera strip {path}")
    atomic_write_bytes(path, png.tobytes())


def run_demo(args: DemoArgs) -> list[EpisodeResult]:
    """Run the demo and print its table; returns every episode's result."""
    from rich.console import Console
    from rich.table import Table

    from simreal.envs import PandaTaskEnv

    console = Console()
    t0 = time.perf_counter()
    results: list[EpisodeResult] = []
    table = Table(title=f"Scripted experts, {args.episodes} episodes per task and world (reality gap: {args.gap})")
    for col in ("task", "world", "return (mean ± sd)", "success", "out-of-area", "steps (mean)"):
        table.add_column(col, justify="right" if col not in ("task", "world") else "left")
    for task in args.tasks:
        per_world: dict[str, list[EpisodeResult]] = {}
        for world in C.WORLDS:
            env = PandaTaskEnv(task=task, world=world, gap=args.gap if world == C.WORLD_REAL else None)
            try:
                per_world[world] = [run_expert_episode(env, task, args.seed + i) for i in range(args.episodes)]
            finally:
                env.close()
            rs = per_world[world]
            rets = np.array([r.episode_return for r in rs])
            table.add_row(
                task, world, f"{rets.mean():.1f} ± {rets.std():.1f}",
                f"{sum(r.success for r in rs)}/{len(rs)}", f"{sum(r.out_of_area for r in rs)}",
                f"{np.mean([r.steps for r in rs]):.0f}",
            )
            results += rs
        strip = args.out / f"strip_{task}.png"
        save_strip(strip, per_world[C.WORLD_SIM][0].frames, per_world[C.WORLD_REAL][0].frames)
    console.print(table)
    console.print(f"camera strips (top: sim, bottom: reality): {args.out.resolve()}/strip_*.png", soft_wrap=True)
    if args.gap_episodes > 0:
        run_demo_gap_reports(args, console)
    console.print(f"demo took {time.perf_counter() - t0:.0f} s")
    return results


def run_demo_gap_reports(args: DemoArgs, console) -> dict[str, dict]:
    """A small paired gap report per task under ``<out>/gap_<task>/``, and one table of their final-step numbers."""
    from rich.table import Table

    from simreal.study.gap_report import CONDITIONS, REPORT_FILE, GapArgs, write_gap_report

    reports: dict[str, dict] = {}
    short = {"full": "full", "dynamics_only": "dyn-only", "visual_only": "vis-only", "floor": "floor"}
    table = Table(title=f"Sim-to-real gap {args.gap}: sim expert's actions replayed open-loop in reality, "
                        f"{args.gap_episodes} episodes x {args.gap_steps} steps. Final-step means; "
                        "EE: EE divergence (mm), img: mean |pixel difference| (0-255)")
    table.add_column("task")
    for c in CONDITIONS:
        table.add_column(f"EE {short[c]}", justify="right")
    table.add_column("img full", justify="right")
    table.add_column("img floor", justify="right")
    for task in args.tasks:
        out = args.out / f"gap_{task}"
        metrics = write_gap_report(GapArgs(task=task, gap=args.gap, episodes=args.gap_episodes, steps=args.gap_steps,
                                           seed=args.seed, policy="expert", out=out, progress=False))
        reports[task] = metrics
        cond = metrics["conditions"]
        ee = [cond[c]["metrics"]["ee_mm"]["final"]["mean"] for c in CONDITIONS]
        img = [cond[c]["metrics"]["image_abs_diff"]["final"]["mean"] for c in ("full", "floor")]
        table.add_row(task, *(f"{v:.2f}" for v in ee), *(f"{v:.1f}" for v in img))
    console.print(table)
    console.print(f"gap reports: {args.out.resolve()}/gap_<task>/{REPORT_FILE} (plots, metrics.json, paired datasets "
                  "under pairs/)", soft_wrap=True)
    return reports
