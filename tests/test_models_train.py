"""End-to-end tests of the training loop on the real simreal/Reach-sim-v0 env with the smoke preset:
every agent trains, resumes, survives kill -9, initialises from a pretrained run with frozen parts,
and evaluates (table, eval.json, eval.md, recorded dataset)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from simreal.models import EvalArgs, TrainArgs, load_policy, run_evaluate, run_train
from simreal.models.checkpoint import load_checkpoint, save_checkpoint

torch.set_num_threads(1)

ENV_ID = "simreal/Reach-sim-v0"
AGENTS = ("daydreaming", "dreamerv2", "drqv2")


def smoke_args(run_dir: Path, agent: str = "daydreaming", **kw) -> TrainArgs:
    return TrainArgs(env=ENV_ID, agent=agent, preset="smoke", run_dir=run_dir, progress=False, num_threads=1, **kw)


def read_metrics(run_dir: Path) -> list[dict]:
    return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("agent", AGENTS)
def test_smoke_preset_trains_end_to_end_and_resumes(agent, tmp_path, capsys):
    run_dir = tmp_path / agent
    summary = run_train(smoke_args(run_dir, agent))
    counters = summary["counters"]
    # smoke: 2 prefill episodes, 2 pretraining updates, 2 episodes x 2 updates
    assert counters["prefill_episodes"] >= 2 and counters["train_episodes"] == 2
    assert counters["pretrain_updates"] == 2 and counters["updates"] == 2 + 2 * 2
    assert counters["env_steps"] > 0
    assert summary["resumed_from"] is None
    saved = json.loads((run_dir / "config.json").read_text())
    assert saved["config"]["preset"] == "smoke" and saved["args"]["agent"] == agent
    ckpt = load_checkpoint(run_dir)
    assert ckpt["counters"] == counters
    files = sorted(int(p.stem[3:]) for p in (run_dir / "replay").glob("ep_*.npz"))
    assert files == sorted(ckpt["replay"]["episode_ids"])
    assert len(files) == counters["prefill_episodes"] + 2  # prefill + training episodes, all within capacity
    keys = set().union(*(r.keys() for r in read_metrics(run_dir)))
    assert {"actor/loss", "critic/loss", "eval/return", "episode/return"} <= keys
    if agent != "drqv2":
        assert {"wm/loss", "wm/kl", "wm/reward_nll"} <= keys
    assert list((run_dir / "tb").glob("events.out.tfevents.*"))
    assert saved["args"]["device"] == "cpu"
    # time/...: one row per training episode; its parts add up to no more than the run's wall clock, and each
    # row's checkpoint time is the previous episode's checkpoint write (none before the first).
    times = [r for r in read_metrics(run_dir) if "time/updates_s" in r]
    assert len(times) == counters["train_episodes"]
    parts = ("time/rollout_s", "time/updates_s", "time/eval_s", "time/checkpoint_s")
    assert all(r[k] >= 0 for r in times for k in parts)
    assert sum(r[k] for r in times for k in parts) <= summary["wall_s"]
    assert all(r["time/updates_s"] > 0 and r["time/rollout_s"] > 0 for r in times)
    assert times[0]["time/checkpoint_s"] == 0 and times[1]["time/checkpoint_s"] > 0
    # ... and, on Linux, the host's CPU steal over each row's episode, a share of the machine's CPU time.
    if Path("/proc/stat").exists():
        assert all(0.0 <= r["time/steal_frac"] <= 1.0 for r in times)
    # Re-running with the same run dir resumes (and, with more episodes, continues), here with --device auto:
    # the CPU on this machine; on a GPU machine, a CPU run resumed on the GPU.
    capsys.readouterr()
    summary2 = run_train(smoke_args(run_dir, agent, train_episodes=3, device="auto"))
    assert json.loads((run_dir / "config.json").read_text())["args"]["device"] == "auto"
    out = capsys.readouterr().out
    assert f"resuming from step {counters['env_steps']}" in out
    assert summary2["counters"]["train_episodes"] == 3
    assert summary2["counters"]["updates"] == counters["updates"] + 2
    assert summary2["counters"]["env_steps"] > counters["env_steps"]
    if agent == "daydreaming":
        # --set overrides land in config.json; resuming with a different value is refused, naming the field.
        run_set = tmp_path / "with_set"
        run_train(smoke_args(run_set, agent, train_episodes=0, set=("world_model.reward_loss_scale=10",)))
        saved = json.loads((run_set / "config.json").read_text())
        assert saved["config"]["world_model"]["reward_loss_scale"] == 10.0
        with pytest.raises(ValueError, match="world_model.reward_loss_scale=10.0"):
            run_train(smoke_args(run_set, agent, train_episodes=0, set=("world_model.reward_loss_scale=3",)))


def test_compiled_smoke_run_trains_end_to_end(tmp_path):
    """simreal train --compile: the whole protocol with the torch.compile'd updates (real inductor, g++)."""
    run_dir = tmp_path / "compiled"
    summary = run_train(smoke_args(run_dir, compile=True))
    counters = summary["counters"]
    assert counters["updates"] == 2 + 2 * 2 and counters["train_episodes"] == 2
    assert json.loads((run_dir / "config.json").read_text())["args"]["compile"] is True
    rows = [r for r in read_metrics(run_dir) if "wm/loss" in r]
    assert rows and all(np.isfinite([r["wm/loss"], r["actor/loss"], r["critic/loss"]]).all() for r in rows)
    assert load_checkpoint(run_dir)["counters"] == counters


