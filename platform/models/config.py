"""Presets for the DayDreaming agent, its baselines and the training loop.

Three presets, built by :func:`get_preset`:

``smoke``
    For tests: tiny widths, sequences of 8, batch 4, a handful of updates, two
    short prefill episodes. One end-to-end run takes seconds on one CPU core.
``cpu``
    For a 2-core CPU: the paper's protocol shape (prefill, pretraining, N
    updates per episode) at reduced widths, batch and update counts, and
    gamma = 0.95 (see :func:`cpu`); a run is tens of minutes.
``paper``
    Exactly the DayDreaming paper (section II-C and III): k = 32, H = 15,
    batch 32, beta = 1, gamma = 0.99, lambda = 0.95, Adam lr 1e-4 for every
    network, 30 prefill episodes, 2000 pretraining updates, 200 updates per
    episode, 3 evaluation episodes every 5 training episodes. The paper does not
    give layer widths; they are DreamerV2's ``dmc`` config
    (danijar/dreamerv2 ``configs.yaml``, ``defaults`` + ``dmc``): RSSM deter 200,
    hidden 200, 32 x 32 categoricals; CNN encoder depth 48 with kernels
    [4, 4, 4, 4]; decoder depth 48 with kernels [5, 5, 6, 6]; reward, critic and
    actor MLPs 4 x 400 ELU; KL balance 0.8 and free nats 1.0; actor min std 0.1;
    actor entropy 1e-4; slow critic copied every 100 updates; Adam eps 1e-5 and
    gradient clipping at norm 100.

Every field is documented where it is declared and validated in
``__post_init__`` (``ValueError`` naming the field).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal

AgentName = Literal["daydreaming", "dreamerv2", "drqv2"]
PresetName = Literal["smoke", "cpu", "paper"]
AGENT_NAMES: tuple[str, ...] = ("daydreaming", "dreamerv2", "drqv2")
PRESET_NAMES: tuple[str, ...] = ("smoke", "cpu", "paper")


def _positive(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be > 0, got {name}={value!r}")


def _non_negative(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value >= 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be >= 0, got {name}={value!r}")


def _unit_interval(obj: Any, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{type(obj).__name__}.{name} must be in [0, 1], got {name}={value!r}")


@dataclass
class WorldModelConfig:
    """RSSM world model (eqs. (1)-(6)); shared by DayDreaming and DreamerV2."""

    deter_dim: int = 200
    """Size of the GRU's deterministic state h_t (eq. (1a))."""
    hidden_dim: int = 200
    """Width of the RSSM's hidden layers (GRU input, prior and posterior MLPs)."""
    stoch_groups: int = 32
    """Number of categorical variables in z_t (eq. (1b), (1c))."""
    stoch_classes: int = 32
    """Classes per categorical variable in z_t."""
    unimix: float = 0.0
    """Mix of the uniform distribution into every categorical (DreamerV3's 0.01); 0 disables it."""
    cnn_depth: int = 48
    """Channels of the first encoder/decoder conv; layers use 1x, 2x, 4x, 8x this."""
    mlp_units: int = 400
    """Width of the reward, continue, actor and critic MLPs."""
    mlp_layers: int = 4
    """Hidden layers in those MLPs."""
    contrast_dim: int = 128
    """Size of the projections compared by InfoNCE (eq. (3))."""
    contrast_negatives: Literal["batch", "sequence"] = "batch"
    """InfoNCE negatives: every other sample of the batch (B*T, CURL style, a superset of eq. (3)'s), or only the
    other time steps of the same sequence (eq. (3) read literally)."""
    momentum_tau: float = 0.05
    """EMA rate of the momentum encoder per update: theta_m <- (1 - tau) theta_m + tau theta (CURL uses 0.05)."""
    crop_pad_px: int = 4
    """Random crop: the image is padded by this many pixels (edge replicate) and cropped back; 0 disables it."""
    augment_online: bool = True
    """True: the online encoder's view is randomly cropped too (both views of eq. (3) cropped, CURL style). False:
    the online encoder, and so the RSSM and reward head, see the uncropped image the agent acts on, and only the
    momentum encoder's view is cropped; the shift invariance then does not blur absolute positions."""
    kl_scale: float = 1.0
    """beta in eq. (6)."""
    kl_balance: float = 0.8
    """DreamerV2 KL balancing: weight of the prior-side term alpha in alpha*KL[sg(q)||p] + (1-alpha)*KL[q||sg(p)]."""
    kl_free_nats: float = 1.0
    """Free nats: the KL loss is max(mean KL, free) (DreamerV2 dmc: 1.0); 0 disables it."""
    predict_continue: bool = True
    """Add a Bernoulli continue head for 1 - is_terminal (not in the paper; the envs terminate when out of area)."""
    image_loss_scale: float = 1.0
    """DreamerV2 only: weight of the image reconstruction log-likelihood."""
    reward_loss_scale: float = 1.0
    """Weight of the reward log-likelihood J^R in eq. (6) (1 is the paper's ELBO; DreamerV2's ``loss_scales.reward``)."""
    reward_dist: Literal["mse", "twohot"] = "mse"
    """The reward head's p(r_t | s_t) of eq. (4). 'mse': a unit-variance Gaussian around one output (DreamerV2 dmc,
    and the paper). 'twohot' (not in the paper; DreamerV3's reward head): a softmax over ``reward_bins`` values evenly
    spaced on [reward_bins_low, reward_bins_high], trained by cross-entropy against the reward's two-hot encoding,
    its mean the imagined reward; the output layer starts at zero. Under the Gaussian a frame inside eq. (11)'s 7 mm
    radius (reward 1 where its neighbours score ~0.77) costs 0.5 * 0.23^2 = 0.026 nats when missed, so a replay's
    few such frames hardly move the head; as a class of its own the same miss costs nats."""
    reward_high_weight: float = 1.0
    """Weight of J^R on the frames whose reward is at least ``reward_high_threshold`` (1, the default, is eq. (6) as
    written; losses.reward_frame_weights). Not in the paper: a heavier loss on the rare goal frames, for a head that
    stays flat inside the radius while the replay holds only a few of them. Applies to either ``reward_dist``."""
    reward_high_threshold: float = 0.9
    """The reward from which a frame counts as high for ``reward_high_weight``: eq. (11) gives 1 inside the 7 mm radius
    and at most 0.8 outside."""
    reward_bins: int = 57
    """Number of two-hot bins ('twohot' only): 57 on [-0.2, 1.2] puts one every 0.025, eq. (11)'s -0.1 and 1 on bins."""
    reward_bins_low: float = -0.2
    """Lowest two-hot bin ('twohot' only); rewards below it are encoded as it. Eq. (11) rewards lie in [-0.1, 1]."""
    reward_bins_high: float = 1.2
    """Highest two-hot bin ('twohot' only); rewards above it are encoded as it."""
    lr: float = 1e-4
    """Adam learning rate of the world model."""
    adam_eps: float = 1e-5
    """Adam epsilon of every optimizer."""
    grad_clip_norm: float = 100.0
    """Global gradient-norm clip of every optimizer."""
    precision: Literal["float32", "bfloat16"] = "float32"
    """Precision of the world-model and actor-critic updates (DayDreaming, DreamerV2). 'bfloat16' is mixed precision,
    as DreamerV2 trains (its ``precision: 16``, in float16): the updates' forward passes run under bf16 autocast
    (convs and matmuls in bf16), while the weights, the optimizer state, the GRU state h_t, every output layer
    (logits, means, values), the InfoNCE similarities and every loss stay float32 (nets.FloatLinear). So does the
    posterior filter's recurrence over T (B rows a step; bf16 matmuls that small ran slower than float32 here), while
    imagination (B*T rows a step) runs in bf16. Acting stays float32. On CPUs with AMX (bf16 matmuls ~7x float32 at
    2048^2) it is ~1.5x faster under --compile (benchmarks/train.py); on CPUs without AMX or AVX512-BF16 it is ~1.8x
    slower (emulated bf16), and the Trainer prints a warning (nets.cpu_has_native_bf16)."""

    def __post_init__(self) -> None:
        _positive(self, "deter_dim", "hidden_dim", "stoch_groups", "stoch_classes", "cnn_depth", "mlp_units",
                  "contrast_dim", "lr", "adam_eps", "grad_clip_norm")
        _non_negative(self, "mlp_layers", "crop_pad_px", "kl_scale", "kl_free_nats", "image_loss_scale",
                      "reward_loss_scale", "reward_high_weight")
        if not math.isfinite(self.reward_high_threshold):
            raise ValueError(f"WorldModelConfig.reward_high_threshold must be finite, got {self.reward_high_threshold=}")
        _unit_interval(self, "unimix", "momentum_tau", "kl_balance")
        if self.stoch_classes < 2:
            raise ValueError(f"WorldModelConfig.stoch_classes must be >= 2, got {self.stoch_classes=}")
        if self.contrast_negatives not in ("batch", "sequence"):
            raise ValueError(f"WorldModelConfig.contrast_negatives must be 'batch' or 'sequence', got {self.contrast_negatives=}")
        if self.precision not in ("float32", "bfloat16"):
            raise ValueError(f"WorldModelConfig.precision must be 'float32' or 'bfloat16', got {self.precision=}")
        if self.reward_dist not in ("mse", "twohot"):
            raise ValueError(f"WorldModelConfig.reward_dist must be 'mse' or 'twohot', got {self.reward_dist=}")
        if self.reward_bins < 2:
            raise ValueError(f"WorldModelConfig.reward_bins must be >= 2, got {self.reward_bins=}")
        if not (math.isfinite(self.reward_bins_low) and math.isfinite(self.reward_bins_high)
                and self.reward_bins_low < self.reward_bins_high):
            raise ValueError("WorldModelConfig.reward_bins_low must be finite and below reward_bins_high, got "
                             f"{self.reward_bins_low=}, {self.reward_bins_high=}")


