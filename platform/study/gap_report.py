"""``simreal gap``: paired sim/reality replays and the report of how far reality drifts from sim.

**Protocol.** For each episode ``i`` (reset seed ``seed + i``):

1. *sim*: ``reset(seed)``, then the policy acts closed-loop on the sim's own
   observations for up to ``steps`` steps (or until the EE leaves the area);
2. *reality*, once per condition: ``reset(seed)`` draws the same initial state
   (``TaskSpec.sample_initial_state``), then sim's action sequence is replayed
   **open-loop**: reality never chooses its own actions. A replay stops early
   only when reality's EE leaves the area.

Because reality receives exactly the same actions, every divergence measured
here is the gap itself, not a policy reacting to it. (A policy deployed in
reality would see reality's images, so visual knobs would change its actions
too; this report isolates the world, not the closed loop.)

**Conditions** (one reality each, all drawn from the same ``gap_seed``):

- ``full``: the gap as given;
- ``dynamics_only``: the gap's dynamics knobs, visual knobs at nominal (``GapSpec.dynamics_only``);
- ``visual_only``: the gap's visual knobs, dynamics knobs at nominal (``GapSpec.visual_only``);
- ``floor``: preset ``none``, the two engines' own difference (contacts,
  integrators, renderers), which no gap setting removes.

The sim rollouts are the same for every condition, so sim runs once per
episode and is reused.

**Metrics**, per frame ``t`` of a pair (frame 0 is the reset; frame ``t`` follows action ``t - 1``):

- ``ee_mm``: ``‖ee_true_sim(t) − ee_true_real(t)‖`` in mm, the engines' own EE positions (``info["ee_pos_true"]``);
- ``cube_mm``: the same for the cube centre (``info["cube_pos_true"]``; position and push only);
- ``image_abs_diff``: mean over pixels and channels of ``|image_sim(t) − image_real(t)|``, uint8 units (0–255).

Per condition and metric, per episode: the value at the pair's last frame
(*final*) and the mean over the pair's frames (*time-averaged*). Across
episodes: the mean with a 95% Student-t interval, ``mean ± t(0.975, n−1)·s/√n``
(s the sample standard deviation of the n per-episode values); per-step curves
use the same interval over the episodes still running at that step.

**Outputs** under ``--out``: ``report.md``, ``metrics.json``, ``divergence.png``
(each written to a temp file and ``os.replace``d), and the paired episodes as
datasets ``pairs/<condition>/sim`` and ``pairs/<condition>/real``. Each
condition directory holds its own copy of the sim episodes (written from the
one sim rollout), so a condition directory is a self-contained pair the
dashboard can open; each dataset's ``extra["pair"]`` names its role, its
partner (a relative path), the condition and ``episode_map = "identity"``
(episode i pairs with episode i). The whole ``pairs/`` tree is built in a
temp directory and swapped in at the end, so rerunning into the same ``--out``
replaces the previous report and a crash leaves the previous one readable.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import secrets
import shutil
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from simreal import constants as C
from simreal.fsio import atomic_write_bytes

CONDITIONS = ("full", "dynamics_only", "visual_only", "floor")
"""The four realities of a gap report, in report order."""
METRICS = ("ee_mm", "cube_mm", "image_abs_diff")
METRIC_LABELS = {
    "ee_mm": "EE position divergence (mm)",
    "cube_mm": "cube position divergence (mm)",
    "image_abs_diff": "image difference (mean |Δ|, 0–255)",
}
_SHORT_LABELS = {"ee_mm": "EE (mm)", "cube_mm": "cube (mm)", "image_abs_diff": "image (0–255)"}
CONDITION_TEXT = {
    "full": "the gap as given",
    "dynamics_only": "dynamics knobs only (visual knobs at nominal)",
    "visual_only": "visual knobs only (dynamics knobs at nominal)",
    "floor": "preset `none`: the engines' own difference",
}
CI_LEVEL = 0.95
CI_METHOD = "student-t"
REPORT_KIND = "simreal.gap_report"
"""``metrics.json["kind"]``: marks a directory as a gap report's output (a rerun may replace it)."""
REPORT_FILE, METRICS_FILE, PLOT_FILE, PAIRS_DIR = "report.md", "metrics.json", "divergence.png", "pairs"
PAIR_EPISODE_MAP = "identity"

