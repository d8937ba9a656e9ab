"""Colored exploration noise (models/action_noise.py): its marginal variance and spectrum, the per-episode
sequences, the agents' use of a given draw, a smoke training run whose episodes act with red noise, and its
checkpoint loaded to explore with the same noise."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

import gymnasium as gym

import simreal.envs  # noqa: F401  (registers the ids)
from simreal.models import TrainArgs, load_policy, run_train
from simreal.models.action_noise import EpisodeNoise, colored_noise
from simreal.models.agents import make_agent
from simreal.models.config import apply_overrides, get_preset
from simreal.models.train import Trainer, env_factory, episode_horizon, noise_horizon
from simreal.constants import OBS_IMAGE

torch.set_num_threads(1)


def draws(beta: float, steps: int, n: int, seed: int = 0) -> np.ndarray:
    gen = torch.Generator().manual_seed(seed)
    return colored_noise(beta, steps, n, generator=gen).numpy()  # (steps, n)


@pytest.mark.parametrize("beta", [0.0, 0.5, 1.0, 2.0])
@pytest.mark.parametrize("steps", [1, 199, 200])  # one step, odd and even lengths (without and with a Nyquist term)
def test_every_step_has_unit_variance(beta, steps):
    x = draws(beta, steps, 2000)
    assert x.shape == (steps, 2000) and x.dtype == np.float32
    per_step = x.var(axis=1)  # across 2000 independent sequences, at each step
    assert abs(per_step.mean() - 1.0) < 0.05, per_step.mean()
    assert np.all(np.abs(per_step - 1.0) < 0.2)


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_power_spectrum_falls_as_one_over_f_to_the_beta(beta):
    steps = 256
    x = draws(beta, steps, 500, seed=1)
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).mean(axis=1)  # mean periodogram over the sequences
    f = np.fft.rfftfreq(steps)
    band = slice(2, -1)  # above the 1/steps cutoff, below Nyquist
    slope = np.polyfit(np.log(f[band]), np.log(power[band]), 1)[0]
    assert abs(slope + beta) < 0.1, slope


def test_correlation_across_steps_grows_with_beta():
    lag1 = {}
    for beta in (0.0, 1.0, 2.0):
        x = draws(beta, 200, 1000, seed=2)
        lag1[beta] = float(np.mean(x[1:] * x[:-1]) / np.mean(x * x))
    assert abs(lag1[0.0]) < 0.02 and 0.3 < lag1[1.0] < lag1[2.0], lag1


@pytest.mark.parametrize("beta", [-0.5, float("nan"), float("inf"), True])
def test_a_bad_beta_is_refused_with_one_line(beta):
    with pytest.raises(ValueError, match="beta must be a finite number >= 0") as err:
        colored_noise(beta, 10, 1)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="EpisodeNoise: beta"):
        EpisodeNoise(beta, 10, 1)


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "none"])
def test_config_refuses_a_bad_action_noise_beta(value):
    with pytest.raises(ValueError, match="LoopConfig.action_noise_beta must be a finite number >= 0") as err:
        apply_overrides(get_preset("smoke"), [f"loop.action_noise_beta={value}"])
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("value", ["0", "-5", "1.5", "true"])
def test_config_refuses_a_bad_action_noise_steps(value):
    with pytest.raises(ValueError, match="LoopConfig.action_noise_steps must be a whole number of steps >= 1 or None") as err:
        apply_overrides(get_preset("smoke"), [f"loop.action_noise_steps={value}"])
    assert "\n" not in str(err.value)
    assert apply_overrides(get_preset("smoke"), ["loop.action_noise_steps=1000"]).loop.action_noise_steps == 1000
    assert apply_overrides(get_preset("smoke"), ["loop.action_noise_steps=none"]).loop.action_noise_steps is None


def test_episode_noise_steps_through_one_sequence_per_episode():
    torch.manual_seed(5)
    noise = EpisodeNoise(1.0, horizon=4, dims=3)
    first = torch.stack([noise.next(is_first=t == 0) for t in range(4)])
    torch.manual_seed(5)
    assert torch.equal(first, colored_noise(1.0, 4, 3))  # the steps of one episode are one sequence's rows
    fifth = noise.next(is_first=False)  # past the horizon: a fresh sequence, not an IndexError
    again = noise.next(is_first=True)  # a new episode starts a new sequence
    assert fifth.shape == again.shape == (3,)
    assert not torch.equal(fifth, first[0]) and not torch.equal(again, fifth)


@pytest.mark.parametrize("name", ["daydreaming", "drqv2"])
def test_agents_act_with_the_given_standard_normal_draw(name):
    cfg = get_preset("smoke")
    torch.manual_seed(0)
    agent = make_agent(name, cfg, action_dim=4, image_hw=(64, 64))
    obs = {OBS_IMAGE: torch.randint(0, 255, (2, 64, 64, 3), dtype=torch.uint8)}
    first = torch.ones(2, dtype=torch.bool)

    def act(explore: bool, noise: torch.Tensor | None = None) -> torch.Tensor:
        torch.manual_seed(1)  # the same posterior sample of the latent (daydreaming) in every call
        return agent.act(obs, first, None, explore=explore, noise=noise)[0]

    mode = act(False)
    torch.testing.assert_close(act(True, torch.zeros(2, 4)), mode)  # no noise: the policy's mean
    assert not torch.allclose(act(True), mode)  # while a white draw moves it
    z = torch.full((2, 4), 0.05)
    small = act(True, z)
    std = (small - mode) / z  # mean + std * noise (inside the [-1, 1] clamp)
    if name == "drqv2":
        torch.testing.assert_close(std, torch.full_like(std, agent.exploration_std()))
    else:
        assert torch.all(std >= cfg.behavior.actor_min_std - 1e-5) and torch.all(std <= cfg.behavior.actor_max_std + 1e-5)
        torch.testing.assert_close(act(True, 2 * z) - mode, 2 * (small - mode))
    with pytest.raises(ValueError, match="act noise"):
        agent.act(obs, first, None, explore=True, noise=torch.zeros(2, 3))


def test_episode_noise_sequences_are_as_long_as_the_env_truncates():
    """One sequence per episode of the env's real length: Reach truncates itself at 200 steps (gymnasium's spec has no
    limit), a max_episode_steps override lands in gymnasium's TimeLimit, and the smaller one applies."""
    assert episode_horizon(gym.make("simreal/Reach-sim-v0")) == 200
    assert episode_horizon(gym.make("simreal/Reach-sim-v0", max_episode_steps=37)) == 37
    assert episode_horizon(gym.make("simreal/Reach-sim-v0", max_episode_steps=500)) == 200


