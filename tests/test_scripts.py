"""Helpers of the study scripts in scripts/ (run by hand, so tested here)."""

from __future__ import annotations

import importlib.util
import json
import pathlib
import re
import shutil
import sys

import pytest

SCRIPTS = pathlib.Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_learning_curve_minutes_leave_out_the_pause_of_a_resumed_run():
    plot = load_script("plot_learning_curve")
    times = [100.0, 160.0, 220.0, 4000.0, 4030.0, 190.0]  # a 3780 s pause after 220 s; unsorted on purpose
    minutes = plot.training_minutes(times, pause_s=300.0)
    assert minutes == pytest.approx([0.0, 1.0, 2.0, 2.0, 2.5, 1.5])
    assert plot.training_minutes(times, pause_s=1e9)[4] == pytest.approx((4030.0 - 100.0) / 60.0)


def test_learning_curve_reads_a_run_dir_or_a_kept_metrics_file(tmp_path):
    plot = load_script("plot_learning_curve")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    with pytest.raises(SystemExit, match="run: expected a simreal train run dir with metrics.jsonl"):
        plot.metrics_file(run_dir)
    (run_dir / "metrics.jsonl").write_text("{}\n")
    kept = tmp_path / "reach.metrics.jsonl"
    kept.write_text("{}\n")
    assert plot.metrics_file(run_dir) == run_dir / "metrics.jsonl"
    assert plot.metrics_file(kept) == kept


def _write_metrics(path: pathlib.Path, evals: list[tuple[float, float, int]], last_updates: int) -> None:
    """A metrics file as simreal train writes it: a loss row every minute from minute 0, (minute, eval return,
    updates) evaluations with a training episode before each, a 10-minute pause (a stop and resume) after minute 20,
    and a last loss row past the last evaluation."""
    clock = lambda minute: 1_000_000.0 + 60.0 * minute + (600.0 if minute > 20 else 0.0)  # noqa: E731
    rows = [{"step": 0, "updates": 0, "time_s": clock(m), "train/loss": 1.0} for m in range(int(evals[-1][0]) + 1)]
    for minute, ret, updates in evals:
        rows.append({"step": updates * 4, "updates": updates, "time_s": clock(minute) - 5, "episode/return": ret - 10,
                     "episode/prefill": 0.0})
        rows.append({"step": updates * 4, "updates": updates, "time_s": clock(minute), "eval/return": ret})
    rows.append({"step": last_updates * 4, "updates": last_updates, "time_s": clock(evals[-1][0]) + 30,
                 "train/loss": 1.0})
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _replica_rows(n_updates: int, start_s: float) -> list[dict]:
    """Rows as simreal train writes them: three prefill episodes, then a loss row with its timings every 25
    updates (a NaN loss among them) and an evaluation every 100, from the clock ``start_s``."""
    rows = [{"step": 50 * (i + 1), "updates": 0, "time_s": start_s + i, "episode/return": 20.0 + 1.5 * i,
             "episode/prefill": 1.0} for i in range(3)]
    for u in range(25, n_updates + 1, 25):
        rows.append({"step": 150 + 4 * u, "updates": u, "time_s": start_s + 10 + u, "time/updates_s": 0.5 + u / 1e4,
                     "wm/loss": 1.0 / u, "actor/loss": float("nan") if u == 50 else -0.01 * u})
        if u % 100 == 0:
            rows.append({"step": 150 + 4 * u, "updates": u, "time_s": start_s + 11 + u, "eval/return": 100.0 + u / 10})
    return rows