def test_reward_priority_reaches_the_replay_sampler_and_is_refused_for_drqv2(tmp_path, monkeypatch):
    """--set loop.replay_reward_priority: every world-model batch of the run is drawn with it (the real sampler,
    wrapped to record its arguments), the run trains end to end; drqv2 samples transitions and refuses it."""
    from simreal.models.replay import Replay

    seen, sample = [], Replay.sample_sequences

    def recording(self, batch, seq_len, reward_priority=0.0, priority_quantile=0.98):
        seen.append((reward_priority, priority_quantile))
        return sample(self, batch, seq_len, reward_priority, priority_quantile)

    monkeypatch.setattr(Replay, "sample_sequences", recording)
    overrides = ("loop.replay_reward_priority=0.5", "loop.replay_priority_quantile=0.9")
    summary = run_train(smoke_args(tmp_path / "priority", set=overrides))
    assert summary["counters"]["updates"] == len(seen) > 0 and set(seen) == {(0.5, 0.9)}
    with pytest.raises(ValueError, match="replay_reward_priority: only daydreaming and dreamerv2"):
        run_train(smoke_args(tmp_path / "drq", "drqv2", set=overrides[:1]))


@pytest.mark.parametrize("native", [False, True])
def test_bf16_on_a_cpu_without_native_bf16_warns(native, tmp_path, capsys, monkeypatch):
    """world_model.precision=bfloat16 trains either way; where torch reports neither AMX nor AVX512-BF16 the run
    says in one line that its bf16 matmuls are emulated (slower than float32), and says nothing where it does."""
    import simreal.models.train as train_module

    monkeypatch.setattr(train_module, "cpu_has_native_bf16", lambda: native)
    summary = run_train(smoke_args(tmp_path / "bf16", train_episodes=0, set=("world_model.precision=bfloat16",)))
    assert summary["counters"]["pretrain_updates"] > 0
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning:")]
    if native:
        assert warnings == []
    else:
        assert len(warnings) == 1 and "precision='bfloat16'" in warnings[0] and "AMX" in warnings[0]