_T975 = (12.7062, 4.30265, 3.18245, 2.77645, 2.57058, 2.44691, 2.36462, 2.306, 2.26216, 2.22814, 2.20099, 2.17881,
         2.16037, 2.14479, 2.13145, 2.11991, 2.10982, 2.10092, 2.09302, 2.08596, 2.07961, 2.07387, 2.06866, 2.0639,
         2.05954, 2.05553, 2.05183, 2.04841, 2.04523, 2.04227)
"""t(0.975, df) for df = 1..30 (standard tables)."""


# ------------------------------------------------------------------------------------------------------ statistics


def t_quantile_975(df: int) -> float:
    """The 0.975 quantile of Student's t with ``df`` degrees of freedom (two-sided 95%).

    Tabulated for df ≤ 30; above, the Cornish–Fisher expansion around the
    normal quantile z = 1.959964 (error below 1e-5 for df > 30).
    """
    if df < 1:
        raise ValueError(f"df: expected >= 1 degrees of freedom, got {df}")
    if df <= len(_T975):
        return _T975[df - 1]
    z, v = 1.959963984540054, float(df)
    return (z + (z**3 + z) / (4 * v) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * v**2)
            + (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / (384 * v**3)
            + (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / (92160 * v**4))


def mean_ci(values: Sequence[float] | np.ndarray) -> dict[str, float | int | None]:
    """Mean and 95% Student-t interval of the finite entries of ``values`` (NaN entries are skipped).

    Returns ``{"mean", "ci_lo", "ci_hi", "n"}``; the bounds are None when
    fewer than two values are finite (no spread to estimate), the mean too when none is.
    """
    x = np.asarray(values, dtype=np.float64)
    x = x[np.isfinite(x)]
    n = int(x.size)
    if n == 0:
        return {"mean": None, "ci_lo": None, "ci_hi": None, "n": 0}
    mean = float(x.mean())
    if n < 2:
        return {"mean": mean, "ci_lo": None, "ci_hi": None, "n": n}
    half = t_quantile_975(n - 1) * float(x.std(ddof=1)) / math.sqrt(n)
    return {"mean": mean, "ci_lo": mean - half, "ci_hi": mean + half, "n": n}


# ------------------------------------------------------------------------------------------------------ rollouts


@dataclasses.dataclass
class Rollout:
    """One episode in one world, in the dataset frame convention: N actions, N + 1 observations and infos."""

    seed: int
    obs: list[dict[str, np.ndarray]]
    infos: list[dict[str, Any]]
    actions: list[np.ndarray]  # N of (action_dim,)
    rewards: list[float]  # N
    terminated: bool
    """True when the episode ended because the EE left the area."""

    @property
    def steps(self) -> int:
        return len(self.actions)

    def ee_true_m(self) -> np.ndarray:
        """(N + 1, 3) the engine's own EE positions, metres."""
        return np.stack([np.asarray(i[C.INFO_EE_POS_TRUE], np.float64) for i in self.infos])

    def cube_true_m(self) -> np.ndarray:
        """(N + 1, 3) the engine's own cube centres, metres (NaN where the task has no cube)."""
        return np.stack([np.asarray(i[C.INFO_CUBE_POS_TRUE], np.float64) for i in self.infos])

    def images(self) -> np.ndarray:
        """(N + 1, H, W, 3) uint8 camera frames."""
        return np.stack([o[C.OBS_IMAGE] for o in self.obs])

    def record(self, recorder: Any) -> int:
        """Commit this rollout as one episode through an :class:`~simreal.data.EpisodeRecorder`; returns its index.

        The last step is marked truncated unless it terminated, so a replay cut
        short by its partner's termination is still a complete episode.
        """
        recorder.reset(self.obs[0], self.infos[0], seed=self.seed)
        index = None
        for t, action in enumerate(self.actions):
            last = t == self.steps - 1
            terminated = self.terminated and last
            index = recorder.step(action, self.obs[t + 1], self.rewards[t], terminated, last and not terminated,
                                  self.infos[t + 1])
        if index is None:
            raise RuntimeError(f"rollout of seed {self.seed} with {self.steps} steps did not commit an episode")
        return index


def rollout_policy(env: Any, policy: Any, seed: int) -> Rollout:
    """Reset ``env`` with ``seed`` and let ``policy`` act closed-loop until termination or truncation."""
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info, seed=seed)
    ro = Rollout(seed, [obs], [info], [], [], False)
    while True:
        action = np.asarray(policy(obs), np.float32)
        obs, reward, terminated, truncated, info = env.step(action)
        ro.actions.append(action)
        ro.rewards.append(float(reward))
        ro.obs.append(obs)
        ro.infos.append(info)
        if terminated or truncated:
            ro.terminated = bool(terminated)
            return ro