def test_noise_sequences_take_loop_action_noise_steps_or_the_episode_length(tmp_path):
    """``loop.action_noise_steps`` sets the sequence length the training loop draws (run 44's 1,000 steps for
    200-step Reach episodes); unset, it is the env's episode length."""
    env = gym.make("simreal/Reach-sim-v0")
    assert noise_horizon(env, None) == episode_horizon(env) == 200 and noise_horizon(env, 1000) == 1000
    env.close()
    make = env_factory("simreal/Reach-sim-v0")
    for steps, horizon in ((None, 200), (1000, 1000)):
        cfg = apply_overrides(get_preset("smoke"), ["loop.action_noise_beta=1", f"loop.action_noise_steps={steps}"])
        trainer = Trainer(cfg, "daydreaming", make, make, tmp_path / f"run{steps}", seed=0, progress=False,
                          print_fn=lambda _: None)
        assert trainer.episode_noise is not None and trainer.episode_noise.horizon == horizon
        trainer.env.close()


def _mean_step_change(run_dir: Path, prefill: int) -> float:
    files = sorted((run_dir / "replay").glob("ep_*.npz"), key=lambda p: int(p.stem[3:]))[prefill:]
    changes = [np.diff(np.load(f)["action"][1:], axis=0) for f in files]  # frame 0 holds no action
    return float(np.mean(np.concatenate(changes) ** 2))


@pytest.fixture(scope="module")
def smoke_runs(tmp_path_factory) -> dict[float, tuple[Path, dict]]:
    """Smoke runs with the default white noise and with red noise (beta = 2), same seed: run dir and summary."""
    runs = {}
    for beta in (0.0, 2.0):
        run_dir = tmp_path_factory.mktemp(f"beta{beta}")
        runs[beta] = run_dir, run_train(TrainArgs(env="simreal/Reach-sim-v0", agent="daydreaming", preset="smoke",
                                                  run_dir=run_dir, progress=False, num_threads=1, train_episodes=4,
                                                  set=(f"loop.action_noise_beta={beta}",)))
    return runs


