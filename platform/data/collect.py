"""``simreal collect``: roll a policy out in one world and record the episodes as a dataset.

One run opens (or creates) the dataset at ``--out``, builds the env of
``--env`` (``simreal/{Reach,Position,Push}-{sim,real}-v0``; real ids take
``--gap``), and records ``--episodes`` episodes; episode ``i`` resets with seed
``--seed + i``, so the same seed gives the same start in both worlds and the
same episode on a rerun.

The policy is anything that follows :class:`Policy`: ``expert`` (the task's
scripted expert, :mod:`simreal.experts`), ``random`` (uniform actions), or a
path to an agent checkpoint. Checkpoints are loaded by a ``checkpoint_loader``
passed in by the caller (``simreal collect`` passes
``simreal.models.load_policy``), so that the data layer never imports the
models layer above it.

Appending to an existing dataset works when world, task, env id and gap match;
otherwise :class:`~simreal.data.DatasetWriter` refuses with a one-line
``ValueError`` naming the first field that differs.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from simreal import constants as C

POLICY_EXPERT = "expert"
POLICY_RANDOM = "random"
RANDOM_POLICY_STREAM = 1
"""The random policy of an episode with reset seed ``s`` draws from ``SeedSequence([s, RANDOM_POLICY_STREAM])``,
a stream independent of the env's own draws from ``s``."""


# ---------------------------------------------------------------------------------------------------------- policies


@runtime_checkable
class Policy(Protocol):
    """What a policy offers the collection and replay loops.

    ``reset`` is called once per episode with the reset's ``(obs, info)`` and the
    episode's reset seed (for policies with randomness of their own); then
    ``policy(obs)`` returns the normalised action ``(action_dim,)`` in [-1, 1] for
    each step. ``describe()`` is the one-line label recorded in dataset metadata.
    """

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any], *, seed: int | None = None) -> None: ...

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray: ...

    def describe(self) -> str: ...


class ExpertPolicy:
    """The task's scripted expert (:func:`simreal.experts.make_expert`): deterministic, reads no ground truth."""

    def __init__(self, task: str, camera: Any) -> None:
        from simreal.experts import make_expert

        self.task = task
        self._expert = make_expert(task, camera)

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any], *, seed: int | None = None) -> None:
        self._expert.reset(obs, info)

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return np.asarray(self._expert(obs), np.float32)

    def describe(self) -> str:
        return f"expert:{type(self._expert).__name__}"


class RandomPolicy:
    """Uniform random actions: each component ~ U(-1, 1), redrawn every step.

    Each episode draws from ``SeedSequence([seed, RANDOM_POLICY_STREAM])`` of its
    reset seed, so an episode's actions do not depend on the episodes before it.
    """

    def __init__(self, action_dim: int) -> None:
        self.action_dim = int(action_dim)
        self._rng = np.random.default_rng([0, RANDOM_POLICY_STREAM])

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any], *, seed: int | None = None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), RANDOM_POLICY_STREAM])

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        return self._rng.uniform(-1.0, 1.0, self.action_dim).astype(np.float32)

    def describe(self) -> str:
        return "random:uniform(-1,1)"


class CheckpointPolicy:
    """Adapts a loaded agent policy (``reset()``, ``policy(obs) -> action``, ``.description``) to :class:`Policy`.

    Checks the first action's shape against the env's action space, so that a
    checkpoint trained on another task fails with a message naming both.
    """

    def __init__(self, loaded: Any, path: Path, action_dim: int) -> None:
        self._loaded, self.path, self.action_dim = loaded, Path(path), int(action_dim)
        self._checked = False

    def reset(self, obs: Mapping[str, np.ndarray], info: Mapping[str, Any], *, seed: int | None = None) -> None:
        self._loaded.reset()

    def __call__(self, obs: Mapping[str, np.ndarray]) -> np.ndarray:
        action = np.asarray(self._loaded(dict(obs)), np.float32).reshape(-1)
        if not self._checked:
            if action.shape != (self.action_dim,):
                raise ValueError(f"policy: checkpoint {self.path} gives actions of shape {action.shape}, "
                                 f"but the env expects ({self.action_dim},); was it trained on another task?")
            self._checked = True
        return action

    def describe(self) -> str:
        return str(getattr(self._loaded, "description", "") or f"checkpoint:{self.path}")


CheckpointLoader = Callable[[Path], Any]
"""Loads a checkpoint directory into an object with ``reset()`` and ``__call__(obs) -> action``."""