def replay_actions(env: Any, actions: Sequence[np.ndarray], seed: int) -> Rollout:
    """Reset ``env`` with ``seed`` and apply ``actions`` open-loop; stops early only if the EE leaves the area."""
    obs, info = env.reset(seed=seed)
    ro = Rollout(seed, [obs], [info], [], [], False)
    for action in actions:
        obs, reward, terminated, _truncated, info = env.step(action)
        ro.actions.append(np.asarray(action, np.float32))
        ro.rewards.append(float(reward))
        ro.obs.append(obs)
        ro.infos.append(info)
        if terminated:
            ro.terminated = True
            break
    return ro


def frame_divergence(sim: Rollout, real: Rollout, has_cube: bool) -> dict[str, np.ndarray]:
    """Per-frame divergences of a pair over their common frames: ``{metric: (T + 1,)}`` (see the module docstring)."""
    n = min(len(sim.obs), len(real.obs))
    out = {"ee_mm": 1000.0 * np.linalg.norm(sim.ee_true_m()[:n] - real.ee_true_m()[:n], axis=1)}
    if has_cube:
        out["cube_mm"] = 1000.0 * np.linalg.norm(sim.cube_true_m()[:n] - real.cube_true_m()[:n], axis=1)
    diff = sim.images()[:n].astype(np.int16) - real.images()[:n].astype(np.int16)
    out["image_abs_diff"] = np.abs(diff).reshape(n, -1).mean(axis=1).astype(np.float64)
    return out


# ------------------------------------------------------------------------------------------------------ core


def condition_gaps(gap: Any) -> dict[str, Any]:
    """The GapSpec of each condition (see the module docstring) derived from ``gap`` (a preset name or GapSpec)."""
    from simreal.real_bridge.gap import GapSpec, resolve_gap

    spec = resolve_gap(gap)
    return {"full": spec, "dynamics_only": spec.dynamics_only(), "visual_only": spec.visual_only(),
            "floor": GapSpec.preset("none")}


@dataclasses.dataclass
class PairedResult:
    """What :func:`run_paired_replays` measured.

    ``curves[condition][metric]`` is ``(E, steps + 1)``: row i is episode i's
    per-frame divergence, NaN after the pair's last frame. ``frames[condition]``
    is ``(E,)``, the number of frames of each pair.
    """

    config: dict[str, Any]
    gaps: dict[str, dict[str, Any]]
    """Each condition's full GapSpec values (``to_dict()``)."""
    curves: dict[str, dict[str, np.ndarray]]
    frames: dict[str, np.ndarray]
    real_ee_equal: dict[str, bool]
    """``"a==b"``: True when conditions a and b gave bit-identical reality EE trajectories in every episode."""
    wall_s: float


def _pair_meta_extra(role: str, condition: str, steps: int) -> dict[str, Any]:
    partner = "../real" if role == "sim" else "../sim"
    return {"pair": {"role": role, "partner": partner, "condition": condition, "episode_map": PAIR_EPISODE_MAP},
            "gap_report": {"steps": steps}}