@dataclass
class BehaviorConfig:
    """Actor-critic in imagination (eqs. (7)-(10))."""

    imag_horizon: int = 15
    """H: imagined steps per rollout (eq. (8))."""
    discount: float = 0.99
    """gamma in eq. (8)."""
    lambda_: float = 0.95
    """lambda in eq. (8)."""
    actor_grad: Literal["reinforce", "dynamics"] = "reinforce"
    """Actor gradient: 'reinforce' is eq. (10) (log-prob times advantage); 'dynamics' backpropagates V_lambda through
    the world model (DreamerV2's dmc choice)."""
    actor_entropy: float = 1e-4
    """Weight of the actor's entropy bonus."""
    actor_min_std: float = 0.1
    """Lower bound of the actor's Gaussian std (in normalised action units)."""
    actor_max_std: float = 1.0
    """Upper bound of the actor's Gaussian std."""
    slow_critic_every: int = 100
    """The target critic used for V_lambda is copied from the critic every this many updates."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-4
    """Adam learning rate of the critic."""
    intrinsic_scale: float = 0.0
    """Weight of the ensemble-disagreement bonus (models/explore.py) added to the imagined reward of eq. (4) during
    training; 0 disables it and builds no ensemble (not in the paper). With ``disagreement_target='stoch'`` it
    multiplies a spread normalised to mean 1; with ``'reward'`` a spread in reward units (the kappa of reward +
    kappa * std, an upper confidence bound)."""
    disagreement_target: Literal["stoch", "reward"] = "stoch"
    """What the ensemble predicts from s_t: 'stoch', the next stochastic state z_{t+1} (Plan2Explore); 'reward',
    the reward r_t (an ensemble of reward heads: optimism where the reward is unknown)."""
    intrinsic_grad: bool = False
    """Differentiate the bonus through the imagined features (with actor_grad='dynamics'), so that the actor climbs
    it directly, as it climbs eq. (4)'s reward; False: the actor sees it only through the critic."""
    disagreement_models: int = 4
    """Members of the disagreement ensemble (used only when intrinsic_scale > 0)."""
    disagreement_units: int = 64
    """Hidden width of each ensemble member (one hidden ELU layer)."""
    disagreement_lr: float = 3e-4
    """Adam learning rate of the ensemble."""
    count_scale: float = 0.0
    """Weight of the count bonus (models/explore.py, ``LatentCounts``) added to the imagined reward of eq. (4): the
    bonus is 1 / sqrt(1 + n), n the decayed count of the state's hashed grid cell over the posterior states of
    past batches, so a state in a cell never counted earns ``count_scale`` per step; 0 disables it (not in the paper).
    It has no gradient (the actor sees it through the critic) and combines with ``intrinsic_scale``."""
    count_bits: int = 16
    """The count table holds ``2**count_bits`` cells (hashed; used only when count_scale > 0)."""
    count_dims: int = 6
    """Random projections of the latent features whose grid cells are counted."""
    count_width: float = 1.0
    """Width of a grid cell along each projection, in running stds of that projection."""
    count_decay: float = 0.99
    """Every count is multiplied by this before each batch is counted (the table follows the moving features)."""
    count_tables: int = 1
    """Independent count tables, each with its own ``count_dims`` projections; the bonus is the mean of theirs."""
    reward_offset: float = 0.0
    """A constant added to every imagined step's reward of eq. (4) (not in the paper; 0 disables it): the control
    for a count bonus that is near-uniform (cells so fine that every state is new, studies/learning run 83), which
    then acts as a constant per-step reward; a positive one favours imagined states that do not end the episode."""

    def __post_init__(self) -> None:
        _positive(self, "imag_horizon", "slow_critic_every", "actor_lr", "critic_lr", "actor_min_std",
                  "disagreement_units", "disagreement_lr")
        _non_negative(self, "actor_entropy", "intrinsic_scale", "count_scale")
        _positive(self, "count_dims", "count_width", "count_tables")
        if not 1 <= self.count_bits <= 24:
            raise ValueError(f"BehaviorConfig.count_bits must be in [1, 24] (a table of 2**count_bits cells), "
                             f"got {self.count_bits=}")
        if not 0.0 < self.count_decay <= 1.0:
            raise ValueError(f"BehaviorConfig.count_decay must be in (0, 1], got {self.count_decay=}")
        if not math.isfinite(self.reward_offset):
            raise ValueError(f"BehaviorConfig.reward_offset must be a finite number, got {self.reward_offset=}")
        if self.disagreement_models < 2:
            raise ValueError(f"BehaviorConfig.disagreement_models must be >= 2, got {self.disagreement_models=}")
        _unit_interval(self, "discount", "lambda_")
        if self.actor_grad not in ("reinforce", "dynamics"):
            raise ValueError(f"BehaviorConfig.actor_grad must be 'reinforce' or 'dynamics', got {self.actor_grad=}")
        if self.intrinsic_grad and self.actor_grad != "dynamics":
            raise ValueError(f"BehaviorConfig.intrinsic_grad needs actor_grad='dynamics' (only it differentiates the "
                             f"imagined rewards), got {self.actor_grad=}")
        if self.disagreement_target not in ("stoch", "reward"):
            raise ValueError(f"BehaviorConfig.disagreement_target must be 'stoch' or 'reward', got {self.disagreement_target=}")
        if not self.actor_max_std > self.actor_min_std:
            raise ValueError(f"BehaviorConfig.actor_max_std must exceed actor_min_std, got {self.actor_max_std=}, {self.actor_min_std=}")