def test_training_episodes_act_with_correlated_noise(smoke_runs):
    """The two smoke runs: the red run's actions change less from step to step (the actor's std is the same; only
    the draws' correlation differs). The smoke episodes are short (6-20 steps) and the untrained actor's mean moves
    too, so the margin is ~2x, not the ~100x of the draws alone; with the noise not wired into the loop the two runs
    would be identical."""
    change = {}
    for beta, (run_dir, summary) in smoke_runs.items():
        saved = json.loads((run_dir / "config.json").read_text())
        assert saved["config"]["loop"]["action_noise_beta"] == beta
        change[beta] = _mean_step_change(run_dir, summary["counters"]["prefill_episodes"])
    assert change[2.0] < 0.6 * change[0.0], change


def _loaded_draws(run_dir: Path, steps: int) -> list[list]:
    """Two episodes of up to ``steps`` each with ``load_policy(run_dir, explore=True)`` on Reach: the ``noise``
    argument each step handed the real agent's act_numpy (recorded by wrapping the bound method), per episode."""
    policy = load_policy(run_dir, explore=True)
    env = gym.make("simreal/Reach-sim-v0")
    policy.check_env(env, "simreal/Reach-sim-v0")
    act_numpy, episodes = policy.agent.act_numpy, []

    def recording(obs, is_first, state, explore, noise=None):
        episodes[-1].append(noise)
        return act_numpy(obs, is_first, state, explore, noise)

    policy.agent.act_numpy = recording
    for episode in range(2):
        obs, _ = env.reset(seed=episode)
        policy.reset()
        episodes.append([])
        if episode == 0:
            torch.manual_seed(7)  # the first call draws the episode's sequence from the global generator first
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(policy(obs))
            if terminated or truncated:
                break
    env.close()
    return episodes


def test_loaded_policy_explores_with_the_checkpoints_noise(smoke_runs):
    """``load_policy(..., explore=True)`` samples as the run's training episodes did: a red-noise checkpoint gets
    one colored sequence of the env's episode length (200 on Reach) per episode, a white one the agent's own draws."""
    red_dir, white_dir = smoke_runs[2.0][0], smoke_runs[0.0][0]
    first, second = _loaded_draws(red_dir, steps=30)
    torch.manual_seed(7)
    expected = colored_noise(2.0, 200, 3)  # (horizon, action dims): Reach's episode length, its x, y, z velocity
    assert len(first) >= 10, len(first)
    torch.testing.assert_close(torch.stack(first), expected[:len(first)], rtol=0, atol=0)
    assert not torch.equal(second[0], expected[len(first)])  # a new episode starts a new sequence
    assert all(d is None for episode in _loaded_draws(white_dir, steps=5) for d in episode)
    unchecked = load_policy(red_dir, explore=True)  # without check_env the sequence length is unknown
    env = gym.make("simreal/Reach-sim-v0")
    obs, _ = env.reset(seed=0)
    env.close()
    with pytest.raises(RuntimeError, match="call check_env"):
        unchecked(obs)
    assert load_policy(red_dir, explore=False)(obs).shape == (3,)  # acting with the mean needs no noise


def test_loaded_policy_draws_sequences_of_the_checkpoints_action_noise_steps(tmp_path, smoke_runs):
    """A checkpoint whose config sets ``loop.action_noise_steps=1000`` (the red smoke run's, with that one field
    changed) explores with the first steps of one 1,000-step sequence per episode, not a 200-step one."""
    red_dir = smoke_runs[2.0][0]
    latest = json.loads((red_dir / "checkpoints" / "latest.json").read_text())["file"]
    ckpt = torch.load(red_dir / "checkpoints" / latest, map_location="cpu", weights_only=True)
    assert ckpt["config"]["loop"]["action_noise_steps"] is None
    ckpt["config"]["loop"]["action_noise_steps"] = 1000
    torch.save(ckpt, tmp_path / "long_noise.pt")
    first, _ = _loaded_draws(tmp_path / "long_noise.pt", steps=30)  # may leave the area in a step or two
    torch.manual_seed(7)
    expected = colored_noise(2.0, 1000, 3)
    torch.manual_seed(7)
    episode_long = colored_noise(2.0, 200, 3)  # what the same draws would give as an episode-length sequence
    n = len(first)
    torch.testing.assert_close(torch.stack(first), expected[:n], rtol=0, atol=0)
    assert not torch.allclose(expected[:n], episode_long[:n])