def run_paired_replays(
    task: str,
    gap: Any,
    *,
    episodes: int,
    steps: int,
    seed: int = 0,
    policy: str = "expert",
    gap_seed: int = 0,
    conditions: Sequence[str] = CONDITIONS,
    pairs_dir: Path | None = None,
    progress: bool = False,
) -> PairedResult:
    """Run the paired replays of the module docstring and return the per-frame divergences.

    Args:
        task: reach, position or push.
        gap: the gap of the ``full`` condition, a preset name or a ``GapSpec``.
        episodes: pairs per condition; episode i resets with seed ``seed + i``.
        steps: the sim rollout's horizon in env steps.
        policy: the policy acting in sim, ``expert`` or ``random``.
        gap_seed: seed of the one draw of each condition's reality.
        conditions: a subset of ``CONDITIONS`` (tests run only what they compare).
        pairs_dir: when given, the episodes are written as ``pairs_dir/<condition>/{sim,real}`` datasets.
        progress: show a rich progress bar.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from simreal.data import DatasetWriter, EpisodeRecorder
    from simreal.data.collect import dataset_meta_for, env_id_for, make_policy
    from simreal.data.meta import installed_simreal_version
    from simreal.envs import PandaTaskEnv

    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown or not conditions:
        raise ValueError(f"conditions: expected a non-empty subset of {list(CONDITIONS)}, got {list(conditions)}")
    if policy not in ("expert", "random"):
        raise ValueError(f"policy: expected 'expert' or 'random', got {policy!r}")
    if episodes <= 0 or steps <= 0:
        raise ValueError(f"episodes and steps: expected positive integers, got episodes={episodes}, steps={steps}")
    t0 = time.perf_counter()
    all_gaps = condition_gaps(gap)
    full_gap = all_gaps["full"]
    gaps = {c: all_gaps[c] for c in CONDITIONS if c in conditions}
    sim_env = PandaTaskEnv(task, C.WORLD_SIM, max_episode_steps=steps)
    real_envs: dict[str, Any] = {}
    writers: list[Any] = []
    try:
        for c, g in gaps.items():
            real_envs[c] = PandaTaskEnv(task, C.WORLD_REAL, gap=g, gap_seed=gap_seed, max_episode_steps=steps)
        has_cube = sim_env.task.has_cube
        sim_policy = make_policy(policy, sim_env)
        policy_text = sim_policy.describe()
        seeds_meta = {"first_episode": seed, "num_episodes": episodes, "gap": gap_seed}
        recorders: dict[str, tuple[Any, Any]] = {}
        if pairs_dir is not None:
            action_dim = int(sim_env.action_space.shape[0])
            image_shape = tuple(sim_env.observation_space[C.OBS_IMAGE].shape)
            sim_seeds_meta = {k: v for k, v in seeds_meta.items() if k != "gap"}  # sim has no gap draw
            for c, env in real_envs.items():
                sim_meta = dataset_meta_for(sim_env, env_id_for(task, C.WORLD_SIM), policy_text, sim_seeds_meta,
                                            _pair_meta_extra("sim", c, steps))
                real_meta = dataset_meta_for(env, env_id_for(task, C.WORLD_REAL),
                                             f"open-loop replay of sim actions ({policy_text})", seeds_meta,
                                             _pair_meta_extra("real", c, steps))
                pair = []
                for role, meta in (("sim", sim_meta), ("real", real_meta)):
                    w = DatasetWriter(Path(pairs_dir) / c / role, action_dim=action_dim, image_shape=image_shape,
                                      meta=meta)
                    writers.append(w)
                    pair.append(EpisodeRecorder(w, policy=meta.policy))
                recorders[c] = (pair[0], pair[1])

        n_frames = steps + 1
        curves = {c: {m: np.full((episodes, n_frames), np.nan) for m in METRICS if m != "cube_mm" or has_cube}
                  for c in gaps}
        frames = {c: np.zeros(episodes, np.int64) for c in gaps}
        real_ee: dict[str, list[np.ndarray]] = {c: [] for c in gaps}
        columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        with Progress(*columns, console=Console(stderr=True), disable=not progress) as bar:
            job = bar.add_task(f"gap report {task}/{full_gap.name}", total=episodes * (1 + len(gaps)))
            for i in range(episodes):
                s = seed + i
                sim_ro = rollout_policy(sim_env, sim_policy, s)
                bar.advance(job)
                for c, env in real_envs.items():
                    real_ro = replay_actions(env, sim_ro.actions, s)
                    div = frame_divergence(sim_ro, real_ro, has_cube)
                    for m, values in div.items():
                        curves[c][m][i, : values.size] = values
                    frames[c][i] = div["ee_mm"].size
                    real_ee[c].append(real_ro.ee_true_m())
                    if c in recorders:
                        sim_ro.record(recorders[c][0])
                        real_ro.record(recorders[c][1])
                    bar.advance(job)
    finally:
        for w in writers:
            w.close()
        sim_env.close()
        for env in real_envs.values():
            env.close()

    def same(a: str, b: str) -> bool:
        return all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(real_ee[a], real_ee[b]))

    checks = {f"{a}=={b}": same(a, b) for a, b in (("visual_only", "floor"), ("full", "dynamics_only"))
              if a in gaps and b in gaps}
    config = {"task": task, "gap": full_gap.name, "gap_scale": full_gap.scale, "episodes": episodes, "steps": steps,
              "seed": seed, "episode_seeds": [seed + i for i in range(episodes)], "gap_seed": gap_seed,
              "policy": policy_text, "conditions": list(gaps),
              "replay": "policy acts closed-loop in sim; its actions are replayed open-loop in reality",
              "simreal_version": installed_simreal_version()}
    return PairedResult(config=config, gaps={c: g.to_dict() for c, g in gaps.items()}, curves=curves, frames=frames,
                        real_ee_equal=checks, wall_s=time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------------ summary


def _final_values(curve: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """(E,) each episode's value at its pair's last frame."""
    return np.array([curve[i, n - 1] for i, n in enumerate(frames)], np.float64)


def summarize(result: PairedResult) -> dict[str, Any]:
    """All the numbers of a report as plain JSON (NaN as None): per condition and metric, final and
    time-averaged values per episode and with their 95% t-interval, and the per-step curves."""
    conditions: dict[str, Any] = {}
    for c, curves in result.curves.items():
        frames = result.frames[c]
        metrics: dict[str, Any] = {}
        for m, curve in curves.items():
            final = _final_values(curve, frames)
            time_avg = np.nanmean(curve, axis=1)
            per_step = [mean_ci(curve[:, t]) for t in range(curve.shape[1])]
            metrics[m] = {
                "final": mean_ci(final),
                "time_avg": mean_ci(time_avg),
                "per_episode_final": final.tolist(),
                "per_episode_time_avg": time_avg.tolist(),
                "curve": {"step": list(range(curve.shape[1])),
                          **{k: [p[k] for p in per_step] for k in ("mean", "ci_lo", "ci_hi", "n")}},
            }
        conditions[c] = {"description": CONDITION_TEXT[c], "gap": result.gaps[c], "frames": frames.tolist(),
                         "metrics": metrics}
    return _plain({
        "kind": REPORT_KIND,
        "config": result.config,
        "ci": {"method": CI_METHOD, "level": CI_LEVEL, "across": "episodes",
               "formula": "mean ± t(0.975, n-1) · s / sqrt(n)"},
        "conditions": conditions,
        "checks": {"real_ee_bit_identical": result.real_ee_equal},
        "wall_s": result.wall_s,
    })


def _plain(x: Any) -> Any:
    """``x`` with numpy scalars as Python numbers and non-finite floats as None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