def make_policy(spec: str, env: Any, *, checkpoint_loader: CheckpointLoader | None = None) -> Policy:
    """The :class:`Policy` named by ``spec`` for ``env`` (a ``PandaTaskEnv``): 'expert', 'random' or a checkpoint path.

    Raises a one-line ``ValueError`` when ``spec`` is neither a known name nor an
    existing path, or when a path is given but no ``checkpoint_loader``.
    """
    if spec == POLICY_EXPERT:
        return ExpertPolicy(env.task.name, env.camera)
    if spec == POLICY_RANDOM:
        return RandomPolicy(env.action_space.shape[0])
    path = Path(spec)
    if not path.exists():
        raise ValueError(f"policy: expected {POLICY_EXPERT!r}, {POLICY_RANDOM!r} or a checkpoint directory, "
                         f"got {spec!r} (no such file or directory)")
    if checkpoint_loader is None:
        raise ValueError(f"policy: {spec!r} is a checkpoint path, but no checkpoint loader was given "
                         "(`simreal collect` passes simreal.models.load_policy)")
    loaded = checkpoint_loader(path)
    check_env = getattr(loaded, "check_env", None)  # e.g. the camera it was trained on vs env's
    if check_env is not None:
        check_env(env, getattr(getattr(env, "spec", None), "id", None) or f"{env.task.name}-{env.world}")
    return CheckpointPolicy(loaded, path, env.action_space.shape[0])


# ---------------------------------------------------------------------------------------------------------- env ids


def env_ids() -> tuple[str, ...]:
    """The registered simreal gymnasium ids, e.g. ``simreal/Push-real-v0``."""
    from simreal.envs import ENV_IDS

    return ENV_IDS


def parse_env_id(env_id: str) -> tuple[str, str]:
    """``'simreal/Push-real-v0'`` -> ``('push', 'real')``; a one-line ValueError listing the valid ids otherwise."""
    ids = env_ids()
    if env_id not in ids:
        raise ValueError(f"env: unknown id {env_id!r}; expected one of {list(ids)}")
    name = env_id.split("/", 1)[1]  # "Push-real-v0"
    task, world, _version = name.split("-")
    return task.lower(), world


def env_id_for(task: str, world: str) -> str:
    """The gymnasium id of ``task`` in ``world``, e.g. ``('push', 'real')`` -> ``'simreal/Push-real-v0'``."""
    env_id = f"simreal/{task.capitalize()}-{world}-v0"
    parse_env_id(env_id)  # validates task and world
    return env_id


# ---------------------------------------------------------------------------------------------------------- collect


@dataclasses.dataclass
class CollectArgs:
    """Roll a policy out in one world and record the episodes as a LeRobot v3 dataset (appends when it exists)."""

    env: str
    """Gymnasium id, e.g. simreal/Push-real-v0 (tasks Reach, Position, Push; worlds sim, real)."""
    out: Path
    """Dataset directory; created when absent, appended to when it holds a dataset of the same world, task, env and gap."""
    policy: str = POLICY_EXPERT
    """'expert' (the task's scripted expert), 'random' (uniform actions) or the path of an agent checkpoint directory."""
    episodes: int = 10
    """Number of episodes to record."""
    seed: int = 0
    """Reset seed of the first episode; episode i resets with seed + i."""
    gap: str | None = None
    """Gap preset of a real id: none, mild, default or hard (None: default). Sim ids have no gap."""
    gap_scale: float = 1.0
    """Multiplies every deviation of the gap preset from nominal (real ids only)."""
    gap_seed: int = 0
    """Seed of the one draw of the gap's distributions that defines this reality (real ids only)."""
    max_episode_steps: int | None = None
    """Truncation horizon in env steps; None keeps the task's (200)."""
    progress: bool = True
    """Show a progress bar."""

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        task, world = parse_env_id(self.env)
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes <= 0:
            raise ValueError(f"episodes: expected a positive integer, got {self.episodes!r}")
        if self.max_episode_steps is not None and self.max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps: expected a positive integer or None, got {self.max_episode_steps!r}")
        if world == C.WORLD_SIM:
            if self.gap not in (None, "none") or self.gap_scale != 1.0:
                raise ValueError(f"gap: {self.env} is the sim world, which has no gap; got gap={self.gap!r}, "
                                 f"gap_scale={self.gap_scale!r} (use a -real- id)")
        else:
            from simreal.real_bridge.gap import GAP_PRESETS, GapSpec

            if self.gap is not None and self.gap not in GAP_PRESETS:
                raise ValueError(f"gap: unknown preset {self.gap!r}; expected one of {list(GAP_PRESETS)}")
            GapSpec.preset(self.gap or "default", self.gap_scale)  # validates the scale against the knobs

    @property
    def task(self) -> str:
        return parse_env_id(self.env)[0]

    @property
    def world(self) -> str:
        return parse_env_id(self.env)[1]

    def make_env(self):
        """The ``PandaTaskEnv`` these arguments describe (not yet reset)."""
        from simreal.envs import PandaTaskEnv

        gap = None
        if self.world == C.WORLD_REAL:
            from simreal.real_bridge.gap import GapSpec

            gap = GapSpec.preset(self.gap or "default", self.gap_scale)
        return PandaTaskEnv(self.task, self.world, gap=gap, gap_seed=self.gap_seed,
                            max_episode_steps=self.max_episode_steps)