def test_learning_curve_compare_finds_a_replica_and_the_first_row_that_differs(tmp_path, capsys, monkeypatch):
    """--compare: a rerun whose rows differ from the original's only in their timings (and stops sooner) repeats
    it to its last row (exit 0); a value off in its sixth digit, or a key one row lacks, is the first row that
    differs (exit 1), counted from the rows before it; a changed prefill return is named; bad input is one line."""
    plot = load_script("plot_learning_curve")
    original = _replica_rows(400, start_s=1_000.0)
    rerun = _replica_rows(200, start_s=9_000.0)  # another machine's clock and speed, stopped at 200 updates
    for row in rerun:
        if "time/updates_s" in row:
            row["time/updates_s"] *= 1.7
    a, b = tmp_path / "rerun.metrics.jsonl", tmp_path / "original"
    b.mkdir()
    a.write_text("".join(json.dumps(r) + "\n" for r in rerun))
    (b / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in original))
    c = plot.compare_runs(plot.read_rows(a), plot.read_rows(b))
    assert c["rows"] == (len(rerun), len(original)) and c["common"] == len(rerun) == 13  # 3 + 8 losses + 2 evals
    assert c["first_differing"] is None and c["equal"] == 13 and c["prefill_equal"] and c["prefill"] == (3, 3)
    assert (c["equal_updates"], c["equal_evals"]) == (200, 2)
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(a), str(b), "--compare", "--labels", "A", "B"])
    with pytest.raises(SystemExit) as done:
        plot.main()
    assert done.value.code == 0
    assert capsys.readouterr().out == ("A against B, timings apart: 13 rows in common (13 and 23 in all); prefill "
                                       "returns equal (3 and 3 episodes); all 13 equal, to 200 updates and 2 "
                                       "evaluations\n")

    rerun[6]["wm/loss"] *= 1 + 1e-6  # the loss row at 100 updates (after 3 prefill rows and those at 25, 50, 75)
    del rerun[9]["actor/loss"]  # a later row that also differs: only the first is reported
    a.write_text("".join(json.dumps(r) + "\n" for r in rerun))
    c = plot.compare_runs(plot.read_rows(a), plot.read_rows(b))
    assert c["first_differing"] == {"row": 6, "updates": 100, "keys": ["wm/loss"]} and c["equal"] == 6
    assert (c["equal_updates"], c["equal_evals"]) == (75, 0)
    with pytest.raises(SystemExit) as done:
        plot.main()
    assert done.value.code == 1
    assert capsys.readouterr().out.endswith("6 equal, to 75 updates, then row 7 (100 updates) "
                                            "differs in wm/loss\n")
    rerun[1]["episode/return"] += 0.5
    rerun[4]["critic/loss"] = 0.0  # a key row 5 has and the original's row 5 lacks
    a.write_text("".join(json.dumps(r) + "\n" for r in rerun))
    c = plot.compare_runs(plot.read_rows(a), plot.read_rows(b))
    assert not c["prefill_equal"] and c["first_differing"]["row"] == 1
    assert plot.compare_runs(plot.read_rows(a)[3:], plot.read_rows(b)[3:])["first_differing"] == {
        "row": 1, "updates": 50, "keys": ["critic/loss"]}
    with pytest.raises(SystemExit):
        plot.main()
    assert "prefill returns differ (3 and 3 episodes)" in capsys.readouterr().out

    empty = tmp_path / "empty.metrics.jsonl"
    empty.write_text("\n")
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(a), str(empty), "--compare"])
    with pytest.raises(SystemExit, match="empty.metrics.jsonl: no metrics rows to compare"):
        plot.main()  # not "all 0 equal"
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(a), str(b), "--compare"])
    a.write_text(a.read_text() + '{"step": 1, "upd\n')  # a torn line
    with pytest.raises(SystemExit, match=r"rerun.metrics.jsonl:14: expected one JSON object per line"):
        plot.main()
    for argv, message in (([str(a), "--compare"], "--compare: expected two runs, RUN_A RUN_B, got 1 paths"),
                          ([str(a), str(b), str(b), "--compare"], "got 3 paths"),
                          ([str(a), str(b), "--compare", "--table"], "--compare and --table: expected one of them")):
        monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", *argv])
        with pytest.raises(SystemExit, match=message):
            plot.main()


def test_learning_curve_legend_stays_inside_the_figure_for_long_labels(tmp_path):
    """The legend below the panels keeps 3 columns for short labels and takes fewer when long labels (the study's
    56-run figure) would run off the figure's edges; drawn for real (Agg), its extent is checked against the
    figure's edges, its rows against its height, its top against the panels' x labels (below them, with no more
    than 0.3 in of white between however many rows: a legend of 29 rows had 0.48 in when the figure grew by 0.16 in
    a row), and the saved PNG is the figure's size."""
    import argparse

    import matplotlib.image

    plot = load_script("plot_learning_curve")
    run = tmp_path / "run.metrics.jsonl"
    _write_metrics(run, [(5, 100.0, 1000), (25, 149.0, 2600)], last_updates=2700)
    args = argparse.Namespace(pause_s=300.0, random_return=72.6, target=150.0, until_min=None)
    for label, runs, rows in (("run 1", 6, 3),  # 8 names (with the random and target lines) in 3 columns
                              ("cpu defaults + pink noise + reward-prioritised replay, seed 3, slower AMD EPYC, 1 thread",
                               12, 7),  # 14 names that would run off the edges in 3 columns (5 rows) take 2
                              ("cpu defaults + pink noise + reward-prioritised replay, seed 3, slower AMD EPYC, 1 thread",
                               56, 29)):  # the study's 56-run figure: 58 names in 2 columns
        labels = [f"{label} #{i}" for i in range(runs)]
        fig = plot.draw([run] * runs, labels, args)
        fig.canvas.draw()
        legend = fig.legends[0]
        box = legend.get_window_extent()
        row_px = 7 * fig.dpi / 72  # a row is its 7-point text and half a line's spacing high (1.5x), plus the pads
        assert 1.3 * rows * row_px < box.height < 1.9 * rows * row_px, (label, box.height, rows)
        assert 0 <= box.x0 and box.x1 <= fig.bbox.width and 0 <= box.y0, (label, box, fig.bbox)
        panels_y0 = min(ax.get_tightbbox().y0 for ax in fig.axes)  # the bottom of the lower x label
        assert box.y1 <= panels_y0 <= box.y1 + 0.3 * fig.dpi, (label, box.y1, panels_y0)
        out = tmp_path / f"{runs}.png"
        fig.savefig(out, dpi=100)
        height, width = matplotlib.image.imread(out).shape[:2]
        assert (width, height) == (round(fig.bbox.width), round(fig.bbox.height))
        plot.plt.close(fig)