# ------------------------------------------------------------------------------------------------------ outputs


def _fmt(stat: Mapping[str, Any], digits: int = 2) -> str:
    """``"mean [lo, hi]"`` of a :func:`mean_ci` dict ("–" where undefined)."""
    if stat["mean"] is None:
        return "–"
    if stat["ci_lo"] is None:
        return f"{stat['mean']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} [{stat['ci_lo']:.{digits}f}, {stat['ci_hi']:.{digits}f}]"


def _mean(metrics: Mapping[str, Any], c: str, m: str, which: str = "final") -> float | None:
    cond = metrics["conditions"].get(c)
    if cond is None or m not in cond["metrics"]:
        return None
    return cond["metrics"][m][which]["mean"]


def main_table(metrics: Mapping[str, Any]) -> str:
    """The report's markdown table: one row per condition, final and time-averaged divergences with 95% CIs."""
    present = [m for m in METRICS if any(m in c["metrics"] for c in metrics["conditions"].values())]
    header = ["condition"] + [f"{_SHORT_LABELS[m]} {w}" for m in present for w in ("final", "time-avg")]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    for c, cond in metrics["conditions"].items():
        cells = [f"`{c}`"]
        for m in present:
            for w in ("final", "time_avg"):
                cells.append(_fmt(cond["metrics"][m][w], 1 if m == "image_abs_diff" else 2))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_table(metrics: Mapping[str, Any]) -> Any:
    """A rich Table of the final-step divergences (mean [95% CI]) for the terminal."""
    from rich.table import Table

    present = [m for m in METRICS if any(m in c["metrics"] for c in metrics["conditions"].values())]
    cfg = metrics["config"]
    table = Table(title=f"gap report: {cfg['task']}, gap {cfg['gap']}, {cfg['episodes']} episodes x {cfg['steps']} "
                        "steps; final-step divergence, mean [95% t-interval]")
    table.add_column("condition")
    for m in present:
        table.add_column(_SHORT_LABELS[m], justify="right")
    for c, cond in metrics["conditions"].items():
        table.add_row(c, *(_fmt(cond["metrics"][m]["final"], 1 if m == "image_abs_diff" else 2) for m in present))
    return table


