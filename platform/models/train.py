"""Training loop (the paper's protocol, section III-A), resumable from its run directory.

    prefill:   ``prefill_episodes`` episodes with the uniform random policy
    pretrain:  ``pretrain_updates`` updates
    then for each of ``train_episodes`` episodes:
               one rollout with the exploring policy, then ``updates_per_episode`` updates;
               every ``eval_every_episodes`` episodes, ``eval_episodes`` evaluation episodes

Entry points: :class:`TrainArgs` + :func:`run_train` (``simreal train``), or
:func:`train` with env factories. Re-running with the same ``run_dir`` resumes
from ``checkpoints/latest.json`` and prints ``resuming from step N``.
Metrics (``wm/...``, ``actor/...``, ``critic/...``, ``eval/...``, ``episode/...``, and ``time/...``, where
each training episode's wall clock went) go to TensorBoard (``run_dir/tb``) and
``run_dir/metrics.jsonl``. Every checkpoint first flushes the metrics and records the JSONL file's length; a
resume cuts the file back to it, so after a kill -9 the file holds each row up to the checkpoint once, then the
resumed run's rows, with no line cut short.
"""

from __future__ import annotations

import json
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym
import numpy as np
import torch

from .action_noise import EpisodeNoise
from .agent_base import Agent, resolve_device
from .agents import make_agent
from .checkpoint import (REPLAY_DIR, atomic_write_text, check_same_camera, env_camera, find_checkpoint,
                         load_checkpoint, save_checkpoint)
from .config import AgentName, Config, PresetName, apply_overrides, get_preset
from .cpu_memory import retain_freed_memory
from .cpu_steal import StealMeter
from .logger import MetricsLogger, make_progress, truncate_metrics
from .nets import cpu_has_native_bf16
from .replay import Replay
from .rollout import EpisodeStats, episode_seed, random_policy, run_episode

EnvFactory = Callable[[], gym.Env]
CHECKPOINT_FORMAT = 1


@dataclass
class TrainArgs:
    """``simreal train``: train an agent on an env, resuming if ``run_dir`` holds a checkpoint."""

    env: str = "simreal/Reach-sim-v0"
    """Gymnasium id, e.g. simreal/Reach-sim-v0 or simreal/Push-real-v0."""
    agent: AgentName = "daydreaming"
    """Which agent: DayDreaming (contrastive world model), DreamerV2 (decoder) or DrQ-v2 (model free)."""
    preset: PresetName = "cpu"
    """Size preset: smoke (tests, seconds), cpu (tens of minutes), paper (the paper's settings)."""
    run_dir: Path = Path("runs/train")
    """Where config.json, checkpoints, replay, metrics.jsonl and TensorBoard logs go; reused to resume."""
    seed: int = 0
    """Seed of torch, the replay sampler and every env reset."""
    init: Path | None = None
    """Checkpoint (run dir or .pt) whose model weights initialise a fresh run (pretrained agent)."""
    freeze: tuple[str, ...] = ()
    """Named parts kept fixed, e.g. encoder rssm reward actor critic (see Agent.parts())."""
    gap: str | None = None
    """Reality gap preset for -real envs (passed to gymnasium.make as gap=)."""
    env_kwargs: dict[str, str] = field(default_factory=dict)
    """Extra keyword arguments for gymnasium.make, as strings."""
    max_episode_steps: int | None = None
    """Override of the preset's / env's episode length."""
    train_episodes: int | None = None
    """Override of the preset's number of training episodes (also when resuming)."""
    set: tuple[str, ...] = ()
    """Config overrides section.field=value, e.g. world_model.reward_loss_scale=10 (a resumed run must match)."""
    num_threads: int | None = None
    """torch intra-op threads (None: torch's default)."""
    retain_memory: bool = True
    """Keep freed memory in the process (glibc mallopt, models/cpu_memory.py): saves the page faults of
    re-allocating large tensors every update (4-7% of a cpu-preset update, ~12% of a paper-preset one)."""
    progress: bool = True
    """Show a rich progress bar."""
    device: str = "cpu"
    """Where the agent's weights and updates live: cpu, cuda, cuda:N, or auto (CUDA where torch sees a GPU).
    Rollouts step the envs on the CPU either way; observations go to the device and actions come back."""
    compile: bool = False
    """Compile the daydreaming / dreamerv2 update with torch.compile (DreamerAgent.compile_updates): ~18% faster
    updates on the cpu preset after a few minutes of compiling on the first update (cached on disk afterwards); its
    random draws differ from an eager run's (benchmarks/train.py --compile times both)."""

    def __post_init__(self) -> None:
        if self.max_episode_steps is not None and self.max_episode_steps <= 0:
            raise ValueError(f"TrainArgs.max_episode_steps must be > 0, got {self.max_episode_steps=}")
        if self.train_episodes is not None and self.train_episodes < 0:
            raise ValueError(f"TrainArgs.train_episodes must be >= 0, got {self.train_episodes=}")
        if self.compile and self.agent == "drqv2":
            raise ValueError("TrainArgs.compile: only daydreaming and dreamerv2 compile their updates, got agent 'drqv2'")
        resolve_device(self.device, "TrainArgs.device")
        self.run_dir = Path(self.run_dir)
        self.freeze = tuple(self.freeze)
        self.set = tuple(self.set)