def test_learning_curve_table_quotes_first_best_and_medians_over_a_common_update_window(tmp_path, capsys, monkeypatch):
    """--table on two runs of different speed: the first evaluation at the target, the best, how many reach it
    (in all and from the first on), the median after 30 min of training (the pause left out) and over 2,500
    updates to the fewer of the two runs' last updates, each checked against the rows written."""
    plot = load_script("plot_learning_curve")
    fast, slow = tmp_path / "fast.metrics.jsonl", tmp_path / "slow"
    _write_metrics(fast, [(5, 100.0, 1000), (25, 149.0, 2600), (35, 152.0, 3400), (45, 151.0, 4400),
                          (55, 140.0, 5200)], last_updates=5300)
    slow.mkdir()
    _write_metrics(slow / "metrics.jsonl", [(10, 90.0, 800), (40, 130.0, 2500), (50, 145.0, 3000),
                                            (59, 148.0, 3900)], last_updates=4000)
    evals, train, last = plot.read_run(fast, pause_s=300.0)
    assert [r["eval/return"] for r in evals] == [100.0, 149.0, 152.0, 151.0, 140.0] and last == 5300
    # The 11-minute gap after minute 20 (the pause and that minute's row-less training) leaves the time axis.
    assert [r["minutes"] for r in evals] == pytest.approx([5.0, 24.0, 34.0, 44.0, 54.0])
    assert len(train) == 5
    s = plot.summary(evals, target=150.0, after_min=30.0, updates_window=(2500, 4000))
    assert s["first"]["eval/return"] == 152.0 and s["best"]["eval/return"] == 152.0 and s["at_target"] == 2
    assert (s["at_target_since_first"], s["since_first"]) == (2, 3)  # 152, 151 of 152, 151, 140
    assert s["median_after"] == pytest.approx(151.0)  # 152, 151, 140
    assert s["median_window"] == pytest.approx(150.5) and s["window_evals"] == 2  # 2,600 and 3,400 updates
    none = plot.summary(plot.read_run(slow, 300.0)[0], 150.0, 30.0, (2500, 4000))
    assert none["first"] is None and none["at_target"] == 0 and none["median_window"] == pytest.approx(145.0)
    assert (none["at_target_since_first"], none["since_first"]) == (0, 0)

    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(fast), str(slow), "--table",
                                      "--labels", "fast", "slow"])
    plot.main()
    out = capsys.readouterr().out.splitlines()
    assert "median, 2,500–4,000 updates" in out[0]  # the window ends at the slow run's 4,000 updates
    assert out[2] == ("| fast | 5 | 5,300 | 152.0 at 34.0 min, 3,400 updates | 152.0 at 34.0 min, 3,400 updates "
                      "| 2 | 2 of 3 | 151.0 | 150.5 (2) |")
    assert out[3] == ("| slow | 4 | 4,000 | 148.0 at 58.0 min, 3,900 updates | never | 0 | – | 145.0 | 145.0 (3) |")
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(fast), str(slow), "--table", "--from-updates",
                                      "4500"])
    with pytest.raises(SystemExit, match="--from-updates 4500: expected at most the fewest updates of any run "
                                         r"\(4000, .*slow\)"):
        plot.main()
    # --until-min 30: the fast run as it stood after 30 minutes of training: the evaluations at 5 and 24 min, and
    # the most updates of those minutes are the 2,600 of the one at 24 (the next row, 5 s before minute 34, is out).
    evals, train, last = plot.read_run(fast, pause_s=300.0, until_min=30.0)
    assert [r["eval/return"] for r in evals] == [100.0, 149.0] and len(train) == 2 and last == 2600
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(fast), "--table", "--until-min", "30",
                                      "--from-updates", "500", "--labels", "fast"])
    plot.main()
    assert capsys.readouterr().out.splitlines()[2] == ("| fast | 2 | 2,600 | 149.0 at 24.0 min, 2,600 updates "
                                                       "| never | 0 | – | – | 124.5 (2) |")
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(fast), "--table", "--until-min", "0"])
    with pytest.raises(SystemExit, match="--until-min: expected minutes > 0, got 0.0"):
        plot.main()
    monkeypatch.setattr(sys, "argv", ["plot_learning_curve.py", str(tmp_path / "missing"), "--table"])
    with pytest.raises(SystemExit, match="missing: expected a simreal train run dir with metrics.jsonl"):
        plot.main()


def test_gpu_check_passes_on_the_cpu_and_refuses_a_missing_gpu(capsys, monkeypatch):
    """scripts/gpu_check.py, the GPU machine's first check, as a dry run on the CPU: every check passes there (the
    agents learn, act and round-trip their weights), and asking for CUDA where torch sees none is a one-line error."""
    import torch

    gpu_check = load_script("gpu_check")
    monkeypatch.setattr(sys, "argv", ["gpu_check.py", "--device", "cpu"])
    assert gpu_check.main() == 0
    out = capsys.readouterr().out
    assert "FAIL" not in out and "19 of 19 checks passed" in out, out
    if not torch.cuda.is_available():
        monkeypatch.setattr(sys, "argv", ["gpu_check.py"])
        with pytest.raises(SystemExit):
            gpu_check.main()
        assert "sees no CUDA GPU" in capsys.readouterr().err


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory) -> pathlib.Path:
    """One real smoke run of the daydreaming agent on Reach-sim, shared by the script tests (none of which may
    write to it: update_timing's test checks that byte for byte)."""
    from simreal.models.train import TrainArgs, run_train

    run_dir = tmp_path_factory.mktemp("scripts") / "run"
    run_train(TrainArgs(env="simreal/Reach-sim-v0", agent="daydreaming", preset="smoke", run_dir=run_dir,
                        progress=False, num_threads=1))
    return run_dir


