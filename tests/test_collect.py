"""``simreal collect``: round trip through the real CLI, metadata, determinism, appends, refusals, checkpoints.

Everything runs the real envs and writes real datasets under tmp_path; episodes are a few steps long.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from simreal import constants as C
from simreal.cli import main
from simreal.data import EpisodeDataset
from simreal.data.collect import CollectArgs, Policy, make_policy, parse_env_id, run_collect
from simreal.data.meta import installed_simreal_version
from simreal.envs import ENV_IDS

STEPS = 8


def collect_cli(out: Path, *extra: str, env: str = "simreal/Push-real-v0", episodes: int = 2, seed: int = 5) -> int:
    return main(["collect", "--env", env, "--episodes", str(episodes), "--seed", str(seed), "--max-episode-steps",
                 str(STEPS), "--out", str(out), "--no-progress", *extra])


@pytest.fixture(scope="module")
def push_real(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("collect") / "push_real"
    assert collect_cli(out, "--gap", "default") == 0
    return out


def test_round_trip_records_episodes_and_full_metadata(push_real):
    ds = EpisodeDataset.open(push_real)
    assert ds.num_episodes == 2
    stats = ds.episode_stats()
    assert stats["seed"].tolist() == [5, 6]  # episode i resets with seed + i
    assert stats["length"].tolist() == [STEPS + 1] * 2  # N steps -> N + 1 frames
    meta = ds.meta
    assert (meta.world, meta.task, meta.env_id) == ("real", "push", "simreal/Push-real-v0")
    env = CollectArgs(env="simreal/Push-real-v0", out=push_real, gap="default").make_env()
    try:
        assert meta.gap == env.gap.to_dict()  # every GapSpec value, exactly
    finally:
        env.close()
    assert meta.seeds == {"first_episode": 5, "num_episodes": 2, "gap": 0}
    assert meta.policy == "expert:PushExpert"
    assert all(r.policy == "expert:PushExpert" for r in ds.records)
    assert meta.simreal_version == installed_simreal_version()
    assert meta.extra["collect"]["max_episode_steps"] == STEPS
    ep = ds.load_episode(0)
    assert ep[C.KEY_IMAGE].shape == (STEPS + 1, 64, 64, 3)
    assert ep[C.KEY_ACTION].shape == (STEPS + 1, 2)
    assert ep[C.KEY_IS_FIRST][0] and ep[C.KEY_IS_LAST][-1] and not ep[C.KEY_IS_TERMINAL][-1]
    assert np.all(ep[C.KEY_ACTION][0] == 0)  # frame 0 carries a zero action


def test_same_seed_same_episode_with_the_random_policy(tmp_path):
    for name in ("a", "b"):
        assert collect_cli(tmp_path / name, "--policy", "random", env="simreal/Push-sim-v0", episodes=1) == 0
    a, b = (EpisodeDataset.open(tmp_path / n).load_episode(0, [C.KEY_ACTION, C.KEY_STATE]) for n in ("a", "b"))
    assert np.array_equal(a[C.KEY_ACTION], b[C.KEY_ACTION]) and np.array_equal(a[C.KEY_STATE], b[C.KEY_STATE])
    assert np.abs(a[C.KEY_ACTION][1:]).max() > 0.1  # actually random, not zeros


def test_append_with_the_same_world_task_and_gap(tmp_path):
    out = tmp_path / "ds"
    assert collect_cli(out, episodes=1, seed=0) == 0
    assert collect_cli(out, "--policy", "random", episodes=1, seed=1) == 0
    ds = EpisodeDataset.open(out)
    assert ds.num_episodes == 2
    assert [r.policy for r in ds.records] == ["expert:PushExpert", "random:uniform(-1,1)"]
    assert ds.episode_stats()["seed"].tolist() == [0, 1]


def test_append_with_another_gap_or_task_is_refused_in_one_line(push_real, capsys):
    before = EpisodeDataset.open(push_real).num_episodes
    with pytest.raises(ValueError, match=r"cannot append to .*gap\['name'\] differs: dataset has 'default', writer has 'hard'"):
        run_collect(CollectArgs(env="simreal/Push-real-v0", out=push_real, gap="hard", episodes=1,
                                max_episode_steps=2, progress=False))
    capsys.readouterr()
    assert collect_cli(push_real, env="simreal/Position-real-v0", episodes=1) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("simreal: error: cannot append to") and "task" in err and "\n" not in err
    assert EpisodeDataset.open(push_real).num_episodes == before  # nothing was written


def test_bad_env_id_is_one_line_listing_the_valid_ids(tmp_path, capsys):
    assert main(["collect", "--env", "simreal/Pusj-real-v0", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'simreal/Pusj-real-v0'" in err
    assert all(env_id in err for env_id in ENV_IDS)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="env: unknown id"):
        parse_env_id("Push-real-v0")


def test_gap_on_a_sim_id_and_unknown_presets_are_refused():
    with pytest.raises(ValueError, match="sim world, which has no gap"):
        CollectArgs(env="simreal/Reach-sim-v0", out=Path("unused"), gap="default")
    with pytest.raises(ValueError, match="gap: unknown preset 'huge'"):
        CollectArgs(env="simreal/Reach-real-v0", out=Path("unused"), gap="huge")
    with pytest.raises(ValueError, match="episodes: expected a positive integer"):
        CollectArgs(env="simreal/Reach-real-v0", out=Path("unused"), episodes=0)


def test_missing_checkpoint_path_is_named_in_one_line(tmp_path, capsys):
    missing = tmp_path / "no_such_run"
    assert collect_cli(tmp_path / "ds", "--policy", str(missing), env="simreal/Push-sim-v0", episodes=1) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(missing) in err and "expert" in err and "random" in err
    empty = tmp_path / "empty_run"
    empty.mkdir()
    assert collect_cli(tmp_path / "ds", "--policy", str(empty), env="simreal/Push-sim-v0", episodes=1) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(empty) in err and "no checkpoint" in err


@pytest.mark.slow
def test_checkpoint_policy_plugs_into_collect(tmp_path, monkeypatch):
    import torch

    from simreal.models import TrainArgs, run_train

    torch.set_num_threads(1)
    run_dir = tmp_path / "run"
    run_train(TrainArgs(env="simreal/Push-sim-v0", agent="drqv2", preset="smoke", run_dir=run_dir, progress=False,
                        num_threads=1, max_episode_steps=STEPS, train_episodes=1))
    out = tmp_path / "ds"
    assert collect_cli(out, "--policy", str(run_dir), env="simreal/Push-sim-v0", episodes=1) == 0
    ds = EpisodeDataset.open(out)
    assert ds.num_episodes == 1 and ds.meta.policy.startswith("drqv2:") and str(run_dir) in ds.meta.policy
    # A push checkpoint on reach: refused up front, since reach renders from another camera.
    import dataclasses

    from simreal import scene, tasks
    from simreal.models import load_policy

    env = CollectArgs(env="simreal/Reach-sim-v0", out=out).make_env()
    try:
        with pytest.raises(ValueError, match=r"trained on images from a camera with camera\['eye_pos_m'\]\[0\]=1.05, but .* renders with camera\['eye_pos_m'\]\[0\]=1.1:"):
            make_policy(str(run_dir), env, checkpoint_loader=load_policy)
    finally:
        env.close()
    # On the same camera, its 2-D actions on reach (3-D) fail naming both shapes.
    monkeypatch.setitem(tasks.TASKS, "reach", dataclasses.replace(tasks.REACH, camera=scene.DEFAULT_CAMERA))
    env = CollectArgs(env="simreal/Reach-sim-v0", out=out).make_env()
    try:
        policy = make_policy(str(run_dir), env, checkpoint_loader=load_policy)
        assert isinstance(policy, Policy)
        obs, info = env.reset(seed=0)
        policy.reset(obs, info, seed=0)
        with pytest.raises(ValueError, match=r"actions of shape \(2,\), but the env expects \(3,\)"):
            policy(obs)
    finally:
        env.close()


def test_policies_follow_the_protocol_without_a_loader(tmp_path):
    env = CollectArgs(env="simreal/Reach-sim-v0", out=tmp_path).make_env()
    try:
        for spec in ("expert", "random"):
            assert isinstance(make_policy(spec, env), Policy)
        with pytest.raises(ValueError, match="no checkpoint loader was given"):
            make_policy(str(tmp_path), env)
    finally:
        env.close()