def decomposition_text(metrics: Mapping[str, Any]) -> str:
    """A short paragraph reading the four conditions against each other (final-step means)."""
    parts: list[str] = []
    floor_ee, dyn_ee = _mean(metrics, "floor", "ee_mm"), _mean(metrics, "dynamics_only", "ee_mm")
    vis_ee, full_ee = _mean(metrics, "visual_only", "ee_mm"), _mean(metrics, "full", "ee_mm")
    checks = metrics["checks"]["real_ee_bit_identical"]
    if floor_ee is not None:
        parts.append(f"- **Engine floor.** With no gap at all (`floor`), reality's EE ends {floor_ee:.2f} mm from sim's: "
                     "PyBullet and MuJoCo differ in contacts, integrators and actuator tracking. No gap setting removes this.")
    if dyn_ee is not None and floor_ee is not None:
        parts.append(f"- **Dynamics.** The dynamics knobs (latency, action noise, damping, gains, masses, friction) "
                     f"take the final EE divergence from {floor_ee:.2f} to {dyn_ee:.2f} mm "
                     f"({dyn_ee - floor_ee:+.2f} mm over the floor).")
    if vis_ee is not None and "visual_only==floor" in checks:
        same = checks["visual_only==floor"]
        parts.append(f"- **Visual knobs do not move the robot.** `visual_only` EE divergence is {vis_ee:.2f} mm; its "
                     f"reality trajectories are {'bit-identical to' if same else 'NOT identical to'} the floor's, "
                     "as they must be with open-loop replay: only rendering differs.")
    if "full==dynamics_only" in checks:
        parts.append(f"- `full` and `dynamics_only` reality EE trajectories are "
                     f"{'bit-identical' if checks['full==dynamics_only'] else 'not identical'}: the visual knobs add no "
                     "motion on top of the dynamics knobs either.")
    cube_floor, cube_dyn = _mean(metrics, "floor", "cube_mm"), _mean(metrics, "dynamics_only", "cube_mm")
    if cube_floor is not None and cube_dyn is not None:
        parts.append(f"- **Cube.** The cube ends {cube_floor:.2f} mm apart with no gap (the engines' contact and "
                     f"friction models differ) and {cube_dyn:.2f} mm with the dynamics knobs "
                     f"({cube_dyn - cube_floor:+.2f} mm over the floor).")
    fi, vi, di, fli = (_mean(metrics, c, "image_abs_diff") for c in ("full", "visual_only", "dynamics_only", "floor"))
    if None not in (fi, vi, di, fli):
        parts.append(f"- **Images.** The renderers alone differ by {fli:.1f}/255 (`floor`). The visual knobs (camera "
                     f"pose, light, colours, texture, noise, blur, JPEG) bring that to {vi:.1f}; the dynamics knobs alone "
                     f"to {di:.1f} (the robot and cube are drawn in other places); both together to {fi:.1f}.")
    if full_ee is not None and dyn_ee is None and floor_ee is None:
        parts.append(f"- Final EE divergence under the full gap: {full_ee:.2f} mm.")
    return "\n".join(parts)


def _small_n_note(metrics: Mapping[str, Any]) -> str:
    n = metrics["config"]["episodes"]
    if n >= 10:
        return ""
    return (f"; with only {n} episodes the intervals are wide, and being symmetric they can reach below 0 "
            "for these non-negative quantities")


def _lengths_note(metrics: Mapping[str, Any]) -> list[str]:
    """A paragraph on pairs shorter than the horizon (the EE left the area), or nothing when all ran to the end."""
    cfg = metrics["config"]
    lengths = {c: cond["frames"] for c, cond in metrics["conditions"].items()}
    short = {c: sum(n < cfg["steps"] + 1 for n in f) for c, f in lengths.items()}
    if not any(short.values()):
        return []
    all_n = [n for f in lengths.values() for n in f]
    return [f"Some pairs end before {cfg['steps']} steps because the EE left the motion area (in sim, or in reality "
            f"during the replay): pairs last {min(all_n) - 1}–{max(all_n) - 1} steps; per condition "
            + ", ".join(f"`{c}` {k}/{len(lengths[c])} short" for c, k in short.items())
            + ". *final* is each pair's last frame; after the dashed line in the plot the curves average only "
            "the pairs still running (`n` per step in metrics.json).", ""]


