"""Helpers of the study scripts in scripts/ (run by hand, so tested here)."""

from __future__ import annotations

import importlib.util
import pathlib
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


def test_update_timing_resumes_a_copy_and_leaves_the_run_as_it_was(tmp_path):
    """scripts/update_timing.py on a real smoke run: one row per block, steal a share, and the run directory is
    byte-for-byte the same afterwards (the resume that cuts metrics.jsonl happens in a copy). A directory that is
    not a run is one error naming it."""
    import subprocess

    from simreal.models.train import TrainArgs, run_train

    run_dir = tmp_path / "run"
    run_train(TrainArgs(env="simreal/Reach-sim-v0", agent="daydreaming", preset="smoke", run_dir=run_dir,
                        progress=False, num_threads=1))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    out = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), str(run_dir), "--updates", "1",
                          "--blocks", "2", "--pause-s", "0", "--threads", "1"], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    rows = [line.split() for line in out[1:]]
    assert out[0].split()[:2] == ["block", "s/update"] and [r[0] for r in rows] == ["0", "1"]
    for _, seconds, cpu_per_wall, steal, faults in rows:
        assert float(seconds) > 0 and float(cpu_per_wall) > 0 and int(faults) >= 0
        if sys.platform.startswith("linux"):
            assert 0.0 <= float(steal.rstrip("%")) <= 100.0
    same = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), str(run_dir), "--updates", "1",
                           "--blocks", "1", "--threads", "1", "--same-batch"], capture_output=True, text=True,
                          check=True).stdout.splitlines()
    assert [line.split()[0] for line in same[1:]] == ["0"]
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before
    for argv, message in (([str(tmp_path)], f"{tmp_path}: expected a simreal train run directory"),
                          ([str(run_dir), "--updates", "0"], "--updates: expected at least 1, got 0"),
                          ([str(run_dir), "--pause-s", "-1"], "--pause-s: expected seconds >= 0, got -1.0")):
        bad = subprocess.run([sys.executable, str(SCRIPTS / "update_timing.py"), *argv], capture_output=True, text=True)
        assert bad.returncode == 2 and message in bad.stderr, bad.stderr
