"""The dashboard without a browser: catalog, filter/sort, pairing, divergence, security rules, CLI wiring.

The helpers at the top also build the datasets of tests/test_dashboard_browser.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from simreal import constants as C
from simreal import scene as S
from simreal.data import DatasetMeta, DatasetWriter, synthetic_episode
from simreal.kinematics import panda_kinematics
from simreal.tasks import get_task

# ----------------------------------------------------------------------------- test data

def panda_episode(seed: int, num_steps: int, task: str = "reach", *, terminated: bool = False, joint_offset: float = 0.0, brightness: int = 0) -> dict[str, np.ndarray]:
    """A synthetic episode whose arm really moves inside the task's area, gripper down.

    The EE follows a smooth loop in the motion area; the joints are
    Pinocchio IK of it (so they stay within the Panda's limits, and trail
    and arm agree), the camera frames change every frame, and goal and cube
    follow the task. ``joint_offset`` (radians, growing over the episode) and
    ``brightness`` make a "reality" partner differ from its sim episode.
    """
    spec = get_task(task)
    ep = synthetic_episode(seed, num_steps, action_dim=spec.action_dim, terminated=terminated)
    T = num_steps + 1
    rng = np.random.default_rng(seed + 1000)
    lo, hi = np.asarray(spec.area_lo_m), np.asarray(spec.area_hi_m)
    centre, radius = (lo + hi) / 2, 0.35 * (hi - lo)
    angle = rng.uniform(0, 2 * np.pi) + np.linspace(0, 1.5 * np.pi, T)
    path = centre + radius * np.stack([np.cos(angle), np.sin(angle), np.sin(2 * angle)], axis=1)  # (T, 3)
    if spec.planar:
        path[:, 2] = spec.plane_z_m
    kin = panda_kinematics()
    q = np.empty((T, 7))
    seed_q = None
    for t in range(T):
        q[t] = seed_q = kin.ik(path[t], seed_q)
    q = q + joint_offset * np.linspace(0, 1, T)[:, None]
    ee = np.array([kin.ee_pos(qt) for qt in q])
    ep[C.KEY_STATE] = np.concatenate([ee, q], axis=1).astype(np.float32)
    ep[C.KEY_EE_POS_TRUE] = ee.astype(np.float32)
    goal = np.asarray(spec.goal_pos_m if spec.goal_pos_m is not None else (*centre[:2], spec.plane_z_m), np.float32)
    ep[C.KEY_GOAL_POS] = np.tile(goal, (T, 1))
    if spec.has_cube:
        start = np.array([*centre[:2], S.CUBE_HALF_SIZE_M], np.float32)
        ep[C.KEY_CUBE_POS_TRUE] = start + np.linspace(0, 0.03, T, dtype=np.float32)[:, None] * np.array([1, 0, 0], np.float32)
    else:
        ep[C.KEY_CUBE_POS_TRUE] = np.full((T, 3), np.nan, np.float32)
    if brightness:
        ep[C.KEY_IMAGE] = np.clip(ep[C.KEY_IMAGE].astype(np.int16) + brightness, 0, 255).astype(np.uint8)
    return ep


def write_dataset(root: Path, episodes: list[dict[str, np.ndarray]], *, task: str = "reach", world: str = "sim", extra: dict | None = None) -> Path:
    """Write ``episodes`` as one dataset at ``root``."""
    spec = get_task(task)
    meta = DatasetMeta(world=world, task=task, env_id=f"simreal/{task.capitalize()}-{world}-v0", policy="test", extra=extra or {})
    with DatasetWriter(root, action_dim=spec.action_dim, meta=meta) as w:
        for i, ep in enumerate(episodes):
            w.write_episode(ep, seed=i)
    return root


def write_pair(root: Path, num_episodes: int = 2, num_steps: int = 20, condition: str = "default") -> tuple[Path, Path]:
    """A `simreal gap`-style pair: ``root/pairs/<condition>/sim`` and ``.../real``, episode i pairs with episode i."""
    base = root / "pairs" / condition
    sim_eps = [panda_episode(10 + i, num_steps) for i in range(num_episodes)]
    real_eps = [panda_episode(10 + i, num_steps, joint_offset=0.15, brightness=25) for i in range(num_episodes)]
    pair = lambda role, partner: {"pair": {"role": role, "partner": partner, "condition": condition, "episode_map": "identity"}}  # noqa: E731
    sim = write_dataset(base / "sim", sim_eps, world="sim", extra=pair("sim", "../real"))
    real = write_dataset(base / "real", real_eps, world="real", extra=pair("real", "../sim"))
    return sim, real


def write_corrupt(root: Path) -> Path:
    """A directory that looks like a dataset but whose info.json is not JSON."""
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{ this is not json")
    return root


def make_all(root: Path) -> dict[str, Path]:
    """The datasets of the dashboard tests: a reach dataset, a push dataset, a sim/real pair, a corrupt one."""
    reach = write_dataset(root / "reach_sim", [panda_episode(0, 30), panda_episode(1, 12, terminated=True), panda_episode(2, 24)])
    push = write_dataset(root / "push_sim", [panda_episode(3, 16, "push")], task="push")
    write_pair(root / "gap")
    broken = write_corrupt(root / "broken")
    return {"reach": reach, "push": push, "gap": root / "gap", "broken": broken}


@pytest.fixture(scope="module")
def data_dirs(tmp_path_factory) -> dict[str, Path]:
    return make_all(tmp_path_factory.mktemp("dash"))


# ----------------------------------------------------------------------------- catalog


def test_catalog_lists_every_dataset_and_reports_the_broken_one(data_dirs):
    from simreal.dashboard import Catalog

    cat = Catalog([data_dirs["reach"], data_dirs["push"], data_dirs["gap"], data_dirs["broken"], data_dirs["reach"].parent / "missing"])
    names = [e.name for e in cat.entries]
    assert names[:2] == [str(data_dirs["reach"]), str(data_dirs["push"])]
    assert any(n.endswith("pairs/default/real") for n in names) and any(n.endswith("pairs/default/sim") for n in names)
    errors = cat.errors()
    assert len(errors) == 2, errors
    assert str(data_dirs["broken"]) in errors[0] and "not valid JSON" in errors[0]
    assert "missing" in errors[1] and "no such file" in errors[1]
    assert all("\n" not in e for e in errors)
    assert cat.entry(0).num_episodes == 3 and cat.entry(0).task is not None
    assert "(unreadable)" in cat.labels()[-1]


def test_pairs_link_to_partner_and_divergence(data_dirs):
    from simreal.dashboard import Catalog
    from simreal.dashboard._episode import build_view

    cat = Catalog([data_dirs["gap"]])
    sim = next(e for e in cat.entries if e.name.endswith("sim"))
    real = next(e for e in cat.entries if e.name.endswith("real"))
    assert sim.pair.role == "sim" and sim.pair.partner_index == real.index and sim.pair.problem is None
    view = build_view(cat, sim.index, 1)
    assert view.paired and view.main.name == "real" and view.ghost.name == "sim"
    d = view.divergence
    assert d.ee_mm[0] < 1e-3 and d.ee_mm[-1] > 10.0  # same start, then the real joints drift away from sim
    assert np.all(np.isnan(d.cube_mm))  # reach has no cube
    assert np.all(d.image_mad > 10)  # brightness +25 (clipped at 255)
    img = view.camera_image(3, 3)
    assert img.shape == (64 * 3, 3 * 64 * 3 + 2 * 4, 3) and img.dtype == np.uint8


def test_partner_outside_the_served_datasets_is_not_opened(data_dirs):
    from simreal.dashboard import Catalog
    from simreal.dashboard._episode import build_view

    sim_only = data_dirs["gap"] / "pairs" / "default" / "sim"
    cat = Catalog([sim_only])
    entry = cat.entry(0)
    assert entry.pair.partner_index is None and "not among the served datasets" in entry.pair.problem
    view = build_view(cat, 0, 0)
    assert not view.paired and any("not among the served" in n for n in view.notes)


def test_filter_and_sort():
    from simreal.dashboard import EpisodeFilter, select_episodes
    from simreal.dashboard._catalog import episode_label

    stats = {
        "episode_index": np.arange(4),
        "length": np.array([10, 40, 20, 40]),
        "return": np.array([1.0, 5.0, -0.5, 3.0]),
        "success": np.array([False, True, False, True]),
        "out_of_area": np.array([True, False, True, False]),
    }
    assert select_episodes(stats, EpisodeFilter()) == [0, 1, 2, 3]
    assert select_episodes(stats, EpisodeFilter(success_only=True)) == [1, 3]
    assert select_episodes(stats, EpisodeFilter(out_of_area_only=True)) == [0, 2]
    assert select_episodes(stats, EpisodeFilter(min_return=1.0)) == [0, 1, 3]
    assert select_episodes(stats, EpisodeFilter(sort_by="return")) == [1, 3, 0, 2]
    assert select_episodes(stats, EpisodeFilter(sort_by="length")) == [1, 3, 2, 0]  # ties by index
    assert select_episodes(stats, EpisodeFilter(success_only=True, out_of_area_only=True)) == []
    assert episode_label(stats, 1) == "#1  R=5.00  len=40  success"
    with pytest.raises(ValueError, match="sort_by"):
        EpisodeFilter(sort_by="name")  # type: ignore[arg-type]


def test_episode_cache_shares_and_bounds(data_dirs):
    from simreal.dashboard import Catalog

    cat = Catalog([data_dirs["reach"]], episode_cache_size=2)
    a = cat.episodes.get(0, 0)
    assert cat.episodes.get(0, 0) is a and cat.episodes.loads == 1
    cat.episodes.get(0, 1)
    cat.episodes.get(0, 2)
    cat.episodes.get(0, 0)  # evicted by the two above: decoded again
    assert cat.episodes.loads == 4
    with pytest.raises(IndexError):
        cat.episodes.get(0, 3)


def test_scene_helpers():
    from simreal.dashboard._scene import box_edges, resolve_mesh_uri

    edges = box_edges(np.zeros(3), np.ones(3))
    assert edges.shape == (12, 2, 3)
    lengths = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    assert np.allclose(lengths, 1.0)  # each edge changes one coordinate
    assert resolve_mesh_uri("package://meshes/visual/link1.obj", urdf_dir=Path("/u")) == "/u/meshes/visual/link1.obj"


# ----------------------------------------------------------------------------- args, command, CLI


def test_args_default_to_localhost_and_validate():
    from simreal.dashboard import DashboardArgs

    args = DashboardArgs(data=("a",))
    assert args.host == "127.0.0.1" and args.port == 8080 and args.data == (Path("a"),)
    with pytest.raises(ValueError, match="port"):
        DashboardArgs(data=("a",), port=70000)
    with pytest.raises(ValueError, match="data"):
        DashboardArgs(data=())


def test_dashboard_command_quotes_paths():
    from simreal.dashboard import dashboard_command

    cmd = dashboard_command(["runs/demo/sim", "my runs/real"])
    assert cmd == "simreal dashboard --data runs/demo/sim 'my runs/real' --port 8080"


def test_cli_dispatches_dashboard(monkeypatch, tmp_path):
    import simreal.cli as cli
    import simreal.dashboard.app as app_mod

    seen = {}
    monkeypatch.setattr(app_mod, "run_dashboard", lambda args: seen.setdefault("args", args))
    assert cli.main(["dashboard", "--data", str(tmp_path), "x", "--port", "0"]) == 0
    assert seen["args"].data == (tmp_path, Path("x")) and seen["args"].host == "127.0.0.1" and seen["args"].port == 0
    assert cli.main(["dashboard", "--data", str(tmp_path), "--port", "99999"]) == 2


def test_no_text_input_and_pickers_map_to_indices():
    """Security: the page has no free-text widget, so nothing a client types can name a file."""
    import inspect

    import simreal.dashboard._panels as panels

    src = inspect.getsource(panels)
    assert "add_text(" not in src and "add_upload_button(" not in src
    json.dumps(panels.SORT_LABELS)  # plain labels only


def test_markdown_from_data_cannot_inject_html():
    """viser renders markdown with raw HTML; text that comes from files must reach it inert."""
    from simreal.dashboard._panels import md_code, md_text

    evil = "x`<img src=x onerror=alert(1)>\n\n<script>alert(2)</script>"
    code = md_code(evil)
    assert code.startswith("`") and code.endswith("`") and code.count("`") == 2 and "\n" not in code
    prose = md_text(evil)
    assert "<" not in prose and ">" not in prose and "\n" not in prose


def test_unusable_host_is_a_one_line_error():
    from simreal.dashboard.app import check_bindable

    check_bindable("127.0.0.1")
    with pytest.raises(ValueError, match="host: cannot resolve '256.0.0.1'"):
        check_bindable("256.0.0.1")