def test_update_timing_resumes_a_copy_and_leaves_the_run_as_it_was(tmp_path, smoke_run):
    """scripts/update_timing.py on a real smoke run: one row per block, steal a share, and the run directory is
    byte-for-byte the same afterwards (the resume that cuts metrics.jsonl happens in a copy). A directory that is
    not a run is one error naming it."""
    import subprocess

    run_dir = smoke_run
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    out = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), str(run_dir), "--updates", "1",
                          "--blocks", "2", "--pause-s", "0", "--threads", "1"], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0] == "# update: eager, as the run trained", out[0]  # the smoke run trained eagerly
    rows = [line.split() for line in out[2:]]
    assert out[1].split()[:2] == ["block", "s/update"] and [r[0] for r in rows] == ["0", "1"]
    for _, seconds, cpu_per_wall, steal, faults in rows:
        assert float(seconds) > 0 and float(cpu_per_wall) > 0 and int(faults) >= 0
        if sys.platform.startswith("linux"):
            assert 0.0 <= float(steal.rstrip("%")) <= 100.0
    same = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), str(run_dir), "--updates", "1",
                           "--blocks", "1", "--threads", "1", "--same-batch", "--flush-denormals"],
                          capture_output=True, text=True, check=True).stdout.splitlines()
    assert same[0] == "# update: eager, as the run trained, denormals flushed", same[0]
    assert [line.split()[0] for line in same[2:]] == ["0"]
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    # A run that trained with --compile, timed with --eager: the update stays eager, and the first line says so.
    compiled_run = tmp_path / "compiled_run"
    shutil.copytree(run_dir, compiled_run, ignore=shutil.ignore_patterns("tb"))
    saved = json.loads((compiled_run / "config.json").read_text())
    saved["args"]["compile"] = True
    (compiled_run / "config.json").write_text(json.dumps(saved))
    eager = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), str(compiled_run), "--updates", "1",
                            "--blocks", "1", "--threads", "1", "--eager"], capture_output=True, text=True,
                           check=True).stdout.splitlines()
    assert eager[0] == "# update: eager, the run trained compiled", eager[0]
    for argv, message in (([str(tmp_path)], f"{tmp_path}: expected a simreal train run directory"),
                          ([str(run_dir), "--updates", "0"], "--updates: expected at least 1, got 0"),
                          ([str(run_dir), "--pause-s", "-1"], "--pause-s: expected seconds >= 0, got -1.0")):
        bad = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), *argv], capture_output=True, text=True)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr


def test_update_timing_reads_whether_the_run_trained_compiled():
    """update_timing.py compiles the update exactly when the run's saved arguments say it trained with --compile;
    runs saved before the flag existed trained eagerly."""
    update_timing = load_script("update_timing")
    assert update_timing.trained_compiled({"compile": True}) is True
    assert update_timing.trained_compiled({"compile": False}) is False
    assert update_timing.trained_compiled({}) is False


def test_ridge_probe_recovers_a_linear_map():
    """scripts/probe_ee.py's ridge fit (standardised features, ridge penalty) reproduces an exact linear map
    y = x W + b on held-out x when the penalty is negligible, and shrinks towards the training mean when it is huge."""
    import numpy as np

    probe = load_script("probe_ee")
    rng = np.random.default_rng(0)
    w, b = rng.normal(size=(6, 3)), rng.normal(size=3)
    x_train, x_test = rng.normal(size=(200, 6)) * 3.0 + 1.0, rng.normal(size=(50, 6)) * 3.0 + 1.0
    exact = probe.ridge_fit(x_train, x_train @ w + b, alpha=1e-9)
    np.testing.assert_allclose(probe.ridge_predict(exact, x_test), x_test @ w + b, atol=1e-6)
    shrunk = probe.ridge_fit(x_train, x_train @ w + b, alpha=1e12)
    np.testing.assert_allclose(probe.ridge_predict(shrunk, x_test), np.broadcast_to((x_train @ w + b).mean(0), (50, 3)),
                               atol=1e-6)


def test_prior_ensemble_trains_only_its_own_part_and_fits_the_data():
    """scripts/diagnose_stall.py's ensemble with randomised prior functions: beta = 0 is models/explore.py's plain
    ensemble (the same draws give the same predictions); each member predicts g_k + beta * p_k; fitting changes
    g_k only (the priors' weights are the same afterwards and not trainable), and it fits: on its training inputs
    the members agree on the target, where before the fit they spread."""
    import torch

    from simreal.models.explore import Disagreement

    diag = load_script("diagnose_stall")
    x = torch.randn(64, 8, generator=torch.Generator().manual_seed(0))
    torch.manual_seed(1)
    plain = Disagreement(8, 1, 4, 16, normalise=False)
    torch.manual_seed(1)
    zero = diag.PriorEnsemble(8, 4, 16, beta=0.0)
    assert torch.equal(plain(x), zero(x))
    torch.manual_seed(2)
    ens = diag.PriorEnsemble(8, 4, 16, beta=3.0)
    torch.testing.assert_close(ens(x), Disagreement.forward(ens, x) + 3.0 * ens.prior(x))
    prior_before = {k: v.clone() for k, v in ens.prior.state_dict().items()}
    feats = torch.randn(512, 8, generator=torch.Generator().manual_seed(3))
    target = torch.full((512, 1), 0.7)
    with torch.no_grad():
        spread_before = float(ens.intrinsic_reward(feats).mean())
        error_before = float((ens(feats).mean(0) - target).abs().mean())
    assert error_before > 0.2  # so the fitted bound below says something
    error = diag.fit_ensemble(ens, feats, target, lr=3e-3, steps=400)
    assert all(not p.requires_grad for p in ens.prior.parameters())
    assert all(torch.equal(v, ens.prior.state_dict()[k]) for k, v in prior_before.items())
    with torch.no_grad():
        spread_after = float(ens.intrinsic_reward(feats).mean())
        mean_after = ens(feats).mean(0)
    assert error < 1e-2 and spread_after < 0.2 * spread_before, (error, spread_before, spread_after)
    assert float((mean_after - target).abs().mean()) < 0.05