def env_factory(env_id: str, gap: str | None = None, env_kwargs: dict[str, Any] | None = None,
                max_episode_steps: int | None = None) -> EnvFactory:
    """A factory for ``gymnasium.make(env_id, ...)``; importing simreal.envs registers the simreal ids."""
    kwargs: dict[str, Any] = dict(env_kwargs or {})
    if gap is not None:
        kwargs["gap"] = gap
    if max_episode_steps is not None:
        kwargs["max_episode_steps"] = max_episode_steps

    def make() -> gym.Env:
        if env_id.startswith("simreal/"):
            import simreal.envs  # noqa: F401  (registers the ids)
        return gym.make(env_id, **kwargs)

    return make


def episode_horizon(env: gym.Env, default: int = 1000) -> int:
    """Steps after which ``env`` truncates an episode: the smaller of gymnasium's TimeLimit (``spec``, where a
    ``max_episode_steps`` override lands) and the env's own limit (simreal's envs truncate at their task's 200
    themselves); ``default`` if it has neither."""
    limits = [int(n) for n in (getattr(env.spec, "max_episode_steps", None),
                               getattr(env.unwrapped, "max_episode_steps", None)) if n]
    return min(limits, default=default)


def noise_horizon(env: gym.Env, action_noise_steps: int | None) -> int:
    """Length of each episode's colored-noise sequence: ``action_noise_steps`` (LoopConfig) if set, else the steps
    after which ``env`` truncates an episode (:func:`episode_horizon`)."""
    return action_noise_steps if action_noise_steps is not None else episode_horizon(env)


