"""The LeRobot v3.0 writer, read back with pyarrow and PyAV only.

References are computed here with plain numpy on the episodes that went in: concatenated
columns, frame_index / fps timestamps, cumulative indices, per-channel pixel stats, and
lerobot's aggregation rule (count-weighted means, parallel variance, count-weighted quantiles).

Video error bound: on these smooth, luma-dominated 48x64 frames, libx264 at crf 18 in yuv420p
decodes with a mean absolute error of about 1.3 (of 255) per frame, most of it chroma
subsampling; the test allows 3.
"""

from __future__ import annotations

import json
import os

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.io.episode import Episode
from fte.io.lerobot import (
    CODEBASE_VERSION,
    LeRobotWriter,
    available_codecs,
    write_lerobot,
)

H, W, FPS = 48, 64, 10
QS = (0.01, 0.10, 0.50, 0.90, 0.99)
QK = ("q01", "q10", "q50", "q90", "q99")


def smooth_frames(n: int, seed: int) -> np.ndarray:
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    i = np.arange(n, dtype=float)[:, None, None]
    base = 60 * np.sin(2 * np.pi * (xx / W * 0.7 + 0.04 * i + 0.1 * seed)) * np.cos(np.pi * (yy / H - 0.5) * 0.8)
    img = 120 + base[..., None] * np.array([1.0, 0.85, 0.7]) + np.array([0.0, 15.0, 30.0])
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def make_episode(n: int, seed: int, cameras=("front",), task="pick the cube", joints=False) -> Episode:
    t = np.arange(n) / FPS
    pos = np.stack([0.4 + 0.1 * np.sin(t + seed), 0.05 * np.cos(2 * t), 0.2 + 0.02 * t], 1)
    rv = np.stack([np.pi - 0.3 * np.sin(0.5 * t), 0.2 * np.sin(0.8 * t + seed), 0.4 * np.cos(0.6 * t)], 1)
    grip = (t > t[n // 2]).astype(float)
    imgs = {c: smooth_frames(n, seed + 3 * k) for k, c in enumerate(cameras)}
    jq = np.random.default_rng(seed).normal(size=(n, 7)) if joints else None
    return Episode(t, pos, Rotation.from_rotvec(rv).as_quat(), grip, images=imgs, task=task, joints=jq)


def ref_state(ep: Episode) -> np.ndarray:
    m = Rotation.from_quat(ep.eef_quat_xyzw).as_matrix()
    return np.concatenate([ep.eef_pos, m[:, :, 0], m[:, :, 1], ep.gripper[:, None]], axis=1)


def col(table, name) -> np.ndarray:
    return np.asarray(table.column(name).to_pylist())


def decode(path) -> tuple[list[float], np.ndarray]:
    with av.open(str(path)) as f:
        frames = [(fr.time, fr.to_ndarray(format="rgb24")) for fr in f.decode(video=0)]
    return [t for t, _ in frames], np.stack([im for _, im in frames])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lerobot")
    eps = [
        make_episode(20, 0, cameras=("front", "wrist")),
        make_episode(17, 1, cameras=("front", "wrist"), task="place it"),
        make_episode(23, 2, cameras=("front", "wrist")),
    ]
    root = tmp / "ds"
    with LeRobotWriter(root, fps=FPS, cameras=["front", "wrist"], robot_type="spot") as w:
        for ep in eps:
            w.add_episode(ep)
        assert not root.exists()
    return root, eps


def test_layout_and_info(dataset):
    root, eps = dataset
    assert sorted(os.listdir(root.parent)) == ["ds"]
    for rel in ["meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet",
                "data/chunk-000/file-000.parquet", "videos/observation.images.front/chunk-000/file-000.mp4",
                "videos/observation.images.wrist/chunk-000/file-000.mp4"]:
        assert (root / rel).is_file(), rel
    info = json.loads((root / "meta/info.json").read_text())
    assert info["codebase_version"] == CODEBASE_VERSION == "v3.0"
    for k in ["robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size", "data_files_size_in_mb",
              "video_files_size_in_mb", "fps", "splits", "data_path", "video_path", "features"]:
        assert k in info, k
    assert info["fps"] == FPS and info["robot_type"] == "spot"
    assert info["total_episodes"] == 3 and info["total_frames"] == 60 and info["total_tasks"] == 2
    assert info["splits"] == {"train": "0:3"}
    assert info["data_path"].format(chunk_index=0, file_index=0) == "data/chunk-000/file-000.parquet"
    assert info["video_path"].format(video_key="k", chunk_index=1, file_index=2) == "videos/k/chunk-001/file-002.mp4"
    f = info["features"]
    assert list(f) == ["observation.state", "action", "observation.images.front", "observation.images.wrist",
                       "timestamp", "frame_index", "episode_index", "index", "task_index"]
    assert f["observation.state"]["shape"] == [10] and len(f["observation.state"]["names"]) == 10
    assert f["action"] == {"dtype": "float32", "shape": [10], "names": f["action"]["names"]}
    for k in ["timestamp", "frame_index", "episode_index", "index", "task_index"]:
        assert f[k]["shape"] == [1] and f[k]["dtype"] == ("float32" if k == "timestamp" else "int64")
    v = f["observation.images.front"]
    assert v["dtype"] == "video" and v["shape"] == [H, W, 3] and v["names"] == ["height", "width", "channels"]
    assert v["info"]["video.codec"] == "h264" and v["info"]["video.pix_fmt"] == "yuv420p"
    assert (v["info"]["video.height"], v["info"]["video.width"], v["info"]["video.fps"]) == (H, W, FPS)
    assert v["info"]["has_audio"] is False and v["info"]["video.channels"] == 3


def test_data_and_tasks(dataset):
    root, eps = dataset
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    assert data.column_names == ["observation.state", "action", "timestamp", "frame_index", "episode_index",
                                 "index", "task_index"]
    assert str(data.schema.field("observation.state").type) == "fixed_size_list<element: float>[10]"
    assert pq.ParquetFile(root / "data/chunk-000/file-000.parquet").metadata.num_row_groups == 3
    n = sum(ep.n for ep in eps)
    assert data.num_rows == n
    fi, ei = col(data, "frame_index"), col(data, "episode_index")
    np.testing.assert_array_equal(fi, np.concatenate([np.arange(ep.n) for ep in eps]))
    np.testing.assert_array_equal(ei, np.repeat(np.arange(3), [ep.n for ep in eps]))
    np.testing.assert_array_equal(col(data, "index"), np.arange(n))
    np.testing.assert_allclose(col(data, "timestamp"), fi / FPS, atol=1e-6)
    np.testing.assert_allclose(col(data, "observation.state"), np.concatenate([ref_state(e) for e in eps]), atol=1e-6)
    np.testing.assert_array_equal(col(data, "action"), np.concatenate([e.actions for e in eps]))

    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert tasks.column_names == ["task_index", "task"]  # a named index, as pd.Index(tasks, name="task")
    names = tasks.column("task").to_pylist()
    assert names == ["pick the cube", "place it"] and tasks.column("task_index").to_pylist() == [0, 1]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]
    ti = col(data, "task_index")
    assert [names[i] for i in ti[ei == 1]] == ["place it"] * eps[1].n
    assert set(ti[ei != 1]) == {0}


def test_episode_table(dataset):
    root, eps = dataset
    t = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    lengths = np.array([ep.n for ep in eps])
    ends = np.cumsum(lengths)
    np.testing.assert_array_equal(col(t, "episode_index"), [0, 1, 2])
    np.testing.assert_array_equal(col(t, "length"), lengths)
    np.testing.assert_array_equal(col(t, "dataset_from_index"), ends - lengths)
    np.testing.assert_array_equal(col(t, "dataset_to_index"), ends)
    assert t.column("tasks").to_pylist() == [["pick the cube"], ["place it"], ["pick the cube"]]
    for k in ["data/chunk_index", "data/file_index", "meta/episodes/chunk_index", "meta/episodes/file_index"]:
        np.testing.assert_array_equal(col(t, k), 0)
    for cam in ["front", "wrist"]:
        key = f"videos/observation.images.{cam}"
        np.testing.assert_allclose(col(t, f"{key}/from_timestamp"), (ends - lengths) / FPS)
        np.testing.assert_allclose(col(t, f"{key}/to_timestamp"), ends / FPS)
        np.testing.assert_array_equal(col(t, f"{key}/file_index"), 0)
    # per-episode stats columns against that episode's own data
    for i, ep in enumerate(eps):
        s = ref_state(ep)
        np.testing.assert_allclose(t.column("stats/observation.state/mean")[i].as_py(), s.mean(0), atol=1e-6)
        np.testing.assert_allclose(t.column("stats/observation.state/q50")[i].as_py(), np.median(s, 0), atol=1e-6)
        assert t.column("stats/action/count")[i].as_py() == [ep.n]
        np.testing.assert_allclose(t.column("stats/frame_index/max")[i].as_py(), [ep.n - 1])
        img = ep.images["front"].reshape(-1, 3) / 255.0
        got = np.asarray(t.column("stats/observation.images.front/mean")[i].as_py())
        assert got.shape == (3, 1, 1)
        np.testing.assert_allclose(got.ravel(), img.mean(0), atol=1e-12)
        np.testing.assert_allclose(np.asarray(t.column("stats/observation.images.front/q90")[i].as_py()).ravel(),
                                   np.quantile(img, 0.9, axis=0), atol=1e-12)


def test_videos_decode(dataset):
    root, eps = dataset
    ep_table = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    for k, cam in enumerate(["front", "wrist"]):
        times, frames = decode(root / f"videos/observation.images.{cam}/chunk-000/file-000.mp4")
        assert len(frames) == sum(ep.n for ep in eps)
        np.testing.assert_allclose(times, np.arange(len(frames)) / FPS, atol=1e-9)
        start = col(ep_table, f"videos/observation.images.{cam}/from_timestamp")
        for ep, t0 in zip(eps, start):
            # how lerobot seeks: from_timestamp + timestamp within the episode
            idx = np.rint((t0 + np.arange(ep.n) / FPS) * FPS).astype(int)
            err = np.abs(frames[idx].astype(int) - ep.images[cam].astype(int)).mean(axis=(1, 2, 3))
            assert err.max() < 3.0, err


def test_stats_json(dataset):
    root, eps = dataset
    stats = json.loads((root / "meta/stats.json").read_text())
    assert set(stats) == {"observation.state", "action", "observation.images.front", "observation.images.wrist",
                          "timestamp", "frame_index", "episode_index", "index", "task_index"}
    state = np.concatenate([ref_state(e) for e in eps])
    st = stats["observation.state"]
    assert set(st) == {"min", "max", "mean", "std", "count", *QK}
    np.testing.assert_allclose(st["mean"], state.mean(0), atol=1e-6)
    np.testing.assert_allclose(st["std"], state.std(0), atol=1e-6)
    np.testing.assert_allclose(st["min"], state.min(0), atol=1e-6)
    np.testing.assert_allclose(st["max"], state.max(0), atol=1e-6)
    assert st["count"] == [len(state)]
    # lerobot aggregates quantiles as the count-weighted mean of per-episode quantiles
    lens = np.array([e.n for e in eps], dtype=float)
    ref_q50 = sum(c * np.quantile(ref_state(e), 0.5, axis=0) for c, e in zip(lens, eps)) / lens.sum()
    np.testing.assert_allclose(st["q50"], ref_q50, atol=1e-6)
    idx = np.arange(len(state), dtype=float)
    np.testing.assert_allclose(stats["index"]["mean"], [idx.mean()])
    np.testing.assert_allclose(stats["index"]["std"], [idx.std()])
    assert stats["episode_index"]["max"] == [2.0]
    img = np.concatenate([e.images["wrist"] for e in eps]).reshape(-1, 3) / 255.0
    si = stats["observation.images.wrist"]
    assert np.asarray(si["mean"]).shape == (3, 1, 1)
    np.testing.assert_allclose(np.asarray(si["mean"]).ravel(), img.mean(0), atol=1e-9)
    np.testing.assert_allclose(np.asarray(si["std"]).ravel(), img.std(0), atol=1e-9)
    np.testing.assert_allclose(np.asarray(si["min"]).ravel(), img.min(0))
    np.testing.assert_allclose(np.asarray(si["max"]).ravel(), img.max(0))
    assert si["count"] == [len(state)]


def test_rollover_to_new_files(tmp_path):
    eps = [make_episode(n, s, joints=True) for s, n in enumerate([8, 6, 10])]
    root = tmp_path / "ds"
    with LeRobotWriter(root, cameras=["front"], default_task="t", video_files_size_in_mb=1e-6,
                       data_files_size_in_mb=1e-6, joint_names=[f"j{i}" for i in range(7)]) as w:
        for ep in eps:
            w.add_episode(ep)
    t = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet")
    np.testing.assert_array_equal(col(t, "data/file_index"), [0, 1, 2])
    np.testing.assert_array_equal(col(t, "videos/observation.images.front/file_index"), [0, 1, 2])
    np.testing.assert_allclose(col(t, "videos/observation.images.front/from_timestamp"), 0.0)
    np.testing.assert_allclose(col(t, "videos/observation.images.front/to_timestamp"), [0.8, 0.6, 1.0])
    for i, ep in enumerate(eps):
        times, frames = decode(root / f"videos/observation.images.front/chunk-000/file-{i:03d}.mp4")
        assert len(frames) == ep.n
        d = pq.read_table(root / f"data/chunk-000/file-{i:03d}.parquet")
        np.testing.assert_allclose(col(d, "observation.state.joint_position"), ep.joints, atol=1e-6)
        np.testing.assert_array_equal(col(d, "index"), np.arange(ep.n) + sum(e.n for e in eps[:i]))
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"]["observation.state.joint_position"]["names"] == [f"j{i}" for i in range(7)]
    fte = json.loads((root / "meta/fte.json").read_text())
    assert fte["joint_states"] == "observation.state.joint_position" and fte["joint_names"] == [f"j{i}" for i in range(7)]


@pytest.mark.skipif(available_codecs()["av1"] is None, reason="no AV1 encoder in this PyAV build")
def test_av1(tmp_path):
    eps = [make_episode(12, s) for s in range(2)]
    root = tmp_path / "ds"
    write_lerobot(root, eps, codec="av1")
    info = json.loads((root / "meta/info.json").read_text())
    assert info["features"]["observation.images.front"]["info"]["video.codec"] == "av1"
    times, frames = decode(root / "videos/observation.images.front/chunk-000/file-000.mp4")
    assert len(frames) == 24
    err = np.abs(frames[12:].astype(int) - eps[1].images["front"].astype(int)).mean()
    assert err < 3.0


def test_checks_and_failure_leave_nothing(tmp_path):
    root = tmp_path / "ds"
    with pytest.raises(FteError, match="fps"):
        with LeRobotWriter(root, fps=20, cameras=["front"]) as w:
            w.add_episode(make_episode(6, 0))  # sampled at 10 Hz
    with pytest.raises(FteError, match="task"):
        with LeRobotWriter(root, cameras=["front"]) as w:
            w.add_episode(make_episode(6, 0, task=""))
    with pytest.raises(FteError, match="wrist"):
        with LeRobotWriter(root, cameras=["wrist"]) as w:
            w.add_episode(make_episode(6, 0))
    with pytest.raises(FteError, match="codec"):
        LeRobotWriter(root, codec="mjpeg-nope")
    assert os.listdir(tmp_path) == []
    # a crash mid-write leaves nothing, and an existing dataset stays as it was
    write_lerobot(root, [make_episode(5, 0)])
    with pytest.raises(RuntimeError):
        with LeRobotWriter(root, cameras=["front"]) as w:
            w.add_episode(make_episode(8, 1))
            raise RuntimeError("crash")
    assert sorted(os.listdir(tmp_path)) == ["ds"]
    assert json.loads((root / "meta/info.json").read_text())["total_frames"] == 5
