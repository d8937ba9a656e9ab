"""Dataset layer: round trips, lossless video, metadata, refusals, damaged files, LeRobot layout.

Everything writes real files under tmp_path; nothing is mocked.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from simreal import constants as C
from simreal.data import (
    CODEBASE_VERSION,
    DatasetError,
    DatasetMeta,
    DatasetWriter,
    EpisodeDataset,
    EpisodeRecorder,
    choose_codec,
    sample_sequences,
    synthetic_episode,
)

GAP = {
    "joint_damping": [0.8, 1.2],
    "scale": 0.1 + 0.2,  # 0.30000000000000004: must survive JSON exactly
    "third": 1 / 3,
    "tiny": 5e-324,
    "latency_steps": 2,
    "camera": {"fov_offset_deg": -1.25, "pose_offset_m": [0.001, -0.002, 0.0]},
    "preset": "mild",
    "enabled": True,
}
RECORDED_KEYS = [
    C.KEY_IMAGE, C.KEY_ACTION, C.KEY_STATE, C.KEY_REWARD, C.KEY_IS_FIRST, C.KEY_IS_LAST, C.KEY_IS_TERMINAL,
    C.KEY_SUCCESS, C.KEY_OUT_OF_AREA, C.KEY_EE_POS_TRUE, C.KEY_CUBE_POS_TRUE, C.KEY_GOAL_POS,
]  # fmt: skip


def make_meta(**overrides) -> DatasetMeta:
    kw = dict(world="real", task="reach", env_id="simreal/Reach-real-v0", gap=GAP, seeds={"env": 7}, policy="random")
    kw.update(overrides)
    return DatasetMeta(**kw)


def write_dataset(root: Path, episodes: list[dict], *, action_dim: int = 3, **writer_kw) -> None:
    with DatasetWriter(root, action_dim=action_dim, meta=writer_kw.pop("meta", make_meta()), **writer_kw) as w:
        for i, ep in enumerate(episodes):
            w.write_episode(ep, seed=100 + i)


def assert_episode_equal(got: dict, want: dict) -> None:
    for key in RECORDED_KEYS:
        assert got[key].dtype == np.asarray(want[key]).dtype, key
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)  # NaN == NaN here


# ----------------------------------------------------------------------------- round trips


def test_round_trip_every_field_and_bookkeeping(tmp_path):
    episodes = [
        synthetic_episode(0, 20),
        synthetic_episode(1, 7, terminated=True),
        synthetic_episode(2, 0),  # reset only: one frame, first and last
    ]
    episodes[0][C.KEY_CUBE_POS_TRUE][:] = np.nan  # reach has no cube
    write_dataset(tmp_path / "ds", episodes)
    ds = EpisodeDataset.open(tmp_path / "ds")
    assert (ds.num_episodes, ds.num_frames) == (3, 21 + 8 + 1)
    start = 0
    for i, want in enumerate(episodes):
        got = ds.load_episode(i)
        assert set(got) == set(ds.keys)
        assert_episode_equal(got, want)
        T = len(want[C.KEY_IMAGE])
        np.testing.assert_array_equal(got[C.KEY_FRAME_INDEX], np.arange(T))
        np.testing.assert_array_equal(got[C.KEY_EPISODE_INDEX], np.full(T, i))
        np.testing.assert_array_equal(got[C.KEY_INDEX], start + np.arange(T))
        np.testing.assert_array_equal(got[C.KEY_TASK_INDEX], np.zeros(T, np.int64))
        assert got[C.KEY_TIMESTAMP].dtype == np.float32
        np.testing.assert_array_equal(got[C.KEY_TIMESTAMP], (np.arange(T) / 10).astype(np.float32))
        start += T
    stats = ds.episode_stats()
    np.testing.assert_array_equal(stats["length"], [21, 8, 1])
    np.testing.assert_allclose(stats["return"], [e[C.KEY_REWARD].astype(np.float64).sum() for e in episodes])
    np.testing.assert_array_equal(stats["success"], [e[C.KEY_SUCCESS].any() for e in episodes])
    np.testing.assert_array_equal(stats["out_of_area"], [False, True, False])
    np.testing.assert_array_equal(stats["terminated"], [False, True, False])
    np.testing.assert_array_equal(stats["seed"], [100, 101, 102])
    everything = ds.load_all()
    assert everything[C.KEY_IMAGE].shape == (30, 64, 64, 3)
    np.testing.assert_array_equal(everything[C.KEY_INDEX], np.arange(30))
    lazy = list(ds.iter_episodes([2, 0], keys=[C.KEY_REWARD]))
    assert [len(e[C.KEY_REWARD]) for e in lazy] == [1, 21] and set(lazy[0]) == {C.KEY_REWARD}


finite_f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@st.composite
def random_episode(draw):
    action_dim = draw(st.sampled_from([2, 3]))
    T = draw(st.integers(min_value=1, max_value=12))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)

    def floats(shape):
        base = rng.uniform(-1e3, 1e3, shape).astype(np.float32)
        base.flat[0] = draw(finite_f32)  # hypothesis picks extreme values for one entry
        return base

    terminated = draw(st.booleans())
    frame = np.arange(T)
    ep = {
        C.KEY_IMAGE: rng.integers(0, 256, (T, 64, 64, 3), dtype=np.uint8),
        C.KEY_ACTION: floats((T, action_dim)),
        C.KEY_STATE: floats((T, 10)),
        C.KEY_REWARD: floats((T,)),
        C.KEY_IS_FIRST: frame == 0,
        C.KEY_IS_LAST: frame == T - 1,
        C.KEY_IS_TERMINAL: (frame == T - 1) & terminated,
        C.KEY_SUCCESS: rng.random(T) < 0.5,
        C.KEY_OUT_OF_AREA: rng.random(T) < 0.5,
        C.KEY_EE_POS_TRUE: floats((T, 3)),
        C.KEY_CUBE_POS_TRUE: np.where(rng.random((T, 3)) < 0.3, np.float32(np.nan), floats((T, 3))),
        C.KEY_GOAL_POS: floats((T, 3)),
    }
    ep[C.KEY_ACTION][0] = 0
    ep[C.KEY_REWARD][0] = 0
    return action_dim, ep


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(random_episode(), min_size=1, max_size=3))
def test_property_random_episodes_round_trip(drawn):
    action_dim = drawn[0][0]
    episodes = [ep for dim, ep in drawn if dim == action_dim]
    with tempfile.TemporaryDirectory() as tmp:
        write_dataset(Path(tmp) / "ds", episodes, action_dim=action_dim)
        ds = EpisodeDataset.open(Path(tmp) / "ds")
        assert ds.num_episodes == len(episodes)
        for i, want in enumerate(episodes):
            assert_episode_equal(ds.load_episode(i), want)


def test_video_is_lossless_for_noise_images(tmp_path):
    """Random noise is the hardest case for a codec; the bound is the codec's declared max error (0 for libx264rgb)."""
    codec = choose_codec()
    ep = synthetic_episode(3, 30)
    ep[C.KEY_IMAGE] = np.random.default_rng(3).integers(0, 256, ep[C.KEY_IMAGE].shape, dtype=np.uint8)
    write_dataset(tmp_path / "ds", [ep])
    got = EpisodeDataset.open(tmp_path / "ds").load_episode(0)[C.KEY_IMAGE]
    max_error = int(np.abs(got.astype(np.int16) - ep[C.KEY_IMAGE].astype(np.int16)).max())
    assert max_error <= codec.max_pixel_error
    if codec.encoder == "libx264rgb":
        assert max_error == 0 and codec.max_pixel_error == 0


