"""Evaluate a trained agent and print the paper's table (Tables I-III); load a policy for ``simreal collect``.

The table's rows follow the paper: out-of-area times, failures, average
return, time steps, episodes. Definitions used here:

* out-of-area: the episode ended because the EE left the area (``info["out_of_area"]``);
* failure: out of area, or a return below ``failure_return_below`` (90, the
  paper's pushing-task definition, section III-C);
* average return: the mean over episodes that did not fail, as the paper
  omits failed episodes' returns (section III-A); the mean over all episodes,
  with a 95% bootstrap confidence interval, is printed too;
* time steps, episodes: the env steps and episodes (prefill + training)
  the checkpoint was trained with.
"""

from __future__ import annotations

import dataclasses
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from simreal.constants import WORLDS

from .action_noise import EpisodeNoise
from .agent_base import Agent
from .agents import make_agent
from .checkpoint import atomic_write_text, check_same_camera, default_eval_dir, env_camera, find_checkpoint
from .config import Config
from .rollout import EpisodeStats, episode_seed, run_episode
from .train import env_factory, noise_horizon


@dataclass
class EvalArgs:
    """``simreal evaluate``: run a checkpoint's policy (no exploration noise) and print the paper's table."""

    checkpoint: Path = Path("runs/train")
    """Run directory (uses checkpoints/latest.json) or a checkpoint .pt file (e.g. a kept snapshots/ckpt_*.pt)."""
    env: str | None = None
    """Gymnasium id; None: the env the checkpoint was trained on."""
    episodes: int = 20
    """Evaluation episodes (the paper's final evaluation uses 20)."""
    record: Path | None = None
    """If set, the evaluation episodes are written there as a LeRobot v3 dataset (simreal.data)."""
    seed: int = 0
    """Seed of torch and of the episodes' reset seeds."""
    gap: str | None = None
    """Reality gap preset for -real envs."""
    env_kwargs: dict[str, str] = field(default_factory=dict)
    """Extra keyword arguments for gymnasium.make, as strings."""
    max_episode_steps: int | None = None
    """Episode length override; None: the env's default."""
    failure_return_below: float = 90.0
    """An episode with a return below this counts as a failure (paper III-C)."""
    out_dir: Path | None = None
    """Where eval.json and eval.md go; None: the checkpoint's run directory (snapshots/ckpt_{step}/ for a snapshot)."""

    def __post_init__(self) -> None:
        if self.episodes <= 0:
            raise ValueError(f"EvalArgs.episodes must be > 0, got {self.episodes=}")
        self.checkpoint = Path(self.checkpoint)


def load_agent(checkpoint: Path) -> tuple[Agent, dict[str, Any]]:
    """Rebuild the agent stored in a checkpoint (run dir or .pt); returns it in eval mode and the checkpoint."""
    ckpt_file = find_checkpoint(Path(checkpoint))
    if ckpt_file is None:
        raise FileNotFoundError(f"no checkpoint under {checkpoint} (expected checkpoints/latest.json or a .pt file)")
    ckpt = torch.load(ckpt_file, map_location="cpu", weights_only=True)
    cfg = Config.from_dict(ckpt["config"])
    agent = make_agent(ckpt["agent"], cfg, int(ckpt["action_dim"]), tuple(ckpt["image_hw"]))
    agent.load_state_dict(ckpt["model"])
    agent.eval()
    ckpt["_file"] = str(ckpt_file)
    return agent, ckpt