@dataclass
class DrQConfig:
    """DrQ-v2 baseline (Yarats et al. 2021), model free; defaults are its DMC values."""

    cnn_channels: int = 32
    """Channels of every encoder conv (3x3; the first has stride 2)."""
    feature_dim: int = 50
    """Size of the trunk (Linear + LayerNorm + tanh) on top of the encoder."""
    hidden_dim: int = 1024
    """Width of the actor and twin-critic MLPs."""
    batch_size: int = 256
    """Transitions per update."""
    n_step: int = 3
    """n in the n-step TD target."""
    discount: float = 0.99
    """gamma of the TD target."""
    critic_tau: float = 0.01
    """EMA rate of the target critic."""
    std_init: float = 1.0
    """Exploration std at env step 0 (linear schedule)."""
    std_final: float = 0.1
    """Exploration std after std_decay_steps env steps."""
    std_decay_steps: int = 100_000
    """Env steps over which the exploration std decays linearly."""
    std_clip: float = 0.3
    """Clip of the target-policy smoothing noise."""
    crop_pad_px: int = 4
    """Random-shift augmentation: pad (edge replicate) and crop back by this many pixels."""
    lr: float = 1e-4
    """Adam learning rate of encoder, actor and critic."""

    def __post_init__(self) -> None:
        _positive(self, "cnn_channels", "feature_dim", "hidden_dim", "batch_size", "n_step", "std_decay_steps", "lr")
        _non_negative(self, "std_init", "std_final", "std_clip", "crop_pad_px")
        _unit_interval(self, "discount", "critic_tau")


