"""Why a Reach agent stalls short of the goal: what its replay covers, what its reward head and critic believe,
whether its dynamics use the action, and how hard imagination pushes its exploration noise down.

    python3 scripts/diagnose_stall.py RUN_DIR DATASET [DATASET ...] [--noise-sigmas 0 0.3 0.6] [--reward-ensemble]
        [--ensemble-priors 0 1 3] [--goal-marks 1200 1500 2000]

RUN_DIR is a ``simreal train`` run directory (its latest checkpoint and the replay saved with it) or a checkpoint
file in it, e.g. a snapshot kept by ``loop.keep_checkpoint_every_episodes`` (the run at that point); the datasets
must record the true EE and goal positions (``simreal collect`` or ``simreal evaluate --record``), e.g. random
and expert episodes, so that they cover the whole motion area and the goal. Sections:

1. **Replay coverage.** The EE-goal distance of every replay frame, recovered from its reward by inverting
   eq. (11) (Reach only: the reward is a function of that distance alone): the share of frames within 2, 4 and
   6 cm of the goal, and the number inside the 7 mm success radius (reward 1); then the frames that
   reward-prioritised replay (``loop.replay_reward_priority``) draws its rows around, those at or above the run's
   ``loop.replay_priority_quantile`` of the stored rewards (``Replay.high_reward_frames``, the sampler's own
   pool): how many, their distance range and how many lie inside the radius. A pool with none inside it cannot
   show the heads the goal, whatever the priority. Last, those frames by the update count at which their
   episode was collected (``--goal-marks U [U ...]``, default every 500; matched to the run's ``metrics.jsonl``
   episode rows up to the checkpoint): when did the replay first hold the goal?
2. **Reward head and critic by distance band**, on the datasets' posterior states: the true reward, the reward
   head's prediction (eq. (4)) and the critic's value (eq. (7a)). A head that learned the reward where the agent
   never went has the true slope toward the goal; a stalled one is flat there.
3. **Action conditioning.** KL(q || p) between posterior and prior (eq. (2)), per step, when the RSSM is fed
   the recorded actions, no actions, all actions negated, or one axis negated. If the model uses an action axis,
   negating it raises the KL. This reads the model on the states it was trained on (sampled z, recorded data),
   unlike rolling out the most likely z~ under constant actions.
4. **Exploration pressure.** On imagined rollouts from replay batches: the derivative of the actor's
   objective (the weighted lambda-return of eq. (8)) with respect to a common log-scale of the actor's std,
   next to the derivative of its entropy bonus. Their ratio is the entropy weight at which the bonus would hold
   the current std.
5. ``--noise-sigmas``: runs the policy's mean action plus pink (1/f) noise of each std in the real env
   (6 episodes each) and reports the share of frames near the goal: does action noise on this policy reach
   the region its replay lacks?
6. ``--reward-ensemble``: the mean and spread of an ensemble of reward heads (``disagreement_target='reward'``)
   by distance band: the run's own, or one fit to its replay. Is the spread largest where the head is wrong?
7. ``--ensemble-priors BETA [BETA ...]``: the same for fresh ensembles with randomised prior functions (each member
   adds beta times a fixed random network; beta = 0 is the plain ensemble), fit to the replay: does a prior keep
   the spread up at a goal the replay has not reached, where a plain ensemble's members extrapolate alike?
8. ``--count-table``: the count bonus 1 / sqrt(1 + n) of models/explore.py's ``LatentCounts``
   (``behavior.count_scale``) by distance band: the run's own table if it trained one, else a fresh one with
   the run's BehaviorConfig sizes that counts section 6's replay states batch by batch (decaying as in training).
   Is the bonus largest near the goal the replay lacks, or as large wherever the datasets leave the replay?
   ``--count-draws K`` adds K fresh tables with their own projection draws (torch seeds 100, 101, ...) counting
   the same replay states, one line each: the bonus at 0-1 cm against 2-4 cm. How much of the contrast is the draw's?
   ``--count-tables K`` makes every fresh table an LSH ensemble of K tables (``behavior.count_tables``): does the
   mean of K draws' bonuses hold the contrast steadier?
9. ``--imagined``: imagined rollouts (``behavior.imag_horizon`` steps of the actor's sampled actions, as in
   training) from every posterior state of the datasets, by the start's EE-goal distance: the reward head and the
   count bonus (section 8's table) at the start and over the imagined steps, the share of imagined states in
   cells no table has counted (bonus 1), the lambda-return of eq. (8) from the start, and the EE-goal distance a
   ridge probe (probe_ee.py's, fit on the datasets' even episodes) reads at the start and after the last imagined
   step, with that probe's error on held-out recorded states and on states imagined with the recorded actions (the
   true EE as many frames later is known there). The actor is trained on these rollouts, not on the recorded
   states of section 8: is the bonus it sees there as flat, and does its imagination from each band head for the
   goal?
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import pathlib
import sys
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from probe_ee import episode_features, ridge_fit, ridge_predict  # noqa: E402  (sibling scripts)

import simreal.sim  # noqa: E402,F401  (registers the envs)
from simreal import constants as C  # noqa: E402
from simreal.data import EpisodeDataset  # noqa: E402
from simreal.models.evaluate import load_agent  # noqa: E402
from simreal.models.explore import Disagreement, LatentCounts, ensemble_targets  # noqa: E402
from simreal.models.logger import METRICS_FILE  # noqa: E402
from simreal.models.replay import Replay  # noqa: E402
from simreal.models.rssm import RSSMState  # noqa: E402
from simreal.models.checkpoint import REPLAY_DIR, run_dir_of  # noqa: E402
from simreal.models.config import LoopConfig  # noqa: E402
from simreal.models.train import to_torch_batch  # noqa: E402
from simreal.tasks import OUT_OF_AREA_REWARD, REACH, REWARD_THRESHOLD_M  # noqa: E402

BANDS_M = (0.0, 0.01, 0.02, 0.04, 0.06, 0.08, 0.10, 0.13, 0.20, 1.0)


def eq11_distance(reward: np.ndarray, diagonal: float) -> np.ndarray:
    """Inverse of eq. (11) outside the success radius: d_g = d_m (1 - 1.25 r). Reward 1 maps to 0 (inside the
    radius); the out-of-area reward maps to NaN."""
    r = np.asarray(reward, np.float64)
    d = diagonal * (1.0 - 1.25 * r)
    d = np.where(r >= 1.0, 0.0, d)
    return np.where(np.isclose(r, OUT_OF_AREA_REWARD), np.nan, d)


def replay_coverage(replay: Replay) -> None:
    rewards = np.concatenate([ep[C.KEY_REWARD][1:] for ep in replay.iter_episodes()])
    d = eq11_distance(rewards, REACH.area_diagonal_m)
    d = d[np.isfinite(d)]
    shares = ", ".join(f"< {100 * r:.0f} cm {np.mean(d < r):.2%}" for r in (0.02, 0.04, 0.06))
    print(f"replay: {len(d)} frames in {replay.num_episodes} episodes; EE-goal distance {shares}; "
          f"inside the {1000 * REWARD_THRESHOLD_M:.0f} mm radius: {int(np.sum(rewards >= 1.0))} frames")


def priority_pool(replay: Replay, quantile: float, priority: float) -> None:
    """The frames reward-prioritised replay draws around: ``Replay.high_reward_frames(quantile)``, by the sampler's
    own global frame index (every stored frame's reward, the episodes' first included, as the sampler counts)."""
    rewards = np.concatenate([ep[C.KEY_REWARD] for ep in replay.iter_episodes()])
    pool = rewards[replay.high_reward_frames(quantile)]
    d = eq11_distance(pool, REACH.area_diagonal_m)
    d = d[np.isfinite(d)]
    span = f"EE-goal distance {1000 * d.min():.0f}-{1000 * d.max():.0f} mm" if len(d) else "EE-goal distance n/a"
    print(f"reward-prioritised pool ({quantile:g}-quantile; this run's priority {priority:g}): {len(pool)} frames "
          f"with reward >= {pool.min():.3f}, {span}; inside the radius: {int(np.sum(pool >= 1.0))} frames")


def collected_episode_rows(run_dir: pathlib.Path, metrics_bytes: int | None) -> list[dict]:
    """The run's ``metrics.jsonl`` rows of the episodes it collected (prefill and training, one row per episode, in
    order), as far as the checkpoint read: its first ``metrics_bytes`` bytes (what a resume from it keeps), or the
    whole file for a checkpoint written before that field."""
    path = run_dir / METRICS_FILE
    if not path.is_file():
        raise SystemExit(f"{path}: expected the run's {METRICS_FILE} (section 1 reads its episode rows)")
    data = path.read_bytes()
    if metrics_bytes is not None:
        data = data[:metrics_bytes]
    rows = [json.loads(line) for line in data.decode().splitlines() if line.strip()]
    return [r for r in rows if "episode/return" in r]


def goal_frames_by_updates(replay: Replay, rows: list[dict], next_id: int,
                           marks: list[int] | None = None) -> dict:
    """Replay frames inside the success radius (reward 1) by the update count at which their episode was collected.

    The run's collected episodes took the replay ids ``next_id - len(rows)`` ... ``next_id - 1`` in the order of
    their rows (dataset episodes ingested before them hold the lower ids); every stored one is checked against its
    row (steps and return), so rows of another run or another checkpoint raise. Episodes already evicted from the
    replay are not counted (their files are gone): ``evicted`` says how many. ``marks`` (update counts; default
    every 500 to the last row's) give the frames of the episodes collected at or before each."""
    first_id = next_id - len(rows)
    if first_id < 0:
        raise ValueError(f"metrics.jsonl has {len(rows)} episode rows but the replay has given out only {next_id} ids: "
                         "expected the run's own metrics")
    last = max((int(r["updates"]) for r in rows), default=0)
    marks = sorted(set(range(500, last + 1, 500)) | {last}) if marks is None else sorted(set(marks))
    found = []  # (updates, frames inside the radius, out of area) per stored collected episode
    for eid, ep in zip(replay.episode_ids, replay.iter_episodes()):
        if eid < first_id:
            continue  # a dataset episode, ingested before the run collected any
        if eid >= next_id:
            raise ValueError(f"replay episode id {eid} is past the manifest's next id {next_id}")
        row, reward = rows[eid - first_id], ep[C.KEY_REWARD][1:]
        ret = float(reward.sum(dtype=np.float64))
        if len(reward) != int(row["episode/length"]) or not math.isclose(ret, row["episode/return"], rel_tol=1e-5,
                                                                         abs_tol=1e-3):
            raise ValueError(f"replay episode {eid} ({len(reward)} steps, return {ret:.3f}) does not match its "
                             f"metrics.jsonl row ({row['episode/length']:.0f} steps, return "
                             f"{row['episode/return']:.3f}): expected the run's own metrics")
        found.append((int(row["updates"]), int(np.sum(reward >= 1.0)), bool(row.get("episode/out_of_area", 0.0))))
    hits = [(u, out) for u, n, out in found if n]
    return {"marks": {m: sum(n for u, n, _ in found if u <= m) for m in marks},
            "first": hits[0][0] if hits else None,
            "first_in_area": next((u for u, out in hits if not out), None),
            "frames": sum(n for _, n, _ in found), "episodes": len(hits), "stored": len(found),
            "evicted": len(rows) - len(found)}


def print_goal_frames_by_updates(g: dict) -> None:
    marks = ", ".join(f"<= {m}: {n}" for m, n in g["marks"].items())
    first = lambda u: "none" if u is None else f"{u} updates"  # noqa: E731
    print(f"frames inside the {1000 * REWARD_THRESHOLD_M:.0f} mm radius by the updates at which their episode was "
          f"collected: {marks}; first episode with one: {first(g['first'])} (in area: {first(g['first_in_area'])}); "
          f"{g['frames']} frames in {g['episodes']} of {g['stored']} collected episodes stored"
          + (f" ({g['evicted']} evicted, not counted)" if g["evicted"] else ""))


@torch.no_grad()
def dataset_states(agent, datasets: list[str]) -> dict[str, np.ndarray]:
    """Every frame but each episode's first (which has no reward) of the datasets: EE-goal distance, true reward,
    the posterior model state s_t (N, F), the reward head's prediction, the critic's value, the true EE and goal
    positions (N, 3), the recorded action (N, A; frame t holds a_{t-1}) and the frame's episode (its index over all
    the datasets, in order)."""
    keys = [C.KEY_IMAGE, C.KEY_ACTION, C.KEY_IS_FIRST, C.KEY_EE_POS_TRUE, C.KEY_REWARD, C.KEY_GOAL_POS]
    out: dict[str, list[np.ndarray]] = {"dist": [], "reward": [], "state": [], "reward_hat": [], "value": [],
                                        "ee": [], "goal": [], "action": [], "episode": []}
    episode = 0
    for path in datasets:
        for ep in EpisodeDataset.open(path).iter_episodes(keys=keys):
            _, state, r_hat, _ = episode_features(agent, ep)
            v = agent.critic(torch.as_tensor(state)).reshape(len(state)).numpy()
            ee, goal = np.asarray(ep[C.KEY_EE_POS_TRUE]), np.asarray(ep[C.KEY_GOAL_POS])
            d = np.linalg.norm(ee - goal, axis=1)
            for key, x in (("dist", d), ("reward", ep[C.KEY_REWARD]), ("state", state), ("reward_hat", r_hat),
                           ("value", v), ("ee", ee), ("goal", goal), ("action", ep[C.KEY_ACTION]),
                           ("episode", np.full(len(d), episode))):
                out[key].append(np.asarray(x)[1:])
            episode += 1
    return {key: np.concatenate(x) for key, x in out.items()}


def print_by_distance(dist: np.ndarray, columns: dict[str, tuple[np.ndarray, str]]) -> None:
    """A Markdown table of each column's mean per EE-goal distance band (BANDS_M); columns: name -> (values, fmt)."""
    print("| EE-goal distance cm | frames | " + " | ".join(columns) + " |")
    print("|---|---:|" + "---:|" * len(columns))
    for lo, hi in zip(BANDS_M[:-1], BANDS_M[1:]):
        m = (dist >= lo) & (dist < hi)
        if m.any():
            cells = " | ".join(format(values[m].mean(), fmt) for values, fmt in columns.values())
            print(f"| {100 * lo:.0f}-{100 * hi:.0f} | {m.sum()} | {cells} |")


def value_by_distance(states: dict[str, np.ndarray]) -> None:
    print_by_distance(states["dist"], {"true reward": (states["reward"], ".3f"),
                                       "reward head": (states["reward_hat"], ".3f"),
                                       "critic value": (states["value"], ".1f")})


class PriorEnsemble(Disagreement):
    """An ensemble with randomised prior functions (Osband, Aslanides & Cassirer 2018, "Randomized Prior Functions
    for Deep Reinforcement Learning"): member k predicts g_k(s) + beta * p_k(s), where p_k is a fixed, untrained
    member of a second ensemble. Only g_k learns; where the data is, g_k cancels beta * p_k's differences, and
    where it is not, the priors' differences remain. beta = 0 is the plain ensemble of models/explore.py."""

    def __init__(self, feature_dim: int, models: int, units: int, beta: float):
        super().__init__(feature_dim, 1, models, units, normalise=False)
        self.beta = beta
        self.prior = Disagreement(feature_dim, 1, models, units, normalise=False).requires_grad_(False)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return super().forward(features) + self.beta * self.prior(features)


def replay_reward_states(agent, replay: Replay, batch: int, seq_len: int, batches: int, seed: int,
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Posterior states (N, F) and rewards (N, 1) of ``batches`` replay batches (each episode's first frame left
    out), with torch seeded to ``seed`` first."""
    torch.manual_seed(seed)
    feats, targets = [], []
    with torch.no_grad():
        for _ in range(batches):
            data = to_torch_batch(replay.sample_sequences(batch, seq_len))
            _, post, _ = agent.world_model.loss(data)
            f, r, keep = ensemble_targets(post, data["reward"], data["is_first"], "reward")
            feats.append(f[keep])
            targets.append(r[keep])
    feats, targets = torch.cat(feats), torch.cat(targets)
    print(f"replay states for the ensembles: {len(feats)} frames from {batches} batches of {batch} x {seq_len}")
    return feats, targets


def fit_ensemble(ens: Disagreement, feats: torch.Tensor, targets: torch.Tensor, lr: float, steps: int) -> float:
    """``steps`` Adam steps on minibatches of 1024 (state, reward) pairs; returns the last squared error per member."""
    opt = torch.optim.Adam([p for p in ens.parameters() if p.requires_grad], lr=lr)
    for _ in range(steps):
        idx = torch.randint(len(feats), (1024,))
        loss = ens.loss(feats[idx], targets[idx], torch.ones(len(idx), dtype=torch.bool))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return float(loss.detach()) / ens.models


def print_ensemble_by_distance(ens: Disagreement, states: dict[str, np.ndarray]) -> None:
    with torch.no_grad():
        x = torch.as_tensor(states["state"])
        mean = ens(x)[..., 0].mean(0)  # (N,)
        spread = ens.intrinsic_reward(x)  # (N,): what reward + kappa * spread adds (reward units: not normalised)
    print_by_distance(states["dist"], {"true reward": (states["reward"], ".3f"),
                                       "reward head": (states["reward_hat"], ".3f"),
                                       "ensemble mean": (mean.numpy(), ".3f"),
                                       "ensemble std": (spread.numpy(), ".4f")})


def reward_ensemble_by_distance(agent, states: dict[str, np.ndarray],
                                replay_states: Callable[[], tuple[torch.Tensor, torch.Tensor]], steps: int) -> None:
    """The spread of an ensemble of reward heads (models/explore.py, disagreement_target='reward') by distance
    band: the run's own ensemble if it trained one, else a fresh one with the run's BehaviorConfig sizes, fit
    (``steps`` Adam steps, minibatches of 1024 frames) to ``replay_states()`` (see :func:`replay_reward_states`).
    Its spread is what reward + kappa * spread adds where the replay has no data."""
    cfg = agent.ac_cfg
    ens = agent.explorer if cfg.intrinsic_scale > 0 and cfg.disagreement_target == "reward" else None
    if ens is None:
        feats, targets = replay_states()
        ens = Disagreement(feats.shape[-1], 1, cfg.disagreement_models, cfg.disagreement_units, normalise=False)
        error = fit_ensemble(ens, feats, targets, cfg.disagreement_lr, steps)
        print(f"a fresh ensemble of {ens.models} x {ens.units} units, {steps} steps on {len(feats)} replay states: "
              f"squared error per member {error:.2e}")
    else:
        print(f"the run's own ensemble ({ens.models} x {ens.units} units; kappa = intrinsic_scale = {cfg.intrinsic_scale:g})")
    print_ensemble_by_distance(ens, states)


def prior_ensembles_by_distance(agent, states: dict[str, np.ndarray],
                                replay_states: Callable[[], tuple[torch.Tensor, torch.Tensor]], betas: list[float],
                                steps: int) -> None:
    """For each beta, a fresh :class:`PriorEnsemble` (the run's BehaviorConfig sizes) fit to ``replay_states()``,
    the same states as section 6's fresh ensemble: does a prior keep the spread up at the goal the replay has not
    reached?"""
    cfg = agent.ac_cfg
    feats, targets = replay_states()
    for beta in betas:
        torch.manual_seed(1)  # the same members' initial draws for every beta
        ens = PriorEnsemble(feats.shape[-1], cfg.disagreement_models, cfg.disagreement_units, beta)
        error = fit_ensemble(ens, feats, targets, cfg.disagreement_lr, steps)
        print(f"\nbeta = {beta:g}: {ens.models} x {ens.units} units, {steps} steps on {len(feats)} replay states, "
              f"squared error per member {error:.2e}")
        print_ensemble_by_distance(ens, states)


@torch.no_grad()
def fresh_count_table(cfg, feats: torch.Tensor, batch_frames: int, tables: int | None = None) -> LatentCounts:
    """A :class:`LatentCounts` of the BehaviorConfig ``cfg``'s sizes (its projection drawn from torch's RNG; with
    ``tables`` tables, default the config's) that has counted ``feats`` (N, F) in batches of ``batch_frames``,
    decaying between them as in training."""
    table = LatentCounts(feats.shape[-1], cfg.count_bits, cfg.count_decay, cfg.count_dims, cfg.count_width,
                         tables=tables or cfg.count_tables)
    for start in range(0, len(feats), batch_frames):
        table.update(feats[start:start + batch_frames])
    return table


def count_table_of(agent, replay_states: Callable[[], tuple[torch.Tensor, torch.Tensor]], batch_frames: int,
                   tables: int | None = None) -> LatentCounts:
    """The run's own count table (``behavior.count_scale > 0``), or a fresh one with the run's sizes (``tables``
    tables, default the run's) that has counted ``replay_states()`` in batches of ``batch_frames`` frames; says
    which."""
    cfg = agent.ac_cfg
    tables = tables or cfg.count_tables
    if agent.counter is not None:
        print(f"the run's own count table (count_scale = {cfg.count_scale:g}, {agent.counter.tables} table(s); "
              f"{int(agent.counter.updates)} batches counted)")
        return agent.counter
    feats, _ = replay_states()
    print(f"a fresh count table ({tables} x {cfg.count_dims} projections, cells {cfg.count_width:g} std wide, "
          f"2^{cfg.count_bits} entries each, decay {cfg.count_decay:g}) counting {len(feats)} replay states in "
          f"batches of {batch_frames}")
    return fresh_count_table(cfg, feats, batch_frames, tables)


@torch.no_grad()
def count_bonus_by_distance(agent, states: dict[str, np.ndarray], table: LatentCounts,
                            replay_states: Callable[[], tuple[torch.Tensor, torch.Tensor]], batch_frames: int,
                            draws: int = 0, tables: int | None = None) -> None:
    """Section 8: the count bonus of ``table`` (:func:`count_table_of`'s) by distance band; then ``draws`` more
    fresh tables (torch seeds 100, 101, ...) counting ``replay_states()``, the bonus at 0-1 cm against 2-4 cm for
    each. The fresh tables hold ``tables`` tables each (an LSH ensemble; default the run's ``count_tables``)."""
    cfg = agent.ac_cfg
    tables = tables or cfg.count_tables
    print(f"cells holding a count >= 1: {int(table.occupied_cells())} of {table.counts.numel()}")
    x = torch.as_tensor(states["state"])
    bonus = table.intrinsic_reward(x)
    counted = table.counts[table.cells(x)].mean(-1)  # the mean over the tables
    print_by_distance(states["dist"], {"true reward": (states["reward"], ".3f"),
                                       "reward head": (states["reward_hat"], ".3f"),
                                       "cell count": (counted.numpy(), ".1f"),
                                       "count bonus": (bonus.numpy(), ".3f")})
    if not draws:
        return
    goal = states["dist"] < BANDS_M[1]
    shell = (states["dist"] >= BANDS_M[2]) & (states["dist"] < BANDS_M[3])
    bands = (f"{100 * BANDS_M[0]:.0f}-{100 * BANDS_M[1]:.0f} cm", f"{100 * BANDS_M[2]:.0f}-{100 * BANDS_M[3]:.0f} cm")
    if not (goal.any() and shell.any()):
        print(f"no count draws: the datasets have no frame at {bands[0]} or none at {bands[1]}")
        return
    feats, _ = replay_states()
    print(f"{draws} more fresh count tables of {tables} table(s) each, each its own projection draw, counting the "
          f"same {len(feats)} replay states; the bonus at {bands[0]} against {bands[1]}:")
    for k in range(draws):
        torch.manual_seed(100 + k)
        b = fresh_count_table(cfg, feats, batch_frames, tables).intrinsic_reward(x).numpy()
        print(f"draw {k} (torch seed {100 + k}): {b[goal].mean():.3f} against {b[shell].mean():.3f}, "
              f"ratio {b[goal].mean() / b[shell].mean():.2f}")


def imagined_rollouts(agent, feats: torch.Tensor, table: LatentCounts, chunk: int = 1024,
                      ) -> dict[str, np.ndarray]:
    """Section 9's rollouts: :meth:`imagine` (the actor's sampled actions, eq. (7b), through the prior, eqs. (1a),
    (1b)) for ``behavior.imag_horizon`` steps from each state of ``feats`` (N, F), ``chunk`` starts at a time.
    Returns, per start: the reward head's mean over the imagined steps (eq. (4)), ``table``'s count bonus at the
    start and its mean over the imagined steps, the share of imagined steps in cells no table has counted, the
    lambda-return from the start (eq. (8), the run's own reward: its bonuses included) and the last imagined
    features (N, F)."""
    rssm, horizon = agent.world_model.rssm, agent.ac_cfg.imag_horizon
    out: dict[str, list[torch.Tensor]] = {"imag_reward_hat": [], "start_bonus": [], "imag_bonus": [],
                                          "imag_uncounted": [], "lambda_return": [], "last": []}
    for start in range(0, len(feats), chunk):
        f = feats[start:start + chunk]
        with torch.enable_grad():  # imagine() differentiates through the dynamics under actor_grad='dynamics'
            imag = agent.imagine(RSSMState(f[:, :rssm.deter_dim], f[:, rssm.deter_dim:]), horizon)
        with torch.no_grad():
            x = imag["features"].detach()  # (H+1, n, F)
            reward_hat, _ = agent.world_model.heads(x[1:])  # (H, n)
            _, _, target, _ = agent.imagined_targets(x)
            bonus = table.intrinsic_reward(x)  # (H+1, n)
            for key, v in (("imag_reward_hat", reward_hat.mean(0)), ("start_bonus", bonus[0]),
                           ("imag_bonus", bonus[1:].mean(0)), ("imag_uncounted", (bonus[1:] == 1.0).float().mean(0)),
                           ("lambda_return", target[0]), ("last", x[-1])):
                out[key].append(v)
    return {key: torch.cat(v).numpy() for key, v in out.items()}


@torch.no_grad()
def open_loop_probe_error(agent, states: dict[str, np.ndarray], probe, horizon: int, chunk: int = 1024,
                          ) -> np.ndarray:
    """The error (M,) in metres of ``probe``'s EE position read ``horizon`` imagined steps on (the prior, eqs. (1a),
    (1b), z sampled) from each dataset state whose episode has ``horizon`` more frames, fed the actions the episode
    recorded next, against the true EE position that many frames later: how far section 9's probed distances can
    be trusted on imagined states (``horizon`` = 0 is the probe's error on the recorded states themselves)."""
    rssm, episode = agent.world_model.rssm, states["episode"]
    starts = np.arange(len(episode) - horizon)
    starts = starts[episode[starts + horizon] == episode[starts]]  # frames are contiguous within an episode
    errors = []
    for first in range(0, len(starts), chunk):
        i = starts[first:first + chunk]
        f = torch.as_tensor(states["state"][i])
        state = RSSMState(f[:, :rssm.deter_dim], f[:, rssm.deter_dim:])
        for k in range(1, horizon + 1):  # frame t + k holds a_{t+k-1}, the action taken after frame t + k - 1
            state, _ = rssm.imagine_step(state, torch.as_tensor(states["action"][i + k], dtype=torch.float32))
        ee_hat = ridge_predict(probe, state.features().numpy())
        errors.append(np.linalg.norm(ee_hat - states["ee"][i + horizon], axis=1))
    return np.concatenate(errors) if errors else np.empty(0)


def imagined_by_distance(agent, states: dict[str, np.ndarray], table: LatentCounts, alpha: float = 10.0,
                         seed: int = 0) -> None:
    """Section 9: :func:`imagined_rollouts` from every posterior state of the datasets (torch seeded to ``seed``
    for the actor's samples), by the start's EE-goal distance, beside the EE-goal distance that a ridge probe of
    the EE position (probe_ee.py's, penalty ``alpha``, fit on the datasets' even episodes) reads at the start and
    after the last imagined step. The probe's error is printed first, on the odd episodes' recorded states and
    (:func:`open_loop_probe_error`) on states imagined with the recorded actions: a probed imagined distance is
    no better than those."""
    x = torch.as_tensor(states["state"])
    even = states["episode"] % 2 == 0
    if even.all() or not even.any():
        print("no imagined distances: the probe needs at least two episodes (it is fit on the even ones)")
        return
    probe = ridge_fit(states["state"][even], states["ee"][even], alpha)
    held_out = np.linalg.norm(ridge_predict(probe, states["state"][~even]) - states["ee"][~even], axis=1)
    print(f"EE probe (ridge, penalty {alpha:g}, {int(even.sum())} frames of the even episodes): error on the "
          f"odd episodes' {int((~even).sum())} recorded states {100 * np.median(held_out):.2f} cm median, "
          f"{100 * held_out.mean():.2f} cm mean")
    horizon = agent.ac_cfg.imag_horizon
    torch.manual_seed(seed)
    open_loop = open_loop_probe_error(agent, states, probe, horizon)
    if len(open_loop):
        print(f"the same probe {horizon} imagined steps on, fed the recorded next actions, against the true EE "
              f"{horizon} frames later: {100 * np.median(open_loop):.2f} cm median, {100 * open_loop.mean():.2f} cm "
              f"mean over {len(open_loop)} starts")
    else:
        print(f"no open-loop check: no episode has {horizon} frames after a start")
    torch.manual_seed(seed)  # the rollouts' draws whether or not the check above drew any
    r = imagined_rollouts(agent, x, table)
    d_start = np.linalg.norm(ridge_predict(probe, states["state"]) - states["goal"], axis=1)
    d_last = np.linalg.norm(ridge_predict(probe, r["last"]) - states["goal"], axis=1)
    print(f"{len(x)} rollouts of {horizon} imagined steps; bonus: the count bonus of the table above, unscaled "
          f"(the run's count_scale {agent.ac_cfg.count_scale:g}); uncounted: the imagined steps in cells no table "
          f"has counted; probe distances in cm")
    print_by_distance(states["dist"], {"reward head": (states["reward_hat"], ".3f"),
                                       "imagined reward head": (r["imag_reward_hat"], ".3f"),
                                       "bonus": (r["start_bonus"], ".3f"),
                                       "imagined bonus": (r["imag_bonus"], ".3f"),
                                       "uncounted %": (100 * r["imag_uncounted"], ".1f"),
                                       "lambda-return": (r["lambda_return"], ".2f"),
                                       "probe distance": (100 * d_start, ".2f"),
                                       f"after {horizon} steps": (100 * d_last, ".2f")})


@torch.no_grad()
def action_conditioning(agent, datasets: list[str], max_episodes: int = 40) -> None:
    wm = agent.world_model
    variants = {"recorded": lambda a: a, "zero": lambda a: a * 0, "negated": lambda a: -a}
    for k, axis in enumerate("xyz"):
        variants[f"{axis} negated"] = lambda a, k=k: a * torch.tensor([-1.0 if j == k else 1.0
                                                                       for j in range(a.shape[-1])])
    kl: dict[str, list[np.ndarray]] = {name: [] for name in variants}
    keys = [C.KEY_IMAGE, C.KEY_ACTION, C.KEY_IS_FIRST]
    for path in datasets:
        for i, ep in enumerate(EpisodeDataset.open(path).iter_episodes(keys=keys)):
            if i >= max_episodes or len(ep[C.KEY_ACTION]) < 2:
                continue
            # torch.tensor copies: the reader's arrays are read-only (torch.as_tensor would share them, with a warning)
            embed = wm.embed(torch.tensor(np.asarray(ep[C.KEY_IMAGE])))[None]
            action = torch.tensor(np.asarray(ep[C.KEY_ACTION], np.float32))[None]
            first = torch.tensor(np.asarray(ep[C.KEY_IS_FIRST], bool))[None]
            for name, f in variants.items():
                torch.manual_seed(0)
                _, post_logits, prior_logits = wm.rssm.observe(embed, f(action), first)
                q = post_logits.softmax(-1)
                step_kl = (q * (post_logits.log_softmax(-1) - prior_logits.log_softmax(-1))).sum((-2, -1))
                kl[name].append(step_kl[0, 1:].numpy())
    base = np.concatenate(kl["recorded"]).mean()
    print("| actions fed to the RSSM | KL(q || p) nats per step | change |")
    print("|---|---:|---:|")
    for name, values in kl.items():
        mean = np.concatenate(values).mean()
        print(f"| {name} | {mean:.3f} | {mean - base:+.3f} |")


class _StdScaled(nn.Module):
    """The actor with its std multiplied by exp(log_scale) (log_scale a scalar leaf tensor)."""

    def __init__(self, actor: nn.Module, log_scale: torch.Tensor):
        super().__init__()
        self.actor, self.log_scale = actor, log_scale

    def forward(self, features: torch.Tensor) -> torch.distributions.Normal:
        dist = self.actor(features)
        return torch.distributions.Normal(dist.mean, dist.stddev * self.log_scale.exp())


def exploration_pressure(agent, replay: Replay, batch: int, seq_len: int, repeats: int = 3) -> None:
    cfg = agent.ac_cfg
    if cfg.actor_grad != "dynamics":
        print(f"skipped: actor_grad={cfg.actor_grad!r}; the lambda-return has a std gradient only through the dynamics")
        return
    actor = agent.actor
    log_scale = torch.zeros((), requires_grad=True)
    agent.actor = _StdScaled(actor, log_scale)
    try:
        for _ in range(repeats):
            data = to_torch_batch(replay.sample_sequences(batch, seq_len))
            with torch.no_grad():
                _, post, _ = agent.world_model.loss(data)
            imag = agent.imagine(post.detach().flatten(), cfg.imag_horizon)
            feats = imag["features"]
            _, _, target, weight = agent.imagined_targets(feats)  # every start state weighted
            (d_value,) = torch.autograd.grad((weight * target).mean(), log_scale, retain_graph=True)
            (d_entropy,) = torch.autograd.grad((weight * imag["entropy"]).mean(), log_scale)
            with torch.no_grad():
                std = actor(feats[0].detach()).stddev.mean()
            print(f"d objective / d log std {float(d_value):+.4f}, d entropy / d log std {float(d_entropy):.3f}: "
                  f"the bonus holds the std at entropy weight {-float(d_value) / float(d_entropy):.1e} "
                  f"(configured {cfg.actor_entropy:.0e}); mean std {float(std):.3f}")
    finally:
        agent.actor = actor


def pink_noise(rng: np.random.Generator, steps: int, dims: int) -> np.ndarray:
    """(steps, dims) Gaussian 1/f noise, unit std per dimension (power spectrum ~ 1/f)."""
    white = rng.normal(size=(dims, steps))
    freq = np.fft.rfftfreq(steps)
    freq[0] = freq[1]
    x = np.fft.irfft(np.fft.rfft(white) / np.sqrt(freq), n=steps)
    return (x / x.std(1, keepdims=True)).T


@torch.no_grad()
def noise_coverage(agent, env_id: str, sigmas: list[float], episodes: int = 6) -> None:
    env = gym.make(env_id)
    print("| noise std | frames | < 2 cm | < 4 cm | < 6 cm | mean return |")
    print("|---:|---:|---:|---:|---:|---:|")
    for sigma in sigmas:
        rng = np.random.default_rng(1)
        dist, returns = [], []
        for e in range(episodes):
            obs, info = env.reset(seed=100 + e)
            steps = env.spec.max_episode_steps or 200
            noise = pink_noise(rng, steps, agent.action_dim)
            state, first, ret = None, True, 0.0
            for t in range(steps):
                action, state = agent.act_numpy(obs, first, state, explore=False)
                first = False
                obs, reward, terminated, truncated, info = env.step(np.clip(action + sigma * noise[t], -1, 1)
                                                                    .astype(np.float32))
                ret += reward
                dist.append(np.linalg.norm(obs[C.OBS_EE_POS] - np.asarray(info[C.INFO_GOAL_POS])))
                if terminated or truncated:
                    break
            returns.append(ret)
        d = np.array(dist)
        print(f"| {sigma:g} | {len(d)} | {np.mean(d < 0.02):.1%} | {np.mean(d < 0.04):.1%} | {np.mean(d < 0.06):.1%} | "
              f"{np.mean(returns):.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=pathlib.Path)
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--noise-sigmas", type=float, nargs="*", default=[])
    ap.add_argument("--reward-ensemble", action="store_true", help="section 6 (trains a fresh ensemble if the run has none)")
    ap.add_argument("--ensemble-priors", type=float, nargs="+", default=[], metavar="BETA",
                    help="section 7: fresh reward ensembles with randomised prior functions of these weights")
    ap.add_argument("--ensemble-steps", type=int, default=4000, metavar="N",
                    help="Adam steps for each fresh ensemble of sections 6 and 7 (minibatches of 1024 frames; "
                         "default %(default)s, the figure of every diagnosis in studies/learning)")
    ap.add_argument("--count-table", action="store_true",
                    help="section 8: the count bonus by distance (counts the replay afresh if the run has no table)")
    ap.add_argument("--count-draws", type=int, default=0, metavar="K",
                    help="section 8: K more fresh count tables, one projection draw each (needs --count-table)")
    ap.add_argument("--count-tables", type=int, default=0, metavar="K",
                    help="section 8: the fresh tables are LSH ensembles of K tables (default: the run's "
                         "behavior.count_tables; needs --count-table)")
    ap.add_argument("--imagined", action="store_true",
                    help="section 9: reward head, count bonus and probed EE-goal distance along imagined rollouts "
                         "from the datasets' states (the run's count table, or a fresh one as in section 8)")
    ap.add_argument("--goal-marks", type=int, nargs="+", default=None, metavar="U",
                    help="section 1: update counts at which to total the replay's frames inside the radius "
                         "(default every 500 to the checkpoint's)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    bad_betas = [b for b in args.ensemble_priors if not (math.isfinite(b) and b >= 0)]
    if bad_betas:
        ap.error(f"--ensemble-priors: expected finite prior weights >= 0, got {bad_betas[0]:g}")
    if args.goal_marks is not None and min(args.goal_marks) < 0:
        ap.error(f"--goal-marks: expected update counts >= 0, got {min(args.goal_marks)}")
    if args.threads < 1:
        ap.error(f"--threads: expected at least 1, got {args.threads}")
    if args.ensemble_steps < 1:
        ap.error(f"--ensemble-steps: expected at least 1, got {args.ensemble_steps}")
    if args.count_draws < 0:
        ap.error(f"--count-draws: expected at least 0, got {args.count_draws}")
    if args.count_draws and not args.count_table:
        ap.error("--count-draws: needs --count-table (the draws are section 8's)")
    if args.count_tables < 0:
        ap.error(f"--count-tables: expected at least 1, got {args.count_tables}")
    if args.count_tables and not args.count_table:
        ap.error("--count-tables: needs --count-table (the tables are section 8's)")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    agent, ckpt = load_agent(args.run_dir)
    agent.eval()
    cfg = ckpt["config"]
    print(f"checkpoint {ckpt['_file']}")
    run_dir = run_dir_of(pathlib.Path(ckpt["_file"]))  # args.run_dir itself, or the one its snapshot is in
    replay = Replay.load(run_dir / REPLAY_DIR, ckpt["replay"], agent.action_dim)
    print("\n## 1. replay coverage")
    replay_coverage(replay)
    priority_pool(replay, cfg["loop"].get("replay_priority_quantile", LoopConfig.replay_priority_quantile),
                  cfg["loop"].get("replay_reward_priority", LoopConfig.replay_reward_priority))
    print_goal_frames_by_updates(goal_frames_by_updates(
        replay, collected_episode_rows(run_dir, ckpt.get("metrics_bytes")), int(ckpt["replay"]["next_id"]),
        args.goal_marks))
    print("\n## 2. reward head and critic by EE-goal distance (posterior states of the datasets)")
    states = dataset_states(agent, args.datasets)
    value_by_distance(states)
    print("\n## 3. action conditioning (the datasets' first episodes)")
    action_conditioning(agent, args.datasets)
    print("\n## 4. exploration pressure (imagined rollouts from replay batches)")
    exploration_pressure(agent, replay, cfg["loop"]["batch_size"], cfg["loop"]["seq_len"])
    if args.noise_sigmas:
        print("\n## 5. pink action noise on the policy's mean, real env")
        noise_coverage(agent, ckpt["meta"]["env"], args.noise_sigmas)
    # sections 6, 7, 8 and 9 use the same replay states, sampled once (and only if one of them needs them)
    replay_states = functools.cache(lambda: replay_reward_states(agent, replay, cfg["loop"]["batch_size"],
                                                                 cfg["loop"]["seq_len"], batches=120, seed=0))
    if args.reward_ensemble:
        print("\n## 6. an ensemble of reward heads by EE-goal distance (posterior states of the datasets)")
        reward_ensemble_by_distance(agent, states, replay_states, args.ensemble_steps)
    if args.ensemble_priors:
        print("\n## 7. reward ensembles with randomised prior functions, fit to the replay (posterior states of the datasets)")
        prior_ensembles_by_distance(agent, states, replay_states, args.ensemble_priors, args.ensemble_steps)
    # sections 8 and 9 read the same count table (the run's, or one fresh table drawn once)
    batch_frames = cfg["loop"]["batch_size"] * cfg["loop"]["seq_len"]  # a training batch's, as the run counts
    count_table = functools.cache(lambda: count_table_of(agent, replay_states, batch_frames, args.count_tables))
    if args.count_table:
        print("\n## 8. the count bonus by EE-goal distance (posterior states of the datasets)")
        count_bonus_by_distance(agent, states, count_table(), replay_states, batch_frames, args.count_draws,
                                args.count_tables)
    if args.imagined:
        print("\n## 9. imagined rollouts by the start's EE-goal distance (from the posterior states of the datasets)")
        imagined_by_distance(agent, states, count_table())


if __name__ == "__main__":
    main()