def render_report(metrics: Mapping[str, Any], plot_name: str = PLOT_FILE) -> str:
    """The report.md text."""
    cfg = metrics["config"]
    lines = [
        f"# Sim-to-real gap report: {cfg['task']}, gap `{cfg['gap']}`",
        "",
        f"{cfg['episodes']} paired episodes of {cfg['steps']} steps (reset seeds {cfg['seed']}–{cfg['seed'] + cfg['episodes'] - 1}, "
        f"gap seed {cfg['gap_seed']}), policy `{cfg['policy']}`.",
        "",
        "**Replay protocol.** The policy acts closed-loop in **sim**; reality is reset to the same initial state (same "
        "seed) and the same action sequence is replayed **open-loop** in reality. So every divergence below comes from "
        "the worlds, not from a policy reacting to them.",
        "",
        "Conditions: " + "; ".join(f"`{c}`: {CONDITION_TEXT[c]}" for c in metrics["conditions"]) + ".",
        "",
        "Divergences between the sim and reality frames of each pair (EE and cube: the engines' true positions, "
        "Euclidean, mm; image: mean absolute pixel difference, 0–255). *final*: at each pair's last frame; "
        "*time-avg*: mean over the pair's frames. Cells are the mean over episodes with a 95% Student-t interval "
        "[mean ± t(0.975, n−1)·s/√n] across episodes" + _small_n_note(metrics) + ".",
        "",
        main_table(metrics),
        "",
        "## Decomposition",
        "",
        decomposition_text(metrics),
        "",
        f"![divergence over time]({plot_name})",
        "",
        *_lengths_note(metrics),
        f"Paired episodes: `pairs/<condition>/sim` and `pairs/<condition>/real` (episode i pairs with episode i; the sim "
        f"episodes are the same in every condition). All numbers and per-step curves: `{METRICS_FILE}`.",
        "",
    ]
    return "\n".join(lines)