def test_kill_9_then_resume_keeps_replay_and_counters(tmp_path):
    run_dir = tmp_path / "killed"
    code = ("import sys, torch; torch.set_num_threads(1); from simreal.models.train import main; "
            "sys.argv = sys.argv[:1] + sys.argv[1:]; main()")
    cmd = [sys.executable, "-c", code, "--env", ENV_ID, "--agent", "daydreaming", "--preset", "smoke", "--run-dir",
           str(run_dir), "--train-episodes", "100000", "--no-progress", "--num-threads", "1"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    pointer = run_dir / "checkpoints" / "latest.json"
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            if pointer.exists():
                ckpt = load_checkpoint(run_dir)
                if ckpt["counters"]["train_episodes"] >= 2:
                    break
            if proc.poll() is not None:
                pytest.fail(f"training exited early: {proc.stdout.read().decode()[-2000:]}")
            time.sleep(0.2)
        else:
            pytest.fail("no checkpoint after 2 training episodes within 120 s")
        time.sleep(0.3)  # let it get into the middle of something
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    ckpt = load_checkpoint(run_dir)  # whatever checkpoint survived the kill
    before = ckpt["counters"]
    stored_frames = ckpt["replay"]["num_steps"]
    resumed = subprocess.run(cmd[:cmd.index("--train-episodes") + 1] + [str(before["train_episodes"] + 2),
                                                                      "--no-progress", "--num-threads", "1"],
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert f"resuming from step {before['env_steps']} " in resumed.stdout
    assert f"replay {stored_frames} frames" in resumed.stdout  # the replay came back intact
    after = load_checkpoint(run_dir)["counters"]
    assert after["train_episodes"] == before["train_episodes"] + 2
    assert after["env_steps"] > before["env_steps"]
    assert after["updates"] == before["updates"] + 2 * 2
    # metrics.jsonl lost nothing up to the checkpoint and holds no row twice: it was cut back to the checkpoint's
    # length (the killed run's later rows, and any half-written line, dropped) before the resumed run appended.
    rows = read_metrics(run_dir)  # every line parses
    episodes = [r for r in rows if "episode/return" in r]
    assert len(episodes) == after["prefill_episodes"] + after["train_episodes"]
    assert [r["step"] for r in episodes] == sorted({r["step"] for r in episodes})  # one row per episode, in order
    assert sum(r["episode/length"] for r in episodes) == after["env_steps"]
    assert [r["step"] for r in rows] == sorted(r["step"] for r in rows)


def test_kept_snapshots_are_the_run_at_earlier_points_and_evaluate_beside_themselves(tmp_path, monkeypatch):
    """loop.keep_checkpoint_every_episodes=2: snapshots/ keeps the checkpoints after pretraining and after every
    second training episode, each the run as it stood then (bit for bit the latest checkpoint of the same run
    stopped there), and writes no other (not the one after prefill, which the one after pretraining would
    overwrite); later checkpoints and a resume leave them in place; evaluating a snapshot writes its own
    eval.json beside it and leaves the run's alone; a negative period is refused, naming the field."""
    import simreal.models.train as train_module

    keep = ("loop.keep_checkpoint_every_episodes=2",)
    run_dir = tmp_path / "kept"
    saves: list[tuple[int, int, bool]] = []  # (train episodes, pretraining updates, snapshot) of each checkpoint

    def recording_save(run_dir, step, payload, snapshot=False):
        saves.append((payload["counters"]["train_episodes"], payload["counters"]["pretrain_updates"], snapshot))
        return save_checkpoint(run_dir, step, payload, snapshot)

    monkeypatch.setattr(train_module, "save_checkpoint", recording_save)
    run_train(smoke_args(run_dir, train_episodes=3, set=keep))
    monkeypatch.undo()
    # smoke: prefill, 2 pretraining updates, then a checkpoint every training episode
    assert saves == [(0, 0, False), (0, 2, True), (1, 2, False), (2, 2, True), (3, 2, False)]
    snaps = sorted((run_dir / "snapshots").glob("ckpt_*.pt"))
    kept = [load_checkpoint(p) for p in snaps]
    assert [c["counters"]["train_episodes"] for c in kept] == [0, 2]
    assert [c["counters"]["updates"] for c in kept] == [2, 2 + 2 * 2]  # smoke: 2 pretraining, 2 per episode
    assert [int(p.stem[5:]) for p in snaps] == [c["counters"]["env_steps"] for c in kept]
    assert len(list((run_dir / "checkpoints").glob("ckpt_*.pt"))) == 1  # the latest only, as without snapshots
    assert load_checkpoint(run_dir)["counters"]["train_episodes"] == 3
    stored = {int(p.stem[3:]) for p in (run_dir / "replay").glob("ep_*.npz")}
    assert all(set(c["replay"]["episode_ids"]) <= stored for c in kept)  # their replay is on disk
    plain = tmp_path / "plain"
    run_train(smoke_args(plain, train_episodes=2))
    stopped = load_checkpoint(plain)
    assert not (plain / "snapshots").exists()
    assert stopped["counters"] == kept[1]["counters"]
    assert stopped["model"].keys() == kept[1]["model"].keys()
    assert all(torch.equal(stopped["model"][k], kept[1]["model"][k]) for k in stopped["model"])
    run_evaluate(EvalArgs(checkpoint=run_dir, episodes=1, max_episode_steps=5))
    final = (run_dir / "eval.json").read_text()
    run_evaluate(EvalArgs(checkpoint=snaps[1], episodes=1, max_episode_steps=5))
    assert (run_dir / "eval.json").read_text() == final
    beside = json.loads((run_dir / "snapshots" / snaps[1].stem / "eval.json").read_text())
    assert beside["time_steps"] == kept[1]["counters"]["env_steps"] and beside["checkpoint"] == str(snaps[1])
    run_train(smoke_args(run_dir, train_episodes=4, set=keep))  # resumes from episode 3
    assert [load_checkpoint(p)["counters"]["train_episodes"]
            for p in sorted((run_dir / "snapshots").glob("ckpt_*.pt"))] == [0, 2, 4]
    with pytest.raises(ValueError, match="keep_checkpoint_every_episodes"):
        run_train(smoke_args(tmp_path / "bad", set=("loop.keep_checkpoint_every_episodes=-1",)))


def test_resume_cuts_metrics_back_to_the_checkpoint_and_says_so(tmp_path, capsys):
    """Rows past the checkpoint (here a half-written line, as a kill -9 mid-write leaves) are dropped on resume;
    a metrics file shorter than the checkpoint recorded is kept as it is, with a one-line warning."""
    run_dir = tmp_path / "run"
    run_train(smoke_args(run_dir))
    metrics = run_dir / "metrics.jsonl"
    recorded = load_checkpoint(run_dir)["metrics_bytes"]
    assert recorded == metrics.stat().st_size  # the run ended on a checkpoint
    partial = '{"step": 99999, "updates": 7, "episode/ret'
    with open(metrics, "a", encoding="utf-8") as f:
        f.write(partial)
    capsys.readouterr()
    run_train(smoke_args(run_dir, train_episodes=3))
    out = capsys.readouterr().out
    assert f"metrics.jsonl: dropped the {len(partial)} bytes logged after that checkpoint" in out
    rows = read_metrics(run_dir)
    counters = load_checkpoint(run_dir)["counters"]
    assert len([r for r in rows if "episode/return" in r]) == counters["prefill_episodes"] + counters["train_episodes"]
    assert all(r["step"] != 99999 for r in rows)
    # A file cut below the checkpoint's length: nothing to drop, the run appends to what is there and warns.
    text = metrics.read_text()
    metrics.write_text(text[: len(text) // 2].rsplit("\n", 1)[0] + "\n")
    run_train(smoke_args(run_dir, train_episodes=4))
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning: metrics.jsonl")]
    assert len(warnings) == 1 and "shorter than when that checkpoint was written" in warnings[0]
    assert load_checkpoint(run_dir)["counters"]["train_episodes"] == 4


def test_init_from_pretrained_with_frozen_parts(tmp_path):
    pre = tmp_path / "pretrained"
    run_train(smoke_args(pre))
    pretrained = load_checkpoint(pre)["model"]
    run_dir = tmp_path / "adapted"
    run_train(smoke_args(run_dir, init=pre, freeze=("encoder", "rssm")))
    ckpt = load_checkpoint(run_dir)
    assert ckpt["frozen"] == ["encoder", "rssm"]
    model = ckpt["model"]
    for key, value in model.items():
        if key.startswith(("world_model.encoder.", "world_model.rssm.")):
            assert torch.equal(value, pretrained[key]), f"frozen {key} changed"
    assert any(not torch.equal(model[k], pretrained[k]) for k in model if k.startswith("actor."))
    with pytest.raises(ValueError, match="dreamerv2"):
        run_train(smoke_args(tmp_path / "wrong", "dreamerv2", init=pre))


def test_exploration_ensemble_trains_end_to_end_and_starts_fresh_on_init(tmp_path):
    """behavior.intrinsic_scale > 0: the ensemble is trained, logged and checkpointed; a pretrained agent without
    one initialises a run with one (the ensemble starts fresh), and the run then trains it."""
    pre = tmp_path / "pretrained"
    run_train(smoke_args(pre))
    assert not any(k.startswith("explorer.") for k in load_checkpoint(pre)["model"])
    run_dir = tmp_path / "explore"
    run_train(smoke_args(run_dir, init=pre, set=("behavior.intrinsic_scale=0.5",)))
    ckpt = load_checkpoint(run_dir)
    assert "explore" in ckpt["optim"]
    assert float(ckpt["model"]["explorer.reward_mean"]) > 0.0
    logged = {k for record in read_metrics(run_dir) for k in record}
    assert {"explore/loss", "explore/disagreement"} <= logged
    # an init checkpoint whose ensemble has another target (other sizes) also starts this run's ensemble fresh
    reward_run = tmp_path / "explore_reward"
    run_train(smoke_args(reward_run, init=run_dir, set=("behavior.intrinsic_scale=0.5",
                                                        "behavior.disagreement_target=reward")))
    assert load_checkpoint(reward_run)["model"]["explorer.w2"].shape[-1] == 1


def test_count_table_counts_every_update_end_to_end_and_starts_fresh_on_init(tmp_path):
    """behavior.count_scale > 0: the count table counts each update's posterior batch (its decayed mass is the
    batch's frames times sum_k decay^k over the run's updates), is logged and checkpointed; a pretrained agent
    without one initialises a run with one, which starts empty."""
    pre = tmp_path / "pretrained"
    run_train(smoke_args(pre))
    run_dir = tmp_path / "counts"
    run_train(smoke_args(run_dir, init=pre, set=("behavior.count_scale=0.25", "behavior.count_decay=0.9")))
    ckpt = load_checkpoint(run_dir)
    assert not any(k.startswith("counter.") for k in load_checkpoint(pre)["model"])
    updates = int(ckpt["model"]["counter.updates"])
    assert updates == ckpt["counters"]["updates"] > 0
    frames = ckpt["config"]["loop"]["batch_size"] * ckpt["config"]["loop"]["seq_len"]
    expected = frames * sum(0.9 ** k for k in range(updates))
    assert float(ckpt["model"]["counter.counts"].sum()) == pytest.approx(expected, rel=1e-4)
    logged = [record["explore/count_cells"] for record in read_metrics(run_dir) if "explore/count_cells" in record]
    assert logged and all(0 < cells <= min(frames * updates, 2 ** 16) for cells in logged)


def test_evaluate_prints_the_paper_table_and_records_a_dataset(tmp_path, capsys):
    run_dir = tmp_path / "run"
    run_train(smoke_args(run_dir))
    capsys.readouterr()
    record = tmp_path / "dataset"
    summary = run_evaluate(EvalArgs(checkpoint=run_dir, episodes=2, max_episode_steps=10, record=record))
    out = capsys.readouterr().out
    for row in ("out-of-area times", "failures", "average return", "time steps", "episodes"):
        assert row in out
    assert summary["eval_episodes"] == 2 and len(summary["per_episode"]) == 2
    assert summary["time_steps"] == load_checkpoint(run_dir)["counters"]["env_steps"]
    assert json.loads((run_dir / "eval.json").read_text())["failures"] == summary["failures"]
    assert "out-of-area times" in (run_dir / "eval.md").read_text()
    from simreal.data import EpisodeDataset

    dataset = EpisodeDataset.open(record)
    assert dataset.num_episodes == 2
    from simreal import scene

    assert dataset.meta.camera["eye_pos_m"] == list(scene.REACH_CAMERA.eye_pos_m)  # recorded from reach's camera
    lengths = [s["length_steps"] for s in summary["per_episode"]]
    assert dataset.num_frames == sum(lengths) + 2


def test_load_policy_acts_with_recurrent_state(tmp_path):
    import gymnasium as gym

    import simreal.envs  # noqa: F401

    run_dir = tmp_path / "run"
    run_train(smoke_args(run_dir))
    policy = load_policy(run_dir)
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    policy.reset()
    first = policy(obs)
    assert first.shape == env.action_space.shape and first.dtype == np.float32 and np.abs(first).max() <= 1.0
    assert policy._state is not None  # the RSSM state is carried to the next call
    policy(env.step(first)[0])
    env.close()


def test_a_checkpoint_is_refused_where_the_env_renders_from_another_camera(tmp_path, monkeypatch):
    """The agent sees only the image: evaluating, collecting or initialising on another nominal camera is an error."""
    import dataclasses

    import gymnasium as gym

    import simreal.envs  # noqa: F401
    from simreal import scene, tasks
    from simreal.data.collect import make_policy

    run_dir = tmp_path / "run"
    run_train(smoke_args(run_dir))
    assert load_checkpoint(run_dir)["meta"]["camera"]["eye_pos_m"] == list(scene.REACH_CAMERA.eye_pos_m)
    run_evaluate(EvalArgs(checkpoint=run_dir, episodes=1, max_episode_steps=3))  # same camera: accepted

    monkeypatch.setitem(tasks.TASKS, "reach", dataclasses.replace(tasks.REACH, camera=scene.DEFAULT_CAMERA))
    message = r"was trained on images from a camera with camera\['eye_pos_m'\]\[0\]=1.1, but .* renders with camera\['eye_pos_m'\]\[0\]=1.05:"
    with pytest.raises(ValueError, match="checkpoint .*" + message):
        run_evaluate(EvalArgs(checkpoint=run_dir, episodes=1, max_episode_steps=3))
    with pytest.raises(ValueError, match="init checkpoint .*" + message):
        run_train(smoke_args(tmp_path / "init", init=run_dir))
    env = gym.make(ENV_ID).unwrapped
    try:
        with pytest.raises(ValueError, match=message):
            make_policy(str(run_dir), env, checkpoint_loader=load_policy)
    finally:
        env.close()
