"""Helpers of the study scripts in scripts/ (run by hand, so tested here)."""

from __future__ import annotations

import importlib.util
import pathlib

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