def to_torch_batch(batch: dict[str, np.ndarray], device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """numpy replay batch -> torch tensors on ``device`` (on the CPU, no copies where the dtype already matches)."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in batch.items()}


def agent_policy(agent: Agent, explore: bool, noise: EpisodeNoise | None = None,
                 ) -> Callable[[dict[str, np.ndarray], bool, Any], tuple[np.ndarray, Any]]:
    """The agent as a rollout policy; with ``explore`` and ``noise``, its exploration draws come from ``noise``."""
    def policy(obs: dict[str, np.ndarray], is_first: bool, state: Any) -> tuple[np.ndarray, Any]:
        draw = noise.next(is_first) if explore and noise is not None else None
        return agent.act_numpy(obs, is_first, state, explore, draw)

    return policy


def _rng_state(device: torch.device) -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "python": random.getstate()}
    if device.type == "cuda":  # the latent samples and the actor's noise of updates on the GPU
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _set_rng_state(state: dict[str, Any], device: torch.device) -> None:
    """Restore the generators of :func:`_rng_state`; a run resumed on another device kind keeps the CPU ones."""
    torch.set_rng_state(state["torch"])
    random.setstate(state["python"])
    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def load_agent_weights(agent: Agent, path: Path, camera: dict[str, Any] | None = None,
                       env_id: str = "this run's env") -> dict[str, Any]:
    """Load the model weights of the checkpoint at ``path`` into ``agent`` (names and shapes must match).

    ``camera`` (``env_camera`` of the env the agent will see) must match the camera the checkpoint was trained on.
    """
    ckpt = load_checkpoint(path)
    if ckpt.get("agent") != agent.name:
        raise ValueError(f"init checkpoint {path} holds a {ckpt.get('agent')!r} agent, this run trains {agent.name!r}")
    check_same_camera(ckpt.get("meta", {}).get("camera"), camera, f"init checkpoint {path}", env_id)
    # The exploration ensemble and the count table (models/explore.py) belong to a run, not to the pretrained
    # agent: one missing from the checkpoint, or of other sizes, starts fresh, and one this run does not build is
    # dropped.
    own = agent.state_dict()
    run_own = ("explorer.", "counter.")
    state = {k: v for k, v in ckpt["model"].items()
             if not k.startswith(run_own) or (k in own and own[k].shape == v.shape)}
    state.update({k: v for k, v in own.items() if k.startswith(run_own) and k not in state})
    try:
        agent.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0:3]
        raise ValueError(f"init checkpoint {path} does not match the agent's sizes (preset?): {' '.join(first)}") from None
    return ckpt


class Trainer:
    """The loop's state: agent, replay, counters; :meth:`run` executes the protocol from wherever it stands."""

    def __init__(self, cfg: Config, agent_name: str, make_env: EnvFactory, make_eval_env: EnvFactory, run_dir: Path,
                 seed: int, init: Path | None = None, freeze: tuple[str, ...] = (), meta: dict[str, Any] | None = None,
                 progress: bool = True, print_fn: Callable[[str], None] = print, compile_updates: bool = False,
                 device: torch.device | str = "cpu"):
        self.cfg, self.agent_name, self.run_dir, self.seed = cfg, agent_name, Path(run_dir), seed
        self.device = resolve_device(device, "Trainer device")
        self.make_env, self.make_eval_env = make_env, make_eval_env
        self.meta = dict(meta or {})
        self.print = print_fn
        self.progress_enabled = progress
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.env = make_env()
        camera = env_camera(self.env)
        if camera is not None:
            self.meta["camera"] = camera
        self.eval_env: gym.Env | None = None
        space = self.env.action_space
        if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"action space must be a 1-D Box, got {space}")
        self.action_dim = int(space.shape[0])
        image_space = self.env.observation_space["image"]
        self.image_hw = tuple(int(x) for x in image_space.shape[:2])
        # Correlated exploration noise (LoopConfig.action_noise_beta > 0): one sequence per training episode.
        self.episode_noise: EpisodeNoise | None = None
        if cfg.loop.action_noise_beta > 0:
            self.episode_noise = EpisodeNoise(cfg.loop.action_noise_beta,
                                              noise_horizon(self.env, cfg.loop.action_noise_steps), self.action_dim)
        self.counters = {"env_steps": 0, "prefill_episodes": 0, "pretrain_updates": 0, "train_episodes": 0,
                         "updates": 0}
        seed_everything(seed)
        self.agent = make_agent(agent_name, cfg, self.action_dim, self.image_hw).to(self.device)
        if (agent_name != "drqv2" and cfg.world_model.precision == "bfloat16" and self.device.type == "cpu"
                and not cpu_has_native_bf16()):
            self.print("warning: world_model.precision='bfloat16' on a CPU without AMX or AVX512-BF16: bf16 matmuls "
                       "are emulated and slower than float32 here (see nets.cpu_has_native_bf16); float32 trains faster")
        if agent_name == "drqv2" and cfg.loop.replay_reward_priority > 0:
            raise ValueError("LoopConfig.replay_reward_priority: only daydreaming and dreamerv2 sample sequences, "
                             f"got agent 'drqv2' with {cfg.loop.replay_reward_priority=}")
        self.replay = Replay(cfg.loop.replay_capacity_steps, seed=seed, action_dim=self.action_dim)
        self.resumed_from: int | None = None
        purge_step: int | None = None
        ckpt_file = find_checkpoint(self.run_dir)
        if ckpt_file is not None:
            purge_step = self._resume(ckpt_file, freeze)
        else:
            if init is not None:
                load_agent_weights(self.agent, Path(init), camera, str(self.meta.get("env", "this run's env")))
            if freeze:
                self.agent.freeze(freeze)
        if compile_updates:  # daydreaming / dreamerv2 only: TrainArgs refuses drqv2 with --compile
            self.agent.compile_updates()
        self.logger = MetricsLogger(self.run_dir, purge_step=purge_step)
        self._pending: dict[str, list[torch.Tensor]] = {}

    # ----- checkpoint --------------------------------------------------------------------------------------------
    def _resume(self, ckpt_file: Path, freeze: tuple[str, ...]) -> int:
        """Load the checkpoint and cut metrics.jsonl back to it; returns TensorBoard's purge step."""
        ckpt = torch.load(ckpt_file, map_location="cpu", weights_only=True)
        if ckpt.get("agent") != self.agent_name:
            raise ValueError(f"{self.run_dir} holds a {ckpt.get('agent')!r} run; asked to train {self.agent_name!r}")
        frozen = tuple(ckpt.get("frozen", ()))
        if frozen:
            self.agent.freeze(frozen)
        if freeze and tuple(freeze) != frozen:
            self.print(f"note: resuming keeps the run's frozen parts {frozen}, not {tuple(freeze)}")
        self.agent.load_state_dict(ckpt["model"])
        self.agent.load_optimizer_state(ckpt["optim"])
        self.counters.update(ckpt["counters"])
        self.replay = Replay.load(self.run_dir / REPLAY_DIR, ckpt["replay"], self.action_dim)
        _set_rng_state(ckpt["rng"], self.device)
        self.resumed_from = int(self.counters["env_steps"])
        self.print(f"resuming from step {self.counters['env_steps']} (env steps; "
                   f"{self.counters['train_episodes']} training episodes, {self.counters['updates']} updates, "
                   f"replay {self.replay.num_steps} frames in {self.replay.num_episodes} episodes)")
        if "metrics_bytes" in ckpt:  # checkpoints written before this field: metrics.jsonl is kept as it is
            extra = truncate_metrics(self.run_dir, int(ckpt["metrics_bytes"]))
            if extra > 0:
                self.print(f"metrics.jsonl: dropped the {extra} bytes logged after that checkpoint "
                           f"(those steps run again)")
            elif extra < 0:
                self.print(f"warning: metrics.jsonl is {-extra} bytes shorter than when that checkpoint was written "
                           f"(cut or replaced since); appending to it as it is")
        return self.resumed_from + 1  # every row up to the checkpoint has step <= its env steps

    def save(self) -> Path:
        metrics_bytes = self.logger.flush()  # what a resume from this checkpoint keeps of metrics.jsonl
        manifest = self.replay.save(self.run_dir / REPLAY_DIR)
        payload = {
            "format": CHECKPOINT_FORMAT,
            "agent": self.agent_name,
            "config": self.cfg.to_dict(),
            "action_dim": self.action_dim,
            "image_hw": list(self.image_hw),
            "meta": self.meta,
            "frozen": list(self.agent.frozen),
            "model": self.agent.state_dict(),
            "optim": self.agent.optimizer_state(),
            "counters": dict(self.counters),
            "rng": _rng_state(self.device),
            "replay": manifest,
            "metrics_bytes": metrics_bytes,
        }
        loop = self.cfg.loop
        # The checkpoint after prefill is no snapshot when pretraining follows: the one after pretraining has the
        # same env steps, so the same snapshot name, and would only overwrite it.
        snapshot = (loop.keep_checkpoint_every_episodes > 0
                    and self.counters["train_episodes"] % loop.keep_checkpoint_every_episodes == 0
                    and self.counters["pretrain_updates"] >= loop.pretrain_updates)
        path = save_checkpoint(self.run_dir, int(self.counters["env_steps"]), payload, snapshot=snapshot)
        Replay.prune(self.run_dir / REPLAY_DIR, manifest["episode_ids"])
        return path

    # ----- pieces ------------------------------------------------------------------------------------------------
    def _sample_batch(self) -> dict[str, torch.Tensor]:
        loop = self.cfg.loop
        if self.agent_name == "drqv2":
            return to_torch_batch(self.replay.sample_nstep(self.cfg.drq.batch_size, self.cfg.drq.n_step,
                                                           self.cfg.drq.discount), self.device)
        return to_torch_batch(self.replay.sample_sequences(loop.batch_size, loop.seq_len, loop.replay_reward_priority,
                                                           loop.replay_priority_quantile), self.device)

    def _update(self) -> None:
        metrics = self.agent.update(self._sample_batch())
        self.counters["updates"] += 1
        for k, v in metrics.items():
            self._pending.setdefault(k, []).append(v.detach())
        if self.counters["updates"] % self.cfg.loop.log_every_updates == 0:
            self._flush_metrics()

    def _flush_metrics(self) -> None:
        if not self._pending:
            return
        means = {k: float(torch.stack(v).float().mean()) for k, v in self._pending.items()}
        self._pending = {}
        self.logger.log(means, self.counters["env_steps"], self.counters["updates"])

    def _collect(self, policy: Callable, seed: int) -> EpisodeStats:
        episode, stats = run_episode(self.env, policy, seed)
        self.replay.add_episode(episode)
        self.counters["env_steps"] += stats.length_steps
        return stats

    def evaluate(self, episodes: int, stream: int = 2) -> dict[str, float]:
        """``episodes`` policy-mode episodes (no exploration noise) on the eval env: ``eval/...`` metrics."""
        if self.eval_env is None:
            self.eval_env = self.make_eval_env()
        policy = agent_policy(self.agent, explore=False)
        stats = [run_episode(self.eval_env, policy, episode_seed(self.seed, stream,
                                                                 self.counters["train_episodes"] * 1000 + i))[1]
                 for i in range(episodes)]
        return {"eval/return": float(np.mean([s.return_ for s in stats])),
                "eval/length": float(np.mean([s.length_steps for s in stats])),
                "eval/out_of_area": float(np.mean([s.out_of_area for s in stats])),
                "eval/success": float(np.mean([s.success for s in stats]))}

    # ----- protocol ----------------------------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        loop = self.cfg.loop
        t0 = time.time()
        last_eval: dict[str, float] = {}
        with make_progress(self.progress_enabled) as progress:
            total = loop.prefill_episodes + loop.train_episodes
            task = progress.add_task("train", total=total,
                                     completed=self.counters["prefill_episodes"] + self.counters["train_episodes"])
            # Prefill with the random policy (extra episodes while the replay is shorter than one sequence).
            def prefill_pending() -> bool:
                return (self.counters["prefill_episodes"] < loop.prefill_episodes
                        or self.replay.num_steps < loop.seq_len)

            if prefill_pending():
                while prefill_pending():
                    i = self.counters["prefill_episodes"]
                    progress.update(task, description=f"prefill {i + 1}/{loop.prefill_episodes}")
                    stats = self._collect(random_policy(self.env.action_space, episode_seed(self.seed, 0, i)),
                                          episode_seed(self.seed, 0, i))
                    self.counters["prefill_episodes"] += 1
                    self.logger.log({"episode/return": stats.return_, "episode/length": stats.length_steps,
                                     "episode/out_of_area": float(stats.out_of_area), "episode/prefill": 1.0},
                                    self.counters["env_steps"], self.counters["updates"])
                    progress.advance(task)
                self.save()
            # Pretraining updates.
            if self.counters["pretrain_updates"] < loop.pretrain_updates:
                progress.update(task, description=f"pretrain {loop.pretrain_updates} updates")
                while self.counters["pretrain_updates"] < loop.pretrain_updates:
                    self._update()
                    self.counters["pretrain_updates"] += 1
                self._flush_metrics()
                self.save()
            # Episodes: one rollout, N updates, periodic evaluation and checkpoint.
            checkpoint_s = 0.0  # the previous episode's checkpoint write, logged with the next episode's times
            steal = StealMeter()
            while self.counters["train_episodes"] < loop.train_episodes:
                e = self.counters["train_episodes"]
                progress.update(task, description=f"episode {e + 1}/{loop.train_episodes} "
                                                  f"step {self.counters['env_steps']}")
                t_start = time.perf_counter()
                stats = self._collect(agent_policy(self.agent, explore=True, noise=self.episode_noise),
                                      episode_seed(self.seed, 1, e))
                self.logger.log({"episode/return": stats.return_, "episode/length": stats.length_steps,
                                 "episode/out_of_area": float(stats.out_of_area), "episode/prefill": 0.0},
                                self.counters["env_steps"], self.counters["updates"])
                t_rollout = time.perf_counter()
                for _ in range(loop.updates_per_episode):
                    self._update()
                self._flush_metrics()
                t_updates = time.perf_counter()
                self.counters["train_episodes"] += 1
                if self.counters["train_episodes"] % loop.eval_every_episodes == 0 and loop.eval_episodes > 0:
                    last_eval = self.evaluate(loop.eval_episodes)
                    self.logger.log(last_eval, self.counters["env_steps"], self.counters["updates"])
                    progress.console.log(f"episode {self.counters['train_episodes']} step {self.counters['env_steps']}"
                                         f" eval return {last_eval['eval/return']:.1f}")
                t_eval = time.perf_counter()
                # Where this episode's wall clock went, in seconds: the exploring rollout (acting included), its
                # updates (replay sampling included), the evaluation (0 where it had none), and the checkpoint
                # written after the previous episode (logged here, before this episode's checkpoint keeps the row),
                # and the share of the machine's CPU time the hypervisor gave to other guests since the last row
                # (cpu_steal.py; absent off Linux): a slow episode on a busy host is not slow code.
                times = {"time/rollout_s": t_rollout - t_start, "time/updates_s": t_updates - t_rollout,
                         "time/eval_s": t_eval - t_updates, "time/checkpoint_s": checkpoint_s}
                steal_frac = steal.lap()
                if steal_frac is not None:
                    times["time/steal_frac"] = steal_frac
                self.logger.log(times, self.counters["env_steps"], self.counters["updates"])
                checkpoint_s = 0.0
                if (self.counters["train_episodes"] % loop.checkpoint_every_episodes == 0
                        or self.counters["train_episodes"] == loop.train_episodes):
                    self.save()
                    checkpoint_s = time.perf_counter() - t_eval
                progress.advance(task)
        self.logger.flush()
        return {"counters": dict(self.counters), "last_eval": last_eval, "wall_s": time.time() - t0,
                "resumed_from": self.resumed_from}

    def close(self) -> None:
        self.logger.close()
        self.env.close()
        if self.eval_env is not None:
            self.eval_env.close()