def test_imagined_rollouts_start_at_the_posterior_states_and_read_the_table(smoke_run):
    """scripts/diagnose_stall.py's section 9 rollouts on a real smoke run's agent and replay: from posterior states
    given as features, they end where the agent's own imagine() from those RSSM states ends (torch seeded alike,
    one chunk), so the features are split into h_t and z_t right; the bonus at the start is the table's at those
    states; a table that has counted nothing gives bonus 1 and every imagined step uncounted, one that has counted
    the start states a start bonus of at most 1 / sqrt(2); chunks of 5 starts change only the actor's draws."""
    import numpy as np
    import torch

    from simreal.models.checkpoint import REPLAY_DIR, load_checkpoint
    from simreal.models.evaluate import load_agent
    from simreal.models.explore import LatentCounts
    from simreal.models.replay import Replay
    from simreal.models.train import to_torch_batch

    diag = load_script("diagnose_stall")
    agent, ckpt = load_agent(smoke_run)
    agent.eval()
    replay = Replay.load(smoke_run / REPLAY_DIR, load_checkpoint(smoke_run)["replay"], agent.action_dim)
    torch.manual_seed(0)
    with torch.no_grad():
        _, post, _ = agent.world_model.loss(to_torch_batch(replay.sample_sequences(2, 8)))
    start = post.flatten()
    feats = start.features()  # (16, F)
    horizon = agent.ac_cfg.imag_horizon
    empty = LatentCounts(feats.shape[-1], 10, 0.99, 6, 1.0)
    torch.manual_seed(1)
    r = diag.imagined_rollouts(agent, feats, empty, chunk=len(feats))
    torch.manual_seed(1)
    with torch.enable_grad():
        own = agent.imagine(start, horizon)["features"].detach()
    torch.testing.assert_close(torch.as_tensor(r["last"]), own[-1])
    _, _, target, _ = agent.imagined_targets(own)
    np.testing.assert_allclose(r["lambda_return"], target[0].detach().numpy(), rtol=1e-5, atol=1e-5)
    assert np.all(r["start_bonus"] == 1.0) and np.all(r["imag_bonus"] == 1.0) and np.all(r["imag_uncounted"] == 1.0)
    counted = LatentCounts(feats.shape[-1], 10, 0.99, 6, 1.0)
    counted.update(feats)
    torch.manual_seed(1)
    c = diag.imagined_rollouts(agent, feats, counted, chunk=len(feats))
    np.testing.assert_array_equal(c["start_bonus"], counted.intrinsic_reward(feats).numpy())
    assert np.all(c["start_bonus"] <= 2 ** -0.5 + 1e-6)
    assert np.all((0.0 <= c["imag_uncounted"]) & (c["imag_uncounted"] <= 1.0))
    torch.testing.assert_close(torch.as_tensor(c["last"]), own[-1])  # the table does not touch the rollout
    chunked = diag.imagined_rollouts(agent, feats, counted, chunk=5)
    assert {k: v.shape for k, v in chunked.items()} == {k: v.shape for k, v in c.items()}
    np.testing.assert_array_equal(chunked["start_bonus"], c["start_bonus"])
    assert r["last"].shape == (len(feats), feats.shape[-1]) and r["imag_reward_hat"].shape == (len(feats),)


def test_open_loop_probe_error_starts_only_where_the_episode_goes_on(smoke_run):
    """scripts/diagnose_stall.py's open-loop check of section 9's probe: with horizon 0 it is the probe's error on
    the states themselves; with horizon H it starts only from frames with H more frames in the same episode (none
    when no episode is that long), and compares with the true EE H frames later."""
    import numpy as np
    import torch

    from simreal.models.evaluate import load_agent

    diag = load_script("diagnose_stall")
    agent, _ = load_agent(smoke_run)
    agent.eval()
    rng = np.random.default_rng(0)
    feats = agent.world_model.rssm.feature_dim
    episode = np.array([0, 0, 0, 1, 1, 2, 2, 2, 2])  # episodes of 3, 2 and 4 frames
    states = {"state": rng.normal(size=(9, feats)).astype(np.float32), "ee": rng.normal(size=(9, 3)),
              "action": rng.uniform(-1, 1, size=(9, agent.action_dim)).astype(np.float32), "episode": episode}
    probe = diag.ridge_fit(states["state"], states["ee"], 10.0)
    direct = np.linalg.norm(diag.ridge_predict(probe, states["state"]) - states["ee"], axis=1)
    np.testing.assert_allclose(diag.open_loop_probe_error(agent, states, probe, 0), direct, rtol=1e-6)
    assert len(diag.open_loop_probe_error(agent, states, probe, 1)) == 2 + 1 + 3
    assert len(diag.open_loop_probe_error(agent, states, probe, 3)) == 1  # episode 2's first frame only
    assert len(diag.open_loop_probe_error(agent, states, probe, 4)) == 0
    torch.manual_seed(0)
    one = diag.open_loop_probe_error(agent, states, probe, 3)
    # the one start: frame 5, fed frames 6-8's actions, against frame 8's EE
    rssm = agent.world_model.rssm
    f = torch.as_tensor(states["state"][5:6])
    state = diag.RSSMState(f[:, :rssm.deter_dim], f[:, rssm.deter_dim:])
    torch.manual_seed(0)
    with torch.no_grad():
        for k in (6, 7, 8):
            state, _ = rssm.imagine_step(state, torch.as_tensor(states["action"][k:k + 1]))
    expected = np.linalg.norm(diag.ridge_predict(probe, state.features().numpy()) - states["ee"][8], axis=1)
    np.testing.assert_allclose(one, expected, rtol=1e-5)