def plot_png(metrics: Mapping[str, Any]) -> bytes:
    """A PNG of divergence over time: one panel per metric, one line per condition, 95% CI bands."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    present = [m for m in METRICS if any(m in c["metrics"] for c in metrics["conditions"].values())]
    fig = Figure(figsize=(4.2 * len(present), 3.4), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(present), squeeze=False)[0]
    lengths = [n for cond in metrics["conditions"].values() for n in cond["frames"]]
    first_end = min(lengths) - 1 if min(lengths) != max(lengths) else None  # later steps average fewer episodes
    # Conditions can coincide exactly (visual_only and floor EE, full and dynamics_only EE): distinct
    # line styles keep both visible.
    styles = {"full": ("tab:red", "-", 2.4), "dynamics_only": ("tab:orange", "--", 1.6),
              "visual_only": ("tab:blue", "-", 2.4), "floor": ("black", ":", 1.6)}
    for ax, m in zip(axes, present):
        for c, cond in metrics["conditions"].items():
            curve = cond["metrics"][m]["curve"]
            t = np.asarray(curve["step"], np.float64)
            mean = np.array([np.nan if v is None else v for v in curve["mean"]], np.float64)
            lo = np.array([np.nan if v is None else v for v in curve["ci_lo"]], np.float64)
            hi = np.array([np.nan if v is None else v for v in curve["ci_hi"]], np.float64)
            color, ls, lw = styles[c]
            ax.plot(t, mean, color=color, ls=ls, lw=lw, label=c)
            ax.fill_between(t, lo, hi, color=color, alpha=0.12, lw=0)
        if first_end is not None:
            ax.axvline(first_end, color="gray", lw=0.8, ls="--", alpha=0.6)
        ax.set_title(METRIC_LABELS[m], fontsize=10)
        ax.set_xlabel("env step (0.1 s)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    cfg = metrics["config"]
    fig.suptitle(f"{cfg['task']}, gap {cfg['gap']}: sim vs reality, open-loop replay "
                 f"({cfg['episodes']} episodes, mean and 95% t-interval)", fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------------ command


@dataclasses.dataclass
class GapArgs:
    """Paired sim/reality replays (same start, same actions) and a report of the sim-to-real gap, decomposed."""

    task: str = "push"
    """reach, position or push."""
    gap: str = "default"
    """Gap preset of the `full` condition: none, mild, default or hard."""
    gap_scale: float = 1.0
    """Multiplies every deviation of the gap preset from nominal."""
    gap_seed: int = 0
    """Seed of the one draw of each condition's reality."""
    episodes: int = 10
    """Paired episodes per condition; episode i resets with seed + i."""
    steps: int = 200
    """Env steps of each sim rollout (the replay uses the same actions)."""
    seed: int = 0
    """Reset seed of the first episode."""
    policy: Literal["expert", "random"] = "expert"
    """Policy acting in sim: the task's scripted expert or uniform random actions."""
    out: Path = Path("runs/gap")
    """Report directory: report.md, metrics.json, divergence.png and pairs/. A previous report there is replaced."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        from simreal.tasks import TASK_NAMES

        self.out = Path(self.out)
        if self.task not in TASK_NAMES:
            raise ValueError(f"task: expected one of {list(TASK_NAMES)}, got {self.task!r}")
        for name in ("episodes", "steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v <= 0:
                raise ValueError(f"{name}: expected a positive integer, got {v!r}")
        if self.policy not in ("expert", "random"):
            raise ValueError(f"policy: expected 'expert' or 'random', got {self.policy!r}")
        from simreal.real_bridge.gap import GAP_PRESETS, GapSpec

        if self.gap not in GAP_PRESETS:
            raise ValueError(f"gap: unknown preset {self.gap!r}; expected one of {list(GAP_PRESETS)}")
        GapSpec.preset(self.gap, self.gap_scale)  # validates the scale against the knobs


def _check_out_dir(out: Path) -> None:
    """Refuse an ``out`` that holds anything but a previous gap report (which a rerun replaces)."""
    if not out.exists():
        return
    if not out.is_dir():
        raise ValueError(f"out: {out} exists and is not a directory; expected a directory for the gap report")
    entries = [p for p in out.iterdir() if not p.name.startswith(".")]
    if not entries:
        return
    metrics_path = out / METRICS_FILE
    try:
        kind = json.loads(metrics_path.read_text()).get("kind") if metrics_path.is_file() else None
    except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        kind = None
    if kind != REPORT_KIND:
        raise ValueError(f"out: {out} is not empty and holds no previous gap report ({METRICS_FILE} of kind "
                         f"{REPORT_KIND!r}); expected a new directory or an earlier `simreal gap` output")


def write_gap_report(args: GapArgs) -> dict[str, Any]:
    """Run the paired replays and write the datasets, plot, metrics.json and report.md under ``args.out``.

    Returns the metrics (as written to metrics.json). Prints nothing but the
    progress bar (when ``args.progress``).
    """
    from simreal.real_bridge.gap import GapSpec

    out = args.out
    _check_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in list(out.glob(f".{PAIRS_DIR}.tmp-*")) + list(out.glob(f".{PAIRS_DIR}.old-*")):
        shutil.rmtree(stale, ignore_errors=True)  # left by an interrupted earlier run
    tmp_pairs = out / f".{PAIRS_DIR}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        result = run_paired_replays(args.task, GapSpec.preset(args.gap, args.gap_scale), episodes=args.episodes,
                                    steps=args.steps, seed=args.seed, policy=args.policy, gap_seed=args.gap_seed,
                                    pairs_dir=tmp_pairs, progress=args.progress)
        final_pairs = out / PAIRS_DIR
        if final_pairs.exists():
            old = out / f".{PAIRS_DIR}.old-{os.getpid()}-{secrets.token_hex(4)}"
            os.replace(final_pairs, old)
            os.replace(tmp_pairs, final_pairs)
            shutil.rmtree(old)
        else:
            os.replace(tmp_pairs, final_pairs)
    finally:
        if tmp_pairs.exists():
            shutil.rmtree(tmp_pairs, ignore_errors=True)
    metrics = summarize(result)
    atomic_write_bytes(out / PLOT_FILE, plot_png(metrics))
    atomic_write_bytes(out / METRICS_FILE, json.dumps(metrics, indent=1, allow_nan=False).encode())
    atomic_write_bytes(out / REPORT_FILE, render_report(metrics).encode())
    return metrics


def run_gap_report(args: GapArgs) -> dict[str, Any]:
    """Entry point of ``simreal gap``: :func:`write_gap_report`, then print the summary table and the report's path."""
    from rich.console import Console

    metrics = write_gap_report(args)
    console = Console()
    console.print(summary_table(metrics))
    console.print(f"gap report ({metrics['wall_s']:.0f} s): {(args.out / REPORT_FILE).resolve()}", soft_wrap=True)
    return metrics
