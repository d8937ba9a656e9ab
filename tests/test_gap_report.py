"""``simreal gap``: paired sim/reality replays, the report's files, pair links, monotone presets, the decomposition.

Real envs, tiny sizes (2 episodes x 30 steps); nothing is mocked.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from simreal import constants as C
from simreal.cli import main
from simreal.data import EpisodeDataset
from simreal.real_bridge import GapSpec
from simreal.study.gap_report import (CONDITIONS, REPORT_KIND, GapArgs, condition_gaps, mean_ci, run_paired_replays,
                                      summarize, t_quantile_975, write_gap_report)

EPISODES, STEPS = 2, 30


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("gap") / "push_default"
    metrics = write_gap_report(GapArgs(task="push", gap="default", episodes=EPISODES, steps=STEPS, out=out,
                                       progress=False))
    return out, metrics


def test_report_files_are_written_and_metrics_are_strict_json(report):
    out, metrics = report
    on_disk = json.loads((out / "metrics.json").read_text(), parse_constant=lambda c: pytest.fail(f"non-strict {c}"))
    assert on_disk == metrics and on_disk["kind"] == REPORT_KIND
    assert on_disk["config"]["episode_seeds"] == [0, 1] and on_disk["ci"]["method"] == "student-t"
    assert list(on_disk["conditions"]) == list(CONDITIONS)
    for cond in on_disk["conditions"].values():
        for m in ("ee_mm", "cube_mm", "image_abs_diff"):
            curve = cond["metrics"][m]["curve"]
            assert len(curve["mean"]) == STEPS + 1 and curve["n"][0] == EPISODES
            final = cond["metrics"][m]["final"]
            assert final["ci_lo"] <= final["mean"] <= final["ci_hi"]
    text = (out / "report.md").read_text()
    assert "open-loop" in text and "| `floor` |" in text and "Student-t" in text and "divergence.png" in text
    png = (out / "divergence.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert not [p for p in out.rglob("*") if ".tmp-" in p.name]  # no temp files left behind


def test_pairs_are_datasets_whose_links_resolve(report):
    out, metrics = report
    sim_actions = None
    for c in CONDITIONS:
        sim, real = (EpisodeDataset.open(out / "pairs" / c / role) for role in ("sim", "real"))
        for ds, role, other in ((sim, "sim", real), (real, "real", sim)):
            pair = ds.meta.extra["pair"]
            assert pair == {"role": role, "partner": pair["partner"], "condition": c, "episode_map": "identity"}
            assert (ds.root / pair["partner"]).resolve() == other.root.resolve()
        assert (sim.meta.world, real.meta.world) == ("sim", "real")
        assert real.meta.gap == metrics["conditions"][c]["gap"] == condition_gaps("default")[c].to_dict()
        assert sim.num_episodes == real.num_episodes == EPISODES
        assert sim.episode_stats()["seed"].tolist() == real.episode_stats()["seed"].tolist() == [0, 1]
        for i in range(EPISODES):
            a_sim = sim.load_episode(i, [C.KEY_ACTION])[C.KEY_ACTION]
            a_real = real.load_episode(i, [C.KEY_ACTION])[C.KEY_ACTION]
            assert np.array_equal(a_sim, a_real)  # reality replays sim's actions open-loop
            if sim_actions is None:
                sim_actions = {}
            assert np.array_equal(sim_actions.setdefault(i, a_sim), a_sim)  # one sim rollout for every condition


def test_decomposition_is_consistent(report):
    _, metrics = report
    cond = metrics["conditions"]

    def final(c, m):
        return cond[c]["metrics"][m]["final"]["mean"]

    # Visual knobs do not touch dynamics: with the same actions, reality moves exactly as the floor's.
    assert metrics["checks"]["real_ee_bit_identical"]["visual_only==floor"]
    assert cond["visual_only"]["metrics"]["ee_mm"]["curve"]["mean"] == cond["floor"]["metrics"]["ee_mm"]["curve"]["mean"]
    assert cond["visual_only"]["metrics"]["cube_mm"]["per_episode_final"] == cond["floor"]["metrics"]["cube_mm"]["per_episode_final"]
    assert final("floor", "ee_mm") <= final("dynamics_only", "ee_mm")
    assert final("floor", "ee_mm") > 0  # the engine floor is real, and reported
    # Rendering: the visual knobs add image difference on top of the renderers' own.
    assert final("floor", "image_abs_diff") < final("visual_only", "image_abs_diff")
    assert final("dynamics_only", "image_abs_diff") < final("full", "image_abs_diff")


def test_dynamics_divergence_is_monotone_in_the_preset():
    """none <= mild <= default <= hard in the `full` condition's mean final EE divergence, same seeds.

    At 2 episodes x 30 push-expert steps the means are about 0.4, 1.1, 3.6 and 12 mm: each preset roughly
    triples the previous one (latency 0/0/1/2 steps and action noise 0/2/5/10 % dominate), far beyond the
    episode-to-episode spread, so this tiny size is robust. Strict inequalities are asserted.
    """
    ee = {}
    for preset in ("none", "mild", "default", "hard"):
        result = run_paired_replays("push", preset, episodes=EPISODES, steps=STEPS, conditions=("full",))
        ee[preset] = summarize(result)["conditions"]["full"]["metrics"]["ee_mm"]["final"]["mean"]
    assert ee["none"] < ee["mild"] < ee["default"] < ee["hard"], ee


def test_full_at_preset_none_is_the_floor():
    result = run_paired_replays("reach", GapSpec.preset("hard", scale=0.0), episodes=1, steps=5,
                                conditions=("full", "floor"))
    assert np.array_equal(result.curves["full"]["ee_mm"], result.curves["floor"]["ee_mm"])
    assert "cube_mm" not in result.curves["full"]  # reach has no cube
    s = summarize(result)["conditions"]["full"]["metrics"]["ee_mm"]["final"]
    assert s["n"] == 1 and s["ci_lo"] is None  # one episode: no interval, and strict JSON says so


def test_rerun_replaces_the_previous_report_and_foreign_dirs_are_refused(tmp_path, capsys):
    out = tmp_path / "rep"
    for episodes in (2, 1):
        write_gap_report(GapArgs(task="reach", gap="mild", episodes=episodes, steps=3, out=out, progress=False))
    assert EpisodeDataset.open(out / "pairs" / "full" / "real").num_episodes == 1
    assert json.loads((out / "metrics.json").read_text())["config"]["episodes"] == 1
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    assert main(["gap", "--task", "reach", "--episodes", "1", "--steps", "2", "--out", str(foreign),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(foreign) in err and "not empty" in err
    assert (foreign / "notes.txt").read_text() == "mine"


def test_bad_arguments_are_one_line_errors(capsys):
    for argv, needle in ((["--task", "pushh"], "task: expected one of"), (["--gap", "huge"], "gap: unknown preset"),
                         (["--episodes", "0"], "episodes: expected a positive integer")):
        assert main(["gap", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and needle in err, err
    with pytest.raises(ValueError, match="conditions: expected a non-empty subset"):
        run_paired_replays("push", "default", episodes=1, steps=1, conditions=("everything",))


def test_t_interval_matches_scipy_and_hand_computation():
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 5, 29, 30, 31, 50, 200, 10_000):
        assert math.isclose(t_quantile_975(df), scipy_stats.t.ppf(0.975, df), rel_tol=2e-5), df
    x = np.array([1.0, 2.0, 4.0, np.nan])
    ci = mean_ci(x)
    half = 4.30265 * np.std([1, 2, 4], ddof=1) / math.sqrt(3)
    assert ci["n"] == 3 and math.isclose(ci["mean"], 7 / 3) and math.isclose(ci["ci_hi"] - ci["mean"], half)
    assert mean_ci([np.nan]) == {"mean": None, "ci_lo": None, "ci_hi": None, "n": 0}


@pytest.mark.slow
def test_demo_writes_a_gap_report_per_task(tmp_path, capsys):
    from simreal.study.demo import DemoArgs, run_demo

    run_demo(DemoArgs(out=tmp_path, episodes=1, tasks=("reach",), gap_episodes=1, gap_steps=5))
    printed = capsys.readouterr().out
    assert (tmp_path / "gap_reach" / "report.md").is_file() and (tmp_path / "gap_reach" / "pairs" / "floor" / "sim").is_dir()
    assert "gap_<task>/report.md" in printed


def test_a_replay_that_leaves_the_area_ends_as_a_terminal_episode(tmp_path):
    from simreal.data import DatasetWriter, EpisodeRecorder
    from simreal.data.collect import dataset_meta_for, env_id_for
    from simreal.envs import PandaTaskEnv
    from simreal.study.gap_report import frame_divergence, replay_actions

    actions = [np.array([1.0, 0.0], np.float32)] * 80  # full speed +x: leaves the 0.26 m area within ~55 steps
    sim, real = PandaTaskEnv("push", "sim", max_episode_steps=80), PandaTaskEnv("push", "real", gap="mild")
    try:
        ro_sim, ro_real = replay_actions(sim, actions, seed=3), replay_actions(real, actions, seed=3)
        assert ro_sim.terminated and ro_real.terminated and ro_real.steps < len(actions)
        div = frame_divergence(ro_sim, ro_real, has_cube=True)
        assert div["ee_mm"].shape == (min(ro_sim.steps, ro_real.steps) + 1,)
        meta = dataset_meta_for(real, env_id_for("push", "real"), "replay", {})
        with DatasetWriter(tmp_path / "ds", action_dim=2, meta=meta) as w:
            ro_real.record(EpisodeRecorder(w))
    finally:
        sim.close()
        real.close()
    ep = EpisodeDataset.open(tmp_path / "ds").load_episode(0, [C.KEY_IS_TERMINAL, C.KEY_OUT_OF_AREA])
    assert ep[C.KEY_IS_TERMINAL][-1] and ep[C.KEY_OUT_OF_AREA][-1] and ep[C.KEY_IS_TERMINAL].sum() == 1