def train(cfg: Config, agent_name: str, make_env: EnvFactory, make_eval_env: EnvFactory, run_dir: Path, seed: int = 0,
          init: Path | None = None, freeze: tuple[str, ...] = (), meta: dict[str, Any] | None = None,
          progress: bool = True, compile_updates: bool = False, device: torch.device | str = "cpu") -> dict[str, Any]:
    """Run (or resume) the protocol in ``run_dir`` with envs from the given factories; returns a summary."""
    trainer = Trainer(cfg, agent_name, make_env, make_eval_env, run_dir, seed, init, freeze, meta, progress,
                      compile_updates=compile_updates, device=device)
    try:
        return trainer.run()
    finally:
        trainer.close()


def resolve_config(args: TrainArgs) -> Config:
    """The preset with the args' overrides; a resumed run keeps its saved config (only train_episodes changes)."""
    saved = Path(args.run_dir) / "config.json"
    if saved.exists() and find_checkpoint(args.run_dir) is not None:
        cfg = Config.from_dict(json.loads(saved.read_text())["config"])
        have, wanted = cfg.to_dict(), apply_overrides(cfg, args.set).to_dict()
        for item in args.set:
            section, _, name = item.partition("=")[0].strip().partition(".")
            if wanted[section][name] != have[section][name]:
                raise ValueError(f"--set {item}: {saved} resumes with {section}.{name}="
                                 f"{have[section][name]!r}; start a new run dir to change it")
    else:
        cfg = apply_overrides(get_preset(args.preset), args.set)
        if args.max_episode_steps is not None:
            cfg.loop.max_episode_steps = args.max_episode_steps
    if args.train_episodes is not None:
        cfg.loop.train_episodes = args.train_episodes
    return cfg


def run_train(args: TrainArgs) -> dict[str, Any]:
    """Entry point of ``simreal train``: resolve the config, save it as run_dir/config.json, train or resume."""
    if args.num_threads is not None:
        torch.set_num_threads(args.num_threads)
    if args.retain_memory:
        retain_freed_memory()
    cfg = resolve_config(args)
    run_dir = Path(args.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    args_dict = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(args).items()}
    args_dict["freeze"] = list(args.freeze)
    atomic_write_text(run_dir / "config.json", json.dumps({"args": args_dict, "config": cfg.to_dict()}, indent=2))
    make = env_factory(args.env, args.gap, args.env_kwargs, cfg.loop.max_episode_steps)
    meta = {"env": args.env, "gap": args.gap, "env_kwargs": dict(args.env_kwargs),
            "max_episode_steps": cfg.loop.max_episode_steps, "seed": args.seed, "preset": cfg.preset}
    return train(cfg, args.agent, make, make, run_dir, args.seed, args.init, args.freeze, meta, args.progress,
                 compile_updates=args.compile, device=args.device)


def main() -> None:
    import tyro

    summary = run_train(tyro.cli(TrainArgs))
    print(json.dumps(summary["counters"]))


if __name__ == "__main__":
    main()