def test_goal_frames_by_updates_match_each_episode_to_its_metrics_row(smoke_run):
    """scripts/diagnose_stall.py's section 1 goal frames by updates on a real smoke run's replay and metrics.jsonl:
    with a few frames of one training episode set inside the radius (its row's return set to match), they count at
    every mark from the updates at which that row was collected and at none before; a row too few, a return that
    no longer matches or an evicted episode are caught; and the rows stop at the checkpoint's metrics_bytes."""
    import numpy as np

    from simreal import constants as C
    from simreal.models.checkpoint import REPLAY_DIR, load_checkpoint
    from simreal.models.replay import Replay

    diag = load_script("diagnose_stall")
    ckpt = load_checkpoint(smoke_run)
    replay = Replay.load(smoke_run / REPLAY_DIR, ckpt["replay"], None)
    rows = diag.collected_episode_rows(smoke_run, ckpt.get("metrics_bytes"))
    next_id = int(ckpt["replay"]["next_id"])
    assert len(rows) == next_id == replay.num_episodes  # the smoke run ingests no dataset and evicts nothing
    plain = diag.goal_frames_by_updates(replay, rows, next_id)
    inside = sum(int(np.sum(ep[C.KEY_REWARD][1:] >= 1.0)) for ep in replay.iter_episodes())
    assert plain["frames"] == inside and plain["stored"] == len(rows) and plain["evicted"] == 0
    assert max(plain["marks"]) == max(int(r["updates"]) for r in rows)
    # three frames of the last training episode with updates before it set inside the radius
    k = max(i for i, r in enumerate(rows) if r["episode/prefill"] == 0.0 and r["updates"] > 0)
    at = int(rows[k]["updates"])
    episodes = [dict(ep) for ep in replay.iter_episodes()]
    reward = episodes[k][C.KEY_REWARD].copy()
    reward[1:4] = 1.0
    episodes[k][C.KEY_REWARD] = reward
    rows = [dict(r) for r in rows]
    rows[k]["episode/return"] = float(reward[1:].sum(dtype=np.float64))
    rows[k]["episode/out_of_area"] = 0.0
    marked = Replay(replay.capacity_steps)
    for eid, ep in zip(replay.episode_ids, episodes):
        marked.add_episode(ep, episode_id=eid)
    g = diag.goal_frames_by_updates(marked, rows, next_id, marks=[0, at - 1, at, at + 10_000])
    assert g["marks"] == {0: inside, at - 1: inside, at: inside + 3, at + 10_000: inside + 3}
    assert g["frames"] == inside + 3 and g["first"] <= at and g["first_in_area"] <= at
    assert inside or g["first"] == g["first_in_area"] == at
    with pytest.raises(ValueError, match=r"replay episode \d+ .* does not match its metrics.jsonl row"):
        diag.goal_frames_by_updates(marked, rows[1:] + rows[:1], next_id)  # rows shifted by one episode
    with pytest.raises(ValueError, match="does not match its metrics.jsonl row"):
        diag.goal_frames_by_updates(replay, rows, next_id)  # row k's return is no longer episode k's
    with pytest.raises(ValueError, match="episode rows but the replay has given out only"):
        diag.goal_frames_by_updates(marked, rows + rows[:1], next_id - 1)
    evicted = Replay(replay.capacity_steps)
    for eid, ep in list(zip(replay.episode_ids, episodes))[1:]:
        evicted.add_episode(ep, episode_id=eid)
    e = diag.goal_frames_by_updates(evicted, rows, next_id)
    assert e["evicted"] == 1 and e["stored"] == len(rows) - 1 and e["frames"] == inside + 3
    # the rows a checkpoint read: the file cut at its metrics_bytes, not what was logged after it
    assert len(diag.collected_episode_rows(smoke_run, 0)) == 0
    assert len(diag.collected_episode_rows(smoke_run, None)) >= len(rows)