class LoadedPolicy:
    """A checkpoint's policy as ``policy(obs) -> action`` with its recurrent state kept inside.

    Call :meth:`reset` at the start of every episode (the first call after it
    marks the observation as is_first). ``explore=False`` acts with the policy's mean; ``explore=True`` samples as
    the checkpoint's training episodes did: white draws, or, for a run trained with ``loop.action_noise_beta`` > 0,
    one colored-noise sequence per episode (models/action_noise.py), as long as the run's
    ``loop.action_noise_steps`` or, by default, the env's episode, which :meth:`check_env` reads from the env (so it
    must come first).
    """

    def __init__(self, agent: Agent, explore: bool = False, description: str = "",
                 trained_camera: dict[str, Any] | None = None, action_noise_beta: float = 0.0,
                 action_noise_steps: int | None = None):
        self.agent, self.explore, self.description = agent, explore, description
        self.trained_camera = trained_camera
        self.action_noise_beta, self.action_noise_steps = action_noise_beta, action_noise_steps
        self._noise: EpisodeNoise | None = None
        self._state: Any = None
        self._first = True

    def check_env(self, env: Any, env_id: str = "the env") -> None:
        """Raise a one-line ValueError if ``env`` renders from another nominal camera than the agent was trained on;
        with colored exploration noise, size its sequences to ``env``'s episodes."""
        check_same_camera(self.trained_camera, env_camera(env), f"checkpoint {self.description}", env_id)
        if self.explore and self.action_noise_beta > 0:
            self._noise = EpisodeNoise(self.action_noise_beta, noise_horizon(env, self.action_noise_steps),
                                       int(env.action_space.shape[0]))

    def reset(self) -> None:
        self._state, self._first = None, True

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        draw = None
        if self.explore and self.action_noise_beta > 0:
            if self._noise is None:
                raise RuntimeError(f"policy {self.description}: explore=True with loop.action_noise_beta="
                                   f"{self.action_noise_beta} draws one noise sequence per episode; call "
                                   "check_env(env) first, which reads the episode length from the env")
            draw = self._noise.next(self._first)
        action, self._state = self.agent.act_numpy(obs, self._first, self._state, self.explore, draw)
        self._first = False
        return action


def load_policy(checkpoint_dir: Path, explore: bool = False) -> LoadedPolicy:
    """The policy of the checkpoint in ``checkpoint_dir`` (run dir or .pt), for ``simreal collect --policy``."""
    agent, ckpt = load_agent(Path(checkpoint_dir))
    loop = Config.from_dict(ckpt["config"]).loop
    return LoadedPolicy(agent, explore, description=f"{ckpt['agent']}:{ckpt['_file']}",
                        trained_camera=ckpt.get("meta", {}).get("camera"),
                        action_noise_beta=loop.action_noise_beta, action_noise_steps=loop.action_noise_steps)