@dataclass
class LoopConfig:
    """The paper's training protocol (section III-A) and the replay."""

    seq_len: int = 32
    """k: length of the sequences the world model trains on."""
    batch_size: int = 32
    """Sequences per world-model update."""
    prefill_episodes: int = 30
    """Episodes collected with the uniform random policy before any update."""
    pretrain_updates: int = 2000
    """Updates after prefill and before the first policy episode."""
    updates_per_episode: int = 200
    """Updates after each collected training episode."""
    train_episodes: int = 100
    """Policy episodes collected after prefill (the run ends after these)."""
    eval_every_episodes: int = 5
    """Evaluate every this many training episodes."""
    eval_episodes: int = 3
    """Episodes per evaluation (policy mode, no exploration noise)."""
    replay_capacity_steps: int = 1_000_000
    """Replay capacity in stored frames; the oldest episodes are evicted beyond it."""
    max_episode_steps: int | None = None
    """Override of the env's 200-step truncation (None keeps the env's)."""
    checkpoint_every_episodes: int = 1
    """Write a checkpoint every this many training episodes (also after prefill and after pretraining)."""
    keep_checkpoint_every_episodes: int = 0
    """Also keep, as ``snapshots/ckpt_{step}.pt``, each checkpoint written when the training episodes are a multiple
    of this (the one after pretraining included): the run at earlier points, for ``simreal evaluate`` and
    scripts/diagnose_stall.py; 0 keeps only the latest (not in the paper). Runs resume from the latest only."""
    log_every_updates: int = 50
    """Average and log update metrics every this many updates."""
    action_noise_beta: float = 0.0
    """Spectral exponent of the exploration noise of the training episodes (models/action_noise.py): 0 draws it
    white, fresh each step (the agents' own sampling, the papers'); beta > 0 draws each episode's noise as one
    sequence with power ~ 1/f^beta (1 pink, 2 red), same per-step std, correlated across steps (not in the paper)."""
    action_noise_steps: int | None = None
    """Length in steps of each episode's noise sequence (action_noise_beta > 0), of which the episode uses its first
    steps: None makes it the episode's length, so its slowest component is one cycle per episode; a longer one puts
    power into drifts slower than the episode (studies/learning's run 44 drew 1,000 steps for 200-step Reach
    episodes; not in the paper)."""
    replay_reward_priority: float = 0.0
    """Fraction of each world-model batch's sequences drawn to contain a high-reward frame (Replay.sample_sequences;
    daydreaming and dreamerv2): 0 samples uniformly (the paper); e.g. 0.25 makes a quarter of the sequences, and so
    of the imagination starts, cover the states nearest the goal the replay holds (not in the paper)."""
    replay_priority_quantile: float = 0.98
    """The high-reward frames of replay_reward_priority: those whose reward is at least this quantile of the
    replay's rewards (0.98: the top 2%; 1: only the highest reward seen)."""

    def __post_init__(self) -> None:
        _positive(self, "seq_len", "batch_size", "eval_every_episodes", "replay_capacity_steps",
                  "checkpoint_every_episodes", "log_every_updates")
        _non_negative(self, "prefill_episodes", "pretrain_updates", "updates_per_episode", "train_episodes",
                      "eval_episodes", "keep_checkpoint_every_episodes")
        if self.max_episode_steps is not None and self.max_episode_steps <= 0:
            raise ValueError(f"LoopConfig.max_episode_steps must be > 0 or None, got {self.max_episode_steps=}")
        beta = self.action_noise_beta
        if isinstance(beta, bool) or not (isinstance(beta, (int, float)) and math.isfinite(beta) and beta >= 0):
            raise ValueError(f"LoopConfig.action_noise_beta must be a finite number >= 0 (0 white, 1 pink), "
                             f"got {self.action_noise_beta=}")
        steps = self.action_noise_steps
        if steps is not None and (isinstance(steps, bool) or not isinstance(steps, int) or steps < 1):
            raise ValueError(f"LoopConfig.action_noise_steps must be a whole number of steps >= 1 or None (the "
                             f"episode's length), got {self.action_noise_steps=}")
        _unit_interval(self, "replay_reward_priority", "replay_priority_quantile")