def test_diagnose_stall_reads_a_kept_snapshot_with_its_own_replay(tmp_path):
    """diagnose_stall.py on a snapshots/ckpt_*.pt of a run kept with loop.keep_checkpoint_every_episodes: the
    snapshot's weights and the replay its manifest names (the episodes stored when it was written, read from the
    run directory above it), not the latest checkpoint's."""
    import subprocess

    from simreal.data.collect import CollectArgs, run_collect
    from simreal.models.checkpoint import load_checkpoint
    from simreal.models.train import TrainArgs, run_train

    run_dir, expert = tmp_path / "run", tmp_path / "expert"
    run_train(TrainArgs(env="simreal/Reach-sim-v0", agent="daydreaming", preset="smoke", run_dir=run_dir,
                        progress=False, num_threads=1, set=("loop.keep_checkpoint_every_episodes=2",)))
    run_collect(CollectArgs(env="simreal/Reach-sim-v0", out=expert, episodes=2, seed=500, max_episode_steps=20,
                            progress=False))
    first = min((run_dir / "snapshots").glob("ckpt_*.pt"))  # after pretraining: the prefill episodes only
    kept, latest = load_checkpoint(first), load_checkpoint(run_dir)
    assert kept["counters"]["train_episodes"] == 0 < latest["counters"]["train_episodes"]
    out = subprocess.run([sys.executable, str(SCRIPTS / "diagnose_stall.py"), str(first), str(expert), "--threads", "1"],
                         capture_output=True, text=True, check=True).stdout
    assert f"checkpoint {first}" in out
    episodes = int(re.search(r"^replay: \d+ frames in (\d+) episodes", out, re.M).group(1))
    assert episodes == len(kept["replay"]["episode_ids"]) < len(latest["replay"]["episode_ids"])