def test_append_continues_numbering_and_stats_cover_all_committed_data(tmp_path):
    root = tmp_path / "ds"
    first = [synthetic_episode(i, 5 + i) for i in range(2)]
    write_dataset(root, first)
    more = [synthetic_episode(10, 9, terminated=True)]
    with DatasetWriter(root, action_dim=3, meta=make_meta(policy="actor-ckpt-3", seeds={"env": 99})) as w:
        assert w.num_episodes == 2
        assert w.write_episode(more[0], seed=5) == 2
    ds = EpisodeDataset.open(root)
    assert ds.num_episodes == 3 and ds.info["total_episodes"] == 3 and ds.info["total_frames"] == ds.num_frames == 6 + 7 + 10
    assert ds.meta.policy == "random" and ds.meta.seeds == {"env": 7}  # the dataset keeps its creation metadata
    assert [r.policy for r in ds.records] == ["random", "random", "actor-ckpt-3"]
    all_frames = ds.load_all()
    stats = ds.feature_stats()
    for key in (C.KEY_ACTION, C.KEY_STATE, C.KEY_EE_POS_TRUE):
        values = all_frames[key].astype(np.float64)
        np.testing.assert_allclose(stats[key]["mean"], values.mean(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(stats[key]["std"], values.std(0), rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(stats[key]["min"], values.min(0))
        np.testing.assert_array_equal(stats[key]["max"], values.max(0))
        assert stats[key]["count"] == [ds.num_frames]
    pixels = all_frames[C.KEY_IMAGE].reshape(-1, 3) / 255.0
    np.testing.assert_allclose(np.array(stats[C.KEY_IMAGE]["mean"]).reshape(3), pixels.mean(0), rtol=1e-9)
    assert np.array(stats[C.KEY_IMAGE]["std"]).shape == (3, 1, 1)


def test_empty_dataset_and_chunk_rollover(tmp_path):
    root = tmp_path / "ds"
    DatasetWriter(root, action_dim=2, meta=make_meta(task="push", env_id="simreal/Push-sim-v0", world="sim", gap={})).close()
    ds = EpisodeDataset.open(root)
    assert ds.num_episodes == 0 and ds.load_all()[C.KEY_IMAGE].shape == (0, 64, 64, 3)
    episodes = [synthetic_episode(i, 3, action_dim=2) for i in range(5)]
    with pytest.raises(ValueError, match="chunks_size differs: dataset has 1000, writer has 2"):
        with DatasetWriter(root, action_dim=2, chunks_size=2, meta=make_meta(task="push", env_id="simreal/Push-sim-v0", world="sim", gap={})):
            pass
    root2 = tmp_path / "ds2"
    write_dataset(root2, episodes, action_dim=2, chunks_size=2, meta=make_meta(world="sim", gap={}))
    ds2 = EpisodeDataset.open(root2)
    assert ds2.data_path(4).relative_to(root2).as_posix() == "data/chunk-002/file-000.parquet"
    assert ds2.video_path(3).relative_to(root2).as_posix() == "videos/observation.images.front/chunk-001/file-001.mp4"
    for i, ep in enumerate(episodes):
        assert_episode_equal(ds2.load_episode(i), ep)


# ----------------------------------------------------------------------------- metadata


def test_metadata_holds_gap_values_exactly(tmp_path):
    root = tmp_path / "ds"
    extra = {"pair": {"dataset": "../sim", "episode_map": {"0": 3, "1": 4}}}
    write_dataset(root, [synthetic_episode(0, 2)], meta=make_meta(extra=extra))
    raw = json.loads((root / "meta/info.json").read_text())["simreal"]
    assert raw["gap"] == GAP and raw["gap"]["scale"] == 0.30000000000000004 and raw["gap"]["tiny"] == 5e-324
    assert raw["world"] == "real" and raw["task"] == "reach" and raw["env_id"] == "simreal/Reach-real-v0"
    assert raw["seeds"] == {"env": 7} and raw["policy"] == "random" and raw["extra"] == extra
    assert raw["simreal_version"] == __import__("importlib.metadata").metadata.version("simreal")
    ds = EpisodeDataset.open(root)
    assert ds.meta.gap == GAP and ds.meta == make_meta(extra=extra)
    with DatasetWriter(root, action_dim=3, meta=make_meta()) as w:
        w.set_extra({"pair": {"dataset": "../other"}})
    assert EpisodeDataset.open(root).meta.extra == {"pair": {"dataset": "../other"}}


def test_gap_accepts_numpy_scalars_and_tuples_and_refuses_nan():
    meta = make_meta(gap={"a": np.float32(0.1), "b": (1, 2), "c": np.float64(1 / 7)})
    assert meta.gap == {"a": float(np.float32(0.1)), "b": [1, 2], "c": 1 / 7}
    with pytest.raises(ValueError, match=r"gap: non-finite float nan"):
        make_meta(gap={"a": math.nan})
    with pytest.raises(ValueError, match=r"world: expected one of \('sim', 'real'\), got 'reality'"):
        make_meta(world="reality")


@pytest.mark.parametrize(
    ("writer_kw", "message"),
    [
        (dict(meta=make_meta(task="push")), "task differs: dataset has 'reach', writer has 'push'"),
        (dict(meta=make_meta(world="sim")), "world differs: dataset has 'real', writer has 'sim'"),
        (dict(meta=make_meta(env_id="simreal/Reach-sim-v0")), "env_id differs: dataset has 'simreal/Reach-real-v0', writer has 'simreal/Reach-sim-v0'"),
        (dict(meta=make_meta(gap={**GAP, "scale": 0.3})), "gap['scale'] differs: dataset has 0.30000000000000004, writer has 0.3"),
        (dict(meta=make_meta(gap={**GAP, "camera": {**GAP["camera"], "fov_offset_deg": 0.0}})), "gap['camera']['fov_offset_deg'] differs"),
        (dict(meta=make_meta(gap={k: v for k, v in GAP.items() if k != "tiny"})), "gap['tiny'] differs: dataset has 5e-324, writer has '<absent>'"),
        (dict(meta=make_meta(camera={"fovy_deg": 42.0})), "camera['fovy_deg'] differs: dataset has '<absent>', writer has 42.0"),
        (dict(fps=20), "fps differs: dataset has 10, writer has 20"),
        (dict(action_dim=2), "action_dim differs: dataset has 3, writer has 2"),
        (dict(image_shape=(32, 32, 3)), "image_shape differs: dataset has (64, 64, 3), writer has (32, 32, 3)"),
    ],
)
def test_append_refuses_mixed_datasets(tmp_path, writer_kw, message):
    root = tmp_path / "ds"
    write_dataset(root, [synthetic_episode(0, 2)])
    kw = dict(action_dim=3, meta=make_meta()) | writer_kw
    with pytest.raises(ValueError) as err:
        DatasetWriter(root, **kw)
    assert message in str(err.value) and str(root) in str(err.value) and "\n" not in str(err.value)
    with DatasetWriter(root, action_dim=3, meta=make_meta()) as w:  # the refused writer released the lock
        assert w.num_episodes == 1


def test_second_writer_is_refused_while_first_is_open(tmp_path):
    root = tmp_path / "ds"
    with DatasetWriter(root, action_dim=3, meta=make_meta()):
        with pytest.raises(DatasetError, match="already open for writing by another process"):
            DatasetWriter(root, action_dim=3, meta=make_meta())


# ----------------------------------------------------------------------------- input validation


@pytest.mark.parametrize(
    ("key", "value", "message"),
    [
        (C.KEY_ACTION, lambda e: e[C.KEY_ACTION].__setitem__((3, 1), np.nan), "action: value nan at [3, 1] is not allowed"),
        (C.KEY_STATE, lambda e: e.__setitem__(C.KEY_STATE, e[C.KEY_STATE][:, :7]), "observation.state: expected shape (6, 10), got (6, 7)"),
        (C.KEY_IMAGE, lambda e: e.__setitem__(C.KEY_IMAGE, e[C.KEY_IMAGE] / 255.0), "observation.images.front: expected uint8 pixels, got float64"),
        (C.KEY_IS_FIRST, lambda e: e[C.KEY_IS_FIRST].__setitem__(2, True), "is_first: expected True exactly at frame 0, got True at frames [0, 2]"),
        (C.KEY_IS_LAST, lambda e: e[C.KEY_IS_LAST].__setitem__(5, False), "is_last: expected True exactly at the final frame 5"),
        (C.KEY_ACTION, lambda e: e[C.KEY_ACTION].__setitem__(0, 0.5), "frame 0 is the reset frame and must have zero action and reward"),
        (C.KEY_SUCCESS, lambda e: e.__setitem__(C.KEY_SUCCESS, np.full(6, 2)), "success: expected bool, got int64"),
        (C.KEY_REWARD, lambda e: e[C.KEY_REWARD].__setitem__(2, np.inf), "reward: value inf at [2] is not allowed; expected finite values"),
    ],
)
def test_bad_episode_is_refused_with_field_name(tmp_path, key, value, message):
    ep = synthetic_episode(0, 5)
    value(ep)
    with DatasetWriter(tmp_path / "ds", action_dim=3, meta=make_meta()) as w:
        with pytest.raises(ValueError) as err:
            w.write_episode(ep)
        assert message in str(err.value) and "\n" not in str(err.value)
        assert w.num_episodes == 0
    assert EpisodeDataset.open(tmp_path / "ds").num_episodes == 0


# ----------------------------------------------------------------------------- recorder (gymnasium episode)


def gym_like_episode(seed: int, num_steps: int, terminated: bool):
    """(obs, info) at reset and (action, obs, reward, terminated, truncated, info) per step, as gymnasium returns them."""
    ep = synthetic_episode(seed, num_steps, terminated=terminated)

    def obs_info(t):
        obs = {C.OBS_IMAGE: ep[C.KEY_IMAGE][t], C.OBS_EE_POS: ep[C.KEY_STATE][t, :3].astype(np.float64), C.OBS_JOINT_POS: ep[C.KEY_STATE][t, 3:]}
        info = {C.INFO_SUCCESS: bool(ep[C.KEY_SUCCESS][t]), C.INFO_OUT_OF_AREA: bool(ep[C.KEY_OUT_OF_AREA][t]), C.INFO_EE_POS_TRUE: ep[C.KEY_EE_POS_TRUE][t],
                C.INFO_CUBE_POS_TRUE: ep[C.KEY_CUBE_POS_TRUE][t], C.INFO_GOAL_POS: ep[C.KEY_GOAL_POS][t]}  # fmt: skip
        return obs, info

    steps = []
    for t in range(1, num_steps + 1):
        obs, info = obs_info(t)
        last = t == num_steps
        steps.append((ep[C.KEY_ACTION][t], obs, float(ep[C.KEY_REWARD][t]), last and terminated, last and not terminated, info))
    return ep, obs_info(0), steps


def test_recorder_commits_gymnasium_episodes(tmp_path):
    root = tmp_path / "ds"
    with DatasetWriter(root, action_dim=3, meta=make_meta()) as writer:
        rec = EpisodeRecorder(writer, policy="scripted")
        expected = []
        for seed, (n, term) in enumerate([(6, False), (3, True)]):
            ep, (obs, info), steps = gym_like_episode(seed, n, term)
            rec.reset(obs, info, seed=seed)
            results = [rec.step(*s) for s in steps]
            assert results == [None] * (n - 1) + [seed]
            expected.append(ep)
        _, (obs, info), steps = gym_like_episode(9, 4, False)
        rec.reset(obs, info, seed=9)
        rec.step(*steps[0])
        rec.reset(obs, info, seed=10)  # the unfinished episode is discarded
        assert writer.num_episodes == 2 and writer.in_episode
    ds = EpisodeDataset.open(root)
    assert ds.num_episodes == 2
    for i, want in enumerate(expected):
        assert_episode_equal(ds.load_episode(i), want)
    assert [r.policy for r in ds.records] == ["scripted", "scripted"]
    assert ds.episode_stats()["terminated"].tolist() == [False, True]


def test_recorder_copies_buffers_that_the_env_reuses(tmp_path):
    ep, (obs, info), steps = gym_like_episode(0, 3, False)
    image = obs[C.OBS_IMAGE].copy()
    ee_true = np.array(info[C.INFO_EE_POS_TRUE], np.float32)
    shared_obs, shared_info = dict(obs, **{C.OBS_IMAGE: image}), dict(info, **{C.INFO_EE_POS_TRUE: ee_true})
    with DatasetWriter(tmp_path / "ds", action_dim=3, meta=make_meta()) as writer:
        rec = EpisodeRecorder(writer)
        rec.reset(shared_obs, shared_info, seed=0)
        for action, step_obs, reward, term, trunc, step_info in steps:
            image[:] = step_obs[C.OBS_IMAGE]  # an env that renders into one buffer
            ee_true[:] = step_info[C.INFO_EE_POS_TRUE]
            rec.step(action, dict(step_obs, **{C.OBS_IMAGE: image}), reward, term, trunc, dict(step_info, **{C.INFO_EE_POS_TRUE: ee_true}))
    assert_episode_equal(EpisodeDataset.open(tmp_path / "ds").load_episode(0), ep)


def test_recorder_names_missing_info_key(tmp_path):
    _, (obs, info), _ = gym_like_episode(0, 2, False)
    del info[C.INFO_GOAL_POS]
    with DatasetWriter(tmp_path / "ds", action_dim=3, meta=make_meta()) as writer:
        with pytest.raises(ValueError, match="info: missing key 'goal_pos'"):
            EpisodeRecorder(writer).reset(obs, info, seed=0)


# ----------------------------------------------------------------------------- damaged files


@pytest.fixture
def small_dataset(tmp_path):
    root = tmp_path / "ds"
    write_dataset(root, [synthetic_episode(i, 10) for i in range(2)])
    return root


def assert_one_line_error_naming(err: pytest.ExceptionInfo, path: Path) -> None:
    msg = str(err.value)
    assert isinstance(err.value, DatasetError) and isinstance(err.value, ValueError)
    assert msg.startswith(str(path)) and "\n" not in msg, msg
    assert err.value.__cause__ is None and (err.value.__context__ is None or err.value.__suppress_context__), "no chained library traceback"


def truncate(path: Path, keep_fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep_fraction)])


def test_truncated_data_parquet_names_the_file(small_dataset):
    path = small_dataset / "data/chunk-000/file-001.parquet"
    truncate(path, 0.5)
    ds = EpisodeDataset.open(small_dataset)
    assert ds.load_episode(0)[C.KEY_REWARD].shape == (11,)  # the other episode is unaffected
    with pytest.raises(DatasetError) as err:
        ds.load_episode(1)
    assert_one_line_error_naming(err, path)


@pytest.mark.parametrize("damage", ["truncate", "garbage", "delete"])
def test_damaged_mp4_names_the_file(small_dataset, damage):
    path = small_dataset / "videos/observation.images.front/chunk-000/file-000.mp4"
    if damage == "truncate":
        truncate(path, 0.6)
    elif damage == "garbage":
        path.write_bytes(b"\x00not an mp4" * 100)
    else:
        path.unlink()
    ds = EpisodeDataset.open(small_dataset)
    with pytest.raises(DatasetError) as err:
        ds.load_episode(0)
    assert_one_line_error_naming(err, path)
    assert ds.load_episode(0, keys=[C.KEY_ACTION])[C.KEY_ACTION].shape == (11, 3)  # tabular data still readable


@pytest.mark.parametrize("damage", [b'{"codebase_version": "v3.0", "fps": 1', b"\xff\xfe garbage", b"[1, 2]", b'{"codebase_version": "v2.1"}'])
def test_garbled_info_json_names_the_file(small_dataset, damage):
    path = small_dataset / "meta/info.json"
    path.write_bytes(damage)
    with pytest.raises(DatasetError) as err:
        EpisodeDataset.open(small_dataset)
    assert_one_line_error_naming(err, path)
    with pytest.raises(DatasetError) as err:
        DatasetWriter(small_dataset, action_dim=3, meta=make_meta())
    assert_one_line_error_naming(err, path)


def test_missing_or_foreign_directory_is_refused(tmp_path):
    with pytest.raises(DatasetError) as err:
        EpisodeDataset.open(tmp_path / "nowhere")
    assert_one_line_error_naming(err, tmp_path / "nowhere" / "meta/info.json")
    (tmp_path / "notes.txt").write_text("not a dataset")
    with pytest.raises(DatasetError, match=r"holds no meta/info.json but is not empty \(\['notes.txt'\]\)"):
        DatasetWriter(tmp_path, action_dim=3, meta=make_meta())


def test_truncated_episodes_index_names_the_file(small_dataset):
    path = small_dataset / "meta/episodes/chunk-000/file-000.parquet"
    truncate(path, 0.3)
    with pytest.raises(DatasetError) as err:
        EpisodeDataset.open(small_dataset)
    assert_one_line_error_naming(err, path)


def test_orphans_are_ignored_by_reader_and_removed_by_writer(small_dataset):
    # What an interrupted commit of episode 2 leaves behind: its files under final and temp names.
    orphan_data = small_dataset / "data/chunk-000/file-002.parquet"
    orphan_data.write_bytes((small_dataset / "data/chunk-000/file-001.parquet").read_bytes())
    orphan_tmp = small_dataset / "videos/observation.images.front/chunk-000/.file-002.mp4.tmp-123-abcd"
    orphan_tmp.write_bytes(b"half an mp4")
    meta_tmp = small_dataset / "meta/episodes/chunk-000/.file-000.parquet.tmp-123-abcd"
    meta_tmp.write_bytes(b"half an index")
    ds = EpisodeDataset.open(small_dataset)
    assert ds.num_episodes == 2
    with DatasetWriter(small_dataset, action_dim=3, meta=make_meta()) as w:
        assert sorted(map(str, w.removed_orphans)) == sorted(
            str(p.relative_to(small_dataset)) for p in (orphan_data, orphan_tmp, meta_tmp)
        )
        assert w.write_episode(synthetic_episode(42, 4)) == 2
    assert not orphan_tmp.exists() and not meta_tmp.exists()
    assert_episode_equal(EpisodeDataset.open(small_dataset).load_episode(2), synthetic_episode(42, 4))


# ----------------------------------------------------------------------------- LeRobot v3 layout, read without simreal


def test_lerobot_style_read_with_only_pyarrow_av_and_info_templates(tmp_path):
    root = tmp_path / "ds"
    episodes = [synthetic_episode(i, 4 + i) for i in range(5)]
    write_dataset(root, episodes, chunks_size=2)
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    assert (info["fps"], info["robot_type"], info["total_episodes"], info["total_tasks"]) == (10, "franka_panda", 5, 1)
    assert info["total_frames"] == sum(len(e[C.KEY_REWARD]) for e in episodes)
    assert info["splits"] == {"train": "0:5"}
    for key, ft in info["features"].items():
        assert {"dtype", "shape", "names"} <= set(ft), key
    video_ft = info["features"][C.KEY_IMAGE]
    assert video_ft["dtype"] == "video" and video_ft["shape"] == [64, 64, 3]
    assert {"video.codec", "video.pix_fmt", "video.fps", "video.height", "video.width"} <= set(video_ft["info"])
    video_keys = [k for k, ft in info["features"].items() if ft["dtype"] == "video"]

    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    assert tasks == [{"task_index": 0, "task": "reach"}]
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == list(range(5))
    for row, want in zip(eps, episodes):
        data_file = root / info["data_path"].format(chunk_index=row["data/chunk_index"], file_index=row["data/file_index"])
        table = pq.read_table(data_file)
        frames = table.slice(0, table.num_rows).to_pydict()
        assert table.num_rows == row["length"] == row["dataset_to_index"] - row["dataset_from_index"]
        assert frames["index"] == list(range(row["dataset_from_index"], row["dataset_to_index"]))
        assert row["tasks"] == ["reach"] and set(frames["task_index"]) == {0}
        np.testing.assert_array_equal(np.array(frames[C.KEY_ACTION], np.float32), want[C.KEY_ACTION])
        for key in info["features"]:
            if key not in video_keys:
                assert key in table.column_names
        for vk in video_keys:
            video_file = root / info["video_path"].format(video_key=vk, chunk_index=row[f"videos/{vk}/chunk_index"], file_index=row[f"videos/{vk}/file_index"])
            with av.open(str(video_file)) as container:
                stream = container.streams.video[0]
                assert stream.codec_context.name == video_ft["info"]["video.codec"]
                decoded = [(float(f.time), f.to_ndarray(format="rgb24")) for f in container.decode(stream)]
            # LeRobot locates frame t at from_timestamp + timestamp within a tolerance of 1e-4 s.
            want_ts = row[f"videos/{vk}/from_timestamp"] + np.array(frames["timestamp"], np.float64)
            np.testing.assert_allclose([t for t, _ in decoded], want_ts, atol=1e-4)
            assert math.isclose(row[f"videos/{vk}/to_timestamp"], row["length"] / info["fps"])
            np.testing.assert_array_equal(np.stack([img for _, img in decoded]), want[C.KEY_IMAGE])
    stats = json.loads((root / "meta/stats.json").read_text())
    assert {"min", "max", "mean", "std", "count"} <= set(stats[C.KEY_ACTION])


# ----------------------------------------------------------------------------- sequence sampling


def test_sample_sequences_stay_inside_episodes():
    episodes = [synthetic_episode(i, n) for i, n in enumerate([3, 40, 10, 8])]
    for i, ep in enumerate(episodes):
        T = len(ep[C.KEY_REWARD])
        ep[C.KEY_EPISODE_INDEX] = np.full(T, i)
        ep[C.KEY_FRAME_INDEX] = np.arange(T)
    B, T = 256, 10
    batch = sample_sequences(episodes, B, T, np.random.default_rng(0))
    assert batch[C.KEY_IMAGE].shape == (B, T, 64, 64, 3) and batch[C.KEY_ACTION].shape == (B, T, 3)
    assert batch[C.KEY_IS_FIRST].shape == (B, T) and batch[C.KEY_IS_FIRST].dtype == np.bool_
    ep_idx, frame_idx = batch[C.KEY_EPISODE_INDEX], batch[C.KEY_FRAME_INDEX]
    assert (ep_idx == ep_idx[:, :1]).all(), "a sequence never crosses episodes"
    assert (np.diff(frame_idx, axis=1) == 1).all()
    assert set(np.unique(ep_idx)) == {1, 2}, "episodes shorter than T (4 and 9 frames) are skipped"
    np.testing.assert_array_equal(batch[C.KEY_IS_FIRST], frame_idx == 0)
    for b in range(B):  # every value comes from the right frame
        np.testing.assert_array_equal(batch[C.KEY_STATE][b], episodes[ep_idx[b, 0]][C.KEY_STATE][frame_idx[b]])
    share_long = np.mean(ep_idx[:, 0] == 1)  # 32 of 34 windows are in the 41-frame episode
    assert 0.9 < share_long <= 1.0
    again = sample_sequences(episodes, B, T, np.random.default_rng(0), keys=[C.KEY_FRAME_INDEX])
    np.testing.assert_array_equal(again[C.KEY_FRAME_INDEX], frame_idx)
    with pytest.raises(ValueError, match="no episode has at least 42 frames"):
        sample_sequences(episodes, 4, 42, np.random.default_rng(0))


def test_sample_sequences_from_a_dataset(small_dataset):
    ds = EpisodeDataset.open(small_dataset)
    batch = sample_sequences(list(ds.iter_episodes()), 8, 11, np.random.default_rng(1))
    assert batch[C.KEY_IS_FIRST][:, 0].all() and not batch[C.KEY_IS_FIRST][:, 1:].any()  # 11-frame episodes: whole episodes
    assert batch[C.KEY_IS_LAST][:, -1].all()