@dataclass
class Config:
    """A whole preset: world model, behaviour, DrQ-v2 and loop settings."""

    preset: str = "paper"
    """Name of the preset this config was built from."""
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    """World-model settings (DayDreaming, DreamerV2)."""
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    """Actor-critic settings (DayDreaming, DreamerV2)."""
    drq: DrQConfig = field(default_factory=DrQConfig)
    """DrQ-v2 settings."""
    loop: LoopConfig = field(default_factory=LoopConfig)
    """Training-protocol settings."""

    def __post_init__(self) -> None:
        if self.preset not in PRESET_NAMES:
            raise ValueError(f"Config.preset must be one of {PRESET_NAMES}, got {self.preset=}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Config":
        """Rebuild a config written by :meth:`to_dict` (unknown keys raise ValueError naming them)."""
        parts: dict[str, Any] = {}
        sub = {"world_model": WorldModelConfig, "behavior": BehaviorConfig, "drq": DrQConfig, "loop": LoopConfig}
        for key, value in data.items():
            if key in sub:
                known = {f.name for f in dataclasses.fields(sub[key])}
                unknown = set(value) - known
                if unknown:
                    raise ValueError(f"config.{key} has unknown fields {sorted(unknown)}")
                parts[key] = sub[key](**value)
            elif key == "preset":
                parts[key] = value
            else:
                raise ValueError(f"config has unknown field {key!r}")
        return cls(**parts)


def _parse_value(text: str, current: Any, name: str) -> Any:
    """``text`` as the type of the field's current value (bool, int, float, str; None only for optional fields)."""
    if text.lower() in ("none", "null"):
        return None
    try:
        if isinstance(current, bool):
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return text.lower() in ("true", "1")
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
        if current is None:
            for cast in (int, float):
                try:
                    return cast(text)
                except ValueError:
                    pass
        return text
    except ValueError:
        raise ValueError(f"config override {name}={text!r}: expected a {type(current).__name__}") from None


def apply_overrides(cfg: Config, overrides: tuple[str, ...] | list[str]) -> Config:
    """A new config with ``section.field=value`` overrides, e.g. ``world_model.reward_loss_scale=10``.

    Unknown sections or fields and values of the wrong type raise ``ValueError``
    naming them; the result is validated like any config.
    """
    data = cfg.to_dict()
    for item in overrides:
        key, sep, text = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot:
            raise ValueError(f"config override {item!r}: expected section.field=value, e.g. loop.batch_size=8")
        if section not in data or not isinstance(data[section], dict):
            sections = [k for k, v in data.items() if isinstance(v, dict)]
            raise ValueError(f"config override {item!r}: unknown section {section!r} (one of {sections})")
        if name not in data[section]:
            raise ValueError(f"config override {item!r}: {section} has no field {name!r}")
        data[section][name] = _parse_value(text.strip(), data[section][name], key)
    return Config.from_dict(data)


def paper() -> Config:
    """The DayDreaming paper's settings with DreamerV2-dmc widths (see the module docstring)."""
    return Config(preset="paper")


def cpu() -> Config:
    """Reduced widths and update counts for a 2-core CPU (tens of minutes for a Reach-sim run).

    ``prefill_episodes=15``: Reach-sim starts the EE uniformly in the whole motion area, so random episodes are
    often 1 step long (3 of the 5 prefill episodes of seed 0 were: 181 frames in all), and 200 pretraining updates
    of 16 x 32 frames on so few frames overfit the world model and collapsed the actor's entropy to near its
    minimum std before the first policy episode. 15 random episodes (about 1,900 frames at the random policy's
    mean length of 126 steps) cost a few seconds of env time.

    ``updates_per_episode=25``: on a 2-core CPU a run is bound by updates (0.35-0.8 s each), while an episode costs
    under 1.5 s of env and acting time, so data is nearly free; early policy episodes leave the area within 10-30
    steps, and 50 updates after each of them replayed those few frames hundreds of times. 25 updates per episode
    collect twice the data for the same compute.

    ``train_episodes=300``: about 55 minutes on a 2-core Xeon with 321 GFLOP/s fp32 matmuls (the first 150 take
    26-29 min there, the last 150, at up to 200 steps each, ~0.18 min apiece); on a machine with 82 GFLOP/s, 150
    episodes took an hour. Stop a run early with SIGTERM: evaluation uses the last checkpoint, written after every
    episode, and re-running the command resumes it.

    ``discount=0.95`` (the paper's 0.99 stays in ``paper``): Reach's reward (eq. (11)) is dense, rising towards the goal at
    every step (the scripted expert scores 193.6 of a possible 200), so an effective horizon of 1 / (1 - 0.95) = 20
    steps still sees where the reward rises. At 0.99 the critic's
    scale (~64 at the stall) drowned the reward head's slope near the goal and 2 of 3 seeds stalled at 130-147; at
    0.95 all 3 seeds reached an evaluation return of 150 within 35 minutes on a 2-core Xeon with 321 GFLOP/s fp32
    matmuls (studies/learning/README.md, runs 17-19).
    """
    return Config(
        preset="cpu",
        world_model=WorldModelConfig(deter_dim=128, hidden_dim=128, stoch_groups=16, stoch_classes=16, cnn_depth=16,
                                     mlp_units=128, mlp_layers=2, contrast_dim=64, lr=3e-4),
        behavior=BehaviorConfig(imag_horizon=15, discount=0.95, actor_grad="dynamics", actor_lr=1e-4,
                                critic_lr=1e-4, slow_critic_every=50),
        drq=DrQConfig(cnn_channels=16, feature_dim=50, hidden_dim=256, batch_size=128, std_decay_steps=20_000),
        loop=LoopConfig(seq_len=32, batch_size=16, prefill_episodes=15, pretrain_updates=200, updates_per_episode=25,
                        train_episodes=300, replay_capacity_steps=200_000),
    )


def smoke() -> Config:
    """Tiny everything, for tests: one end-to-end run takes seconds on one core."""
    return Config(
        preset="smoke",
        world_model=WorldModelConfig(deter_dim=16, hidden_dim=16, stoch_groups=4, stoch_classes=4, cnn_depth=4,
                                     mlp_units=16, mlp_layers=1, contrast_dim=8),
        behavior=BehaviorConfig(imag_horizon=4, slow_critic_every=2),
        drq=DrQConfig(cnn_channels=4, feature_dim=8, hidden_dim=16, batch_size=8, std_decay_steps=100),
        loop=LoopConfig(seq_len=8, batch_size=4, prefill_episodes=2, pretrain_updates=2, updates_per_episode=2,
                        train_episodes=2, eval_every_episodes=2, eval_episodes=1, replay_capacity_steps=10_000,
                        max_episode_steps=12, log_every_updates=2),
    )


PRESETS = {"smoke": smoke, "cpu": cpu, "paper": paper}


def get_preset(name: str) -> Config:
    """Build a fresh :class:`Config` for preset ``name`` ('smoke', 'cpu' or 'paper')."""
    if name not in PRESETS:
        raise ValueError(f"preset must be one of {PRESET_NAMES}, got {name=}")
    return PRESETS[name]()