def test_probe_ee_and_diagnose_stall_run_on_a_smoke_run(tmp_path, smoke_run):
    """scripts/probe_ee.py and scripts/diagnose_stall.py end to end on a real smoke run and 4 recorded expert
    episodes. The probe's 'training mean' row (predicting the even episodes' mean EE for the odd episodes) is
    recomputed here from the dataset itself; diagnose_stall prints its replay coverage and reward-head tables and,
    with --reward-ensemble, --ensemble-priors and --count-table, sections 6, 7 and 8, fit to (or counting) replay
    states sampled once for all three, for --ensemble-steps Adam steps each (300 here; 4000 by default, as in the study); neither warns about read-only
    arrays or empty means, and neither writes to the run. diagnose_stall's bad flags (no or a negative or non-finite
    prior weight, no thread, no ensemble step, a negative or orphan --count-draws or --count-tables) give one line."""
    import subprocess

    import numpy as np

    from simreal import constants as C
    from simreal.data import EpisodeDataset
    from simreal.data.collect import CollectArgs, run_collect

    run_dir, expert = smoke_run, tmp_path / "expert"
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    run_collect(CollectArgs(env="simreal/Reach-sim-v0", out=expert, episodes=4, seed=500, max_episode_steps=20,
                            progress=False))
    out = subprocess.run([sys.executable, str(SCRIPTS / "probe_ee.py"), str(run_dir), str(expert),
                          "--dynamics-steps", "0"], capture_output=True, text=True, check=True)
    assert "not writable" not in out.stderr  # the reader's read-only arrays are copied, not shared
    assert "Mean of empty slice" not in out.stderr  # an axis side with no frame prints n/a, not numpy's warning
    ee = [np.asarray(ep[C.KEY_EE_POS_TRUE])[1:] for ep in EpisodeDataset.open(expert).iter_episodes(keys=[C.KEY_EE_POS_TRUE])]
    train, test = np.concatenate(ee[0::2]), np.concatenate(ee[1::2])
    expected_mm = 1e3 * np.sqrt(((test - train.mean(0)) ** 2).sum(1).mean())
    row = next(line for line in out.stdout.splitlines() if line.startswith("| training mean |"))
    assert float(row.strip("| ").split("|")[-1]) == pytest.approx(expected_mm, abs=0.06)
    assert any(line.startswith("| state (") for line in out.stdout.splitlines())
    diag_run = subprocess.run([sys.executable, str(SCRIPTS / "diagnose_stall.py"), str(run_dir), str(expert),
                               "--threads", "1", "--reward-ensemble", "--ensemble-priors", "1", "--ensemble-steps", "300",
                               "--count-table", "--count-draws", "2", "--count-tables", "2", "--imagined"],
                              capture_output=True, text=True, check=True)
    assert "not writable" not in diag_run.stderr
    diag = diag_run.stdout
    assert "## 6. an ensemble of reward heads" in diag and "\na fresh ensemble of 4 x 64 units" in diag
    assert "## 7. reward ensembles with randomised prior functions" in diag and "\nbeta = 1: 4 x 64 units" in diag
    assert diag.count("replay states for the ensembles:") == 1  # sampled once, for section 6, and reused by 7, 8
    frames = re.search(r"replay states for the ensembles: (\d+) frames", diag).group(1)
    assert f"units, 300 steps on {frames} replay states" in diag.split("## 6.")[1].split("## 7.")[0]
    assert f"units, 300 steps on {frames} replay states" in diag.split("## 7.")[1].split("## 8.")[0]
    # section 8: the smoke run has no count table, so a fresh one (an ensemble of 2, as asked) counts the same states
    counted = re.search(r"a fresh count table \(2 x 6 projections, cells 1 std wide, 2\^16 entries each, decay 0\.99\) "
                        r"counting (\d+) replay states", diag.split("## 8.")[1])
    assert counted is not None and counted.group(1) == frames
    assert "| EE-goal distance cm | frames | true reward | reward head | cell count | count bonus |" in diag
    draws = re.findall(r"^draw (\d) \(torch seed (\d+)\): ([\d.]+) against ([\d.]+), ratio ([\d.]+)$", diag, re.M)
    assert [(d[0], d[1]) for d in draws] == [("0", "100"), ("1", "101")]
    assert "2 more fresh count tables of 2 table(s) each" in diag
    for _, _, goal, shell, ratio in draws:  # the ratio is the two printed means' (to their rounding)
        assert 0.0 < float(goal) <= 1.0 and 0.0 < float(shell) <= 1.0
        assert float(ratio) == pytest.approx(float(goal) / float(shell), abs=0.01 + 0.002 * float(ratio))
    # section 9: the same fresh table (drawn once, for both sections), imagined rollouts from every dataset state
    assert diag.count("a fresh count table (") == 1
    probe = re.search(r"EE probe \(ridge, penalty 10, (\d+) frames of the even episodes\): error on the odd episodes' "
                      r"(\d+) recorded states ([\d.]+) cm median", diag.split("## 9.")[1])
    assert probe is not None, diag.split("## 9.")[1]
    assert int(probe.group(1)) + int(probe.group(2)) == 4 * 20  # 4 expert episodes of 20 frames after the first
    assert f"{4 * 20} rollouts of 4 imagined steps" in diag  # smoke: behavior.imag_horizon = 4
    # the open-loop check starts from every frame with 4 more in its episode: 16 of each episode's 20
    assert re.search(r"the same probe 4 imagined steps on, fed the recorded next actions, against the true EE 4 "
                     rf"frames later: [\d.]+ cm median, [\d.]+ cm mean over {4 * 16} starts", diag), diag.split("## 9.")[1]
    header = ("| EE-goal distance cm | frames | reward head | imagined reward head | bonus | imagined bonus | "
              "uncounted % | lambda-return | probe distance | after 4 steps |")
    rows = [r for r in diag.split("## 9.")[1].split(header)[1].strip().splitlines()[1:] if r.startswith("|")]
    assert rows and sum(int(r.split("|")[2]) for r in rows) == 4 * 20
    for r in rows:
        _, _, _, _, bonus, imagined, uncounted, ret, d0, d1 = (c.strip() for c in r.strip("|").split("|"))
        assert 0.0 < float(bonus) <= 1.0 and 0.0 < float(imagined) <= 1.0 and 0.0 <= float(uncounted) <= 100.0
        assert np.isfinite(float(ret)) and float(d0) >= 0.0 and float(d1) >= 0.0
    assert "## 1. replay coverage" in diag and "| EE-goal distance cm | frames | true reward | reward head |" in diag
    # the reward-prioritised pool, recomputed from the replay's episode files (the smoke run's priority is 0)
    from simreal.models.checkpoint import REPLAY_DIR

    rewards = np.concatenate([np.load(p)[C.KEY_REWARD] for p in sorted((run_dir / REPLAY_DIR).glob("ep_*.npz"))])
    in_pool = rewards >= np.quantile(rewards, 0.98)
    pool = re.search(r"reward-prioritised pool \(0\.98-quantile; this run's priority 0\): (\d+) frames with reward "
                     r">= (-?[\d.]+), EE-goal distance (\d+)-(\d+) mm; inside the radius: (\d+) frames", diag)
    assert pool is not None, diag.split("## 2.")[0]
    assert int(pool.group(1)) == int(in_pool.sum()) < len(rewards)
    assert float(pool.group(2)) == pytest.approx(rewards[in_pool].min(), abs=5e-4)
    assert int(pool.group(5)) == int(np.sum(rewards >= 1.0))
    goal = re.search(r"^frames inside the 7 mm radius by the updates at which their episode was collected: (.*); first "
                     r"episode with one: .*; (\d+) frames in \d+ of (\d+) collected episodes stored$", diag, re.M)
    assert goal is not None, diag.split("## 2.")[0]
    assert int(goal.group(2)) == int(np.sum(np.concatenate([np.load(p)[C.KEY_REWARD][1:] for p in sorted(
        (run_dir / REPLAY_DIR).glob("ep_*.npz"))]) >= 1.0))
    assert int(goal.group(3)) == len(list((run_dir / REPLAY_DIR).glob("ep_*.npz")))
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before  # both only read the run
    for argv, message in ((["--ensemble-priors"], "--ensemble-priors: expected at least one argument"),
                          (["--ensemble-priors", "1", "-1"], "--ensemble-priors: expected finite prior weights >= 0, got -1"),
                          (["--ensemble-priors", "nan"], "--ensemble-priors: expected finite prior weights >= 0, got nan"),
                          (["--threads", "0"], "--threads: expected at least 1, got 0"),
                          (["--ensemble-steps", "0"], "--ensemble-steps: expected at least 1, got 0"),
                          (["--count-table", "--count-draws", "-1"], "--count-draws: expected at least 0, got -1"),
                          (["--count-draws", "2"], "--count-draws: needs --count-table"),
                          (["--count-table", "--count-tables", "-1"], "--count-tables: expected at least 1, got -1"),
                          (["--count-tables", "2"], "--count-tables: needs --count-table"),
                          (["--goal-marks", "500", "-1"], "--goal-marks: expected update counts >= 0, got -1")):
        bad = subprocess.run([sys.executable, str(SCRIPTS / "diagnose_stall.py"), str(run_dir), str(expert), *argv],
                             capture_output=True, text=True)
        assert bad.returncode == 2 and message in bad.stderr and bad.stdout == "", (argv, bad.stderr)
    # the default the study's diagnoses used (4000 steps each) is the one --help reports and main() parses
    usage = subprocess.run([sys.executable, str(SCRIPTS / "diagnose_stall.py"), "--help"],
                           capture_output=True, text=True, check=True).stdout
    assert "default 4000, the figure of every diagnosis in studies/learning" in " ".join(usage.split())