def dataset_meta_for(env: Any, env_id: str, policy: str, seeds: Mapping[str, Any],
                     extra: Mapping[str, Any] | None = None) -> Any:
    """The :class:`~simreal.data.DatasetMeta` of episodes recorded from ``env`` (a ``PandaTaskEnv``).

    Records the world, task, env id, the full GapSpec values of reality
    (``env.gap.to_dict()``; empty for sim), the run's seeds, the policy
    description, the nominal camera and free-form ``extra``.
    """
    from simreal.data.meta import DatasetMeta

    gap = env.gap.to_dict() if getattr(env, "gap", None) is not None else {}
    camera = dataclasses.asdict(env.camera) if getattr(env, "camera", None) is not None else {}
    return DatasetMeta(world=env.world, task=env.task.name, env_id=env_id, gap=gap, camera=camera, seeds=dict(seeds),
                       policy=policy, extra=dict(extra or {}))


@dataclasses.dataclass
class EpisodeSummary:
    """One recorded episode."""

    episode_index: int
    seed: int
    steps: int
    episode_return: float
    success: bool
    terminated: bool


def record_episode(env: Any, policy: Policy, seed: int, recorder: Any) -> EpisodeSummary:
    """Reset ``env`` with ``seed``, run ``policy`` until termination or truncation, commit the episode via ``recorder``."""
    obs, info = env.reset(seed=seed)
    policy.reset(obs, info, seed=seed)
    recorder.reset(obs, info, seed=seed)
    total, steps = 0.0, 0
    while True:
        action = policy(obs)
        obs, reward, terminated, truncated, info = env.step(action)
        total += float(reward)
        steps += 1
        index = recorder.step(action, obs, reward, terminated, truncated, info)
        if index is not None:
            return EpisodeSummary(index, seed, steps, total, bool(info[C.INFO_SUCCESS]), bool(terminated))


def _overlapping_seeds(out: Path, seeds: list[int], policy: str) -> list[int]:
    """Seeds in ``seeds`` that the dataset at ``out`` already holds for the same policy (exact duplicates)."""
    from simreal.data.reader import EpisodeDataset

    ds = EpisodeDataset.open(out)
    have = {r.seed for r in ds.records if r.policy == policy}
    return sorted(set(seeds) & have)


def run_collect(args: CollectArgs, checkpoint_loader: CheckpointLoader | None = None) -> dict[str, Any]:
    """Entry point of ``simreal collect``: record ``args.episodes`` episodes into ``args.out``.

    Returns a summary: the dataset path, the episodes written (index, seed,
    steps, return, success) and the dataset's episode count afterwards.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from simreal.data.recorder import EpisodeRecorder
    from simreal.data.writer import DatasetWriter

    console = Console(stderr=True)
    seeds = [args.seed + i for i in range(args.episodes)]
    env = args.make_env()
    try:
        policy = make_policy(args.policy, env, checkpoint_loader=checkpoint_loader)
        meta = dataset_meta_for(
            env, args.env, policy.describe(),
            seeds={"first_episode": args.seed, "num_episodes": args.episodes,
                   **({"gap": args.gap_seed} if env.world == C.WORLD_REAL else {})},
            extra={"collect": {"max_episode_steps": env.max_episode_steps}},
        )
        written: list[EpisodeSummary] = []
        with DatasetWriter(args.out, action_dim=int(env.action_space.shape[0]),
                           image_shape=tuple(env.observation_space[C.OBS_IMAGE].shape), meta=meta) as writer:
            dup = _overlapping_seeds(args.out, seeds, meta.policy)
            if dup:
                console.print(f"[yellow]warning:[/] {args.out} already holds episodes of {meta.policy} with seeds "
                              f"{dup[:5]}{'...' if len(dup) > 5 else ''}; they are recorded again "
                              "(same seed, same episode)", soft_wrap=True)
            recorder = EpisodeRecorder(writer, policy=meta.policy)
            columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                       TextColumn("{task.fields[last]}"), TimeElapsedColumn(), TimeRemainingColumn())
            with Progress(*columns, console=console, disable=not args.progress) as progress:
                bar = progress.add_task(f"collect {args.env}", total=args.episodes, last="")
                for seed in seeds:
                    ep = record_episode(env, policy, seed, recorder)
                    written.append(ep)
                    progress.update(bar, advance=1, last=f"seed {ep.seed}: return {ep.episode_return:.1f}"
                                                         f"{' success' if ep.success else ''}")
            total_episodes = writer.num_episodes
    finally:
        env.close()
    successes = sum(e.success for e in written)
    mean_return = float(np.mean([e.episode_return for e in written]))
    Console().print(f"wrote {len(written)} episodes of {meta.policy} to {args.out} ({total_episodes} in the dataset); "
                  f"mean return {mean_return:.1f}, success {successes}/{len(written)}", soft_wrap=True)
    return {"out": str(args.out), "env": args.env, "policy": meta.policy, "total_episodes": total_episodes,
            "episodes": [dataclasses.asdict(e) for e in written]}