def _bootstrap_ci(values: np.ndarray, seed: int, n_boot: int = 2000) -> tuple[float, float]:
    if len(values) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(n_boot, len(values)), replace=True).mean(1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


def summarize(stats: list[EpisodeStats], failure_return_below: float, trained_steps: int, trained_episodes: int,
              seed: int = 0) -> dict[str, Any]:
    """The paper's table values from per-episode stats (see the module docstring for definitions)."""
    returns = np.asarray([s.return_ for s in stats], np.float64)
    failed = np.asarray([s.out_of_area or s.return_ < failure_return_below for s in stats])
    lo, hi = _bootstrap_ci(returns, seed)
    ok = returns[~failed]
    return {
        "out_of_area_times": int(sum(s.out_of_area for s in stats)),
        "failures": int(failed.sum()),
        "average_return": float(ok.mean()) if len(ok) else float("nan"),
        "average_return_all": float(returns.mean()),
        "average_return_all_ci95": [lo, hi],
        "success_rate": float(np.mean([s.success for s in stats])),
        "time_steps": int(trained_steps),
        "episodes": int(trained_episodes),
        "eval_episodes": len(stats),
        "per_episode": [dataclasses.asdict(s) for s in stats],
    }


def format_table(summary: dict[str, Any], label: str) -> str:
    """Markdown table in the paper's form (rows: out-of-area times, failures, average return, time steps, episodes)."""
    lo, hi = summary["average_return_all_ci95"]
    rows = [
        ("out-of-area times", f"{summary['out_of_area_times']}"),
        ("failures", f"{summary['failures']}"),
        ("average return", f"{summary['average_return']:.1f}"),
        ("average return, all episodes (95% CI)", f"{summary['average_return_all']:.1f} [{lo:.1f}, {hi:.1f}]"),
        ("time steps", f"{summary['time_steps']}"),
        ("episodes", f"{summary['episodes']}"),
    ]
    width = max(len(r[0]) for r in rows)
    lines = [f"| {'':<{width}} | {label} |", f"|{'-' * (width + 2)}|{'-' * (len(label) + 2)}|"]
    lines += [f"| {name:<{width}} | {value} |" for name, value in rows]
    lines.append(f"\n{summary['eval_episodes']} evaluation episodes; failure = out of area or return < threshold.")
    return "\n".join(lines)


def _parse_env_id(env_id: str) -> tuple[str, str]:
    """'simreal/Reach-sim-v0' -> ('reach', 'sim'); other ids -> (name, 'sim')."""
    m = re.match(r"^simreal/(\w+)-(\w+)-v\d+$", env_id)
    if m and m.group(2) in WORLDS:
        return m.group(1).lower(), m.group(2)
    return env_id.split("/")[-1].lower(), "sim"


def run_evaluate(args: EvalArgs) -> dict[str, Any]:
    """Entry point of ``simreal evaluate``: prints the table, writes eval.json and eval.md; returns the summary."""
    torch.manual_seed(args.seed)
    agent, ckpt = load_agent(args.checkpoint)
    meta = ckpt.get("meta", {})
    env_id = args.env or meta.get("env")
    if not env_id:
        raise ValueError(f"checkpoint {ckpt['_file']} does not name its env; pass --env")
    gap = args.gap if args.gap is not None else (meta.get("gap") if args.env is None else None)
    env = env_factory(env_id, gap, args.env_kwargs, args.max_episode_steps)()
    try:
        check_same_camera(meta.get("camera"), env_camera(env), f"checkpoint {ckpt['_file']}", env_id)
    except ValueError:
        env.close()
        raise
    policy = LoadedPolicy(agent, explore=False)
    writer = recorder = None
    if args.record is not None:
        from simreal.data import DatasetMeta, DatasetWriter, EpisodeRecorder

        task, world = _parse_env_id(env_id)
        gap_spec = getattr(env.unwrapped, "gap", None)
        gap_value = dataclasses.asdict(gap_spec) if dataclasses.is_dataclass(gap_spec) else {}
        writer = DatasetWriter(args.record, action_dim=int(env.action_space.shape[0]),
                               meta=DatasetMeta(world=world, task=task, env_id=env_id, gap=gap_value,
                                                camera=env_camera(env) or {},
                                                seeds={"eval": args.seed}, policy=f"{ckpt['agent']}:{ckpt['_file']}"))
        recorder = EpisodeRecorder(writer)
    stats: list[EpisodeStats] = []
    try:
        for i in range(args.episodes):
            seed = episode_seed(args.seed, 3, i)
            policy.reset()

            def act(obs: dict[str, np.ndarray], is_first: bool, state: Any) -> tuple[np.ndarray, Any]:
                return policy(obs), None

            on_reset = on_step = None
            if recorder is not None:
                def on_reset(obs: dict, info: dict, _seed: int = seed) -> None:
                    recorder.reset(obs, info, seed=_seed)

                on_step = recorder.step
            stats.append(run_episode(env, act, seed, on_step=on_step, on_reset=on_reset)[1])
    finally:
        env.close()
        if writer is not None:
            writer.close()
    counters = ckpt["counters"]
    summary = summarize(stats, args.failure_return_below, counters["env_steps"],
                        counters["prefill_episodes"] + counters["train_episodes"], args.seed)
    summary.update({"agent": ckpt["agent"], "env": env_id, "gap": gap, "checkpoint": ckpt["_file"], "seed": args.seed,
                    "failure_return_below": args.failure_return_below,
                    "record": str(args.record) if args.record is not None else None})
    table = format_table(summary, ckpt["agent"])
    print(f"{ckpt['agent']} on {env_id} ({args.episodes} episodes, checkpoint {ckpt['_file']})")
    print(table)
    out_dir = Path(args.out_dir) if args.out_dir is not None else default_eval_dir(Path(ckpt["_file"]))
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "eval.json", json.dumps(summary, indent=2))
    atomic_write_text(out_dir / "eval.md", f"# {ckpt['agent']} on {env_id}\n\n{table}\n")
    return summary


def main() -> None:
    import tyro

    run_evaluate(tyro.cli(EvalArgs))


if __name__ == "__main__":
    main()
