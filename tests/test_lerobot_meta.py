"""LeRobot metadata files against lerobot 0.6.1's own writer, key for key and type for type.

The reference is ``tests/data/lerobot_v30_metadata.json``, derived by hand from lerobot 0.6.1's
source (``pip download --no-deps lerobot==0.6.1``): ``src/lerobot/datasets/utils.py``
(``DatasetInfo``), ``feature_utils.py`` (``create_empty_dataset_info``), ``video_utils.py``
(``get_video_info``), ``configs/video.py`` (``VideoEncoderConfig``), ``dataset_metadata.py``
(``save_episode``, ``save_episode_tasks``, ``_flush_metadata_buffer``), ``dataset_writer.py``
(``_save_episode_data``, ``_save_episode_video``) and ``compute_stats.py``; each block of the
fixture names the functions it was read from. The test reads our files with pyarrow / json only.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from fte.io.episode import Episode
from fte.io.lerobot import LeRobotWriter

REF = json.loads((Path(__file__).parent / "data" / "lerobot_v30_metadata.json").read_text())
H, W, FPS = 32, 48, 10
_JSON = {"str": str, "int": int, "float": float, "bool": bool, "dict": dict, "list": list, "null": type(None)}


def json_type_ok(value, spec: str) -> bool:
    return any(type(value) is _JSON[t] for t in spec.split("|"))  # exact: a bool is not an int


def arrow_type(t: pa.DataType) -> str:
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        return f"list<{arrow_type(t.value_type)}>"
    return str(t)


def episode(n: int, seed: int, task: str, joints: bool) -> Episode:
    t = np.arange(n) / FPS
    pos = np.stack([0.4 + 0.1 * np.sin(t + seed), 0.05 * np.cos(t), 0.2 + 0.01 * t], 1)
    quat = Rotation.from_rotvec(np.stack([0.1 * t, 0.2 * np.sin(t), np.full(n, np.pi / 2)], 1)).as_quat()
    rng = np.random.default_rng(seed)
    imgs = {c: rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8) for c in ("front", "wrist")}
    jq = rng.normal(size=(n, 7)) if joints else None
    names = tuple(f"q{j}" for j in range(7)) if joints else ()
    return Episode(t, pos, quat, (t > 0.3).astype(float), joints=jq, joint_names=names, images=imgs, task=task)


@pytest.fixture(scope="module", params=[False, True], ids=["no-joints", "joints"])
def dataset(request, tmp_path_factory):
    root = tmp_path_factory.mktemp("lrmeta") / "ds"
    eps = [episode(8, 0, "pick", request.param), episode(6, 1, "place", request.param)]
    with LeRobotWriter(root, fps=FPS, cameras=["front", "wrist"], camera_keys=["images_0", "images_2"]) as w:
        for ep in eps:
            w.add_episode(ep)
    return root, request.param


def test_info_json_matches_lerobot(dataset):
    root, joints = dataset
    info = json.loads((root / "meta/info.json").read_text())
    ref = REF["info_json"]
    assert set(info) - set(ref["optional_keys"]) == set(ref["keys"])
    for k, spec in ref["keys"].items():
        assert json_type_ok(info[k], spec), (k, info[k], spec)
    for k, v in ref["defaults"].items():
        assert info[k] == v, k
    assert info["splits"] == {"train": "0:2"} and info["total_tasks"] == 2

    fr = REF["feature"]
    feats = info["features"]
    for k, v in fr["default_features"].items():
        assert feats[k] == v, k
    video = [k for k, f in feats.items() if f["dtype"] == "video"]
    assert video == ["observation.images.front", "observation.images.wrist"]
    for k, f in feats.items():
        spec = fr["video_keys"] if k in video else fr["keys"]
        assert set(f) == set(spec), k
        for kk, s in spec.items():
            assert json_type_ok(f[kk], s), (k, kk, f[kk])
        assert all(type(x) is int for x in f["shape"])
    vi = REF["video_info"]["keys"]
    for k in video:
        assert feats[k]["names"] == fr["video_names"]
        info_v = feats[k]["info"]
        assert set(info_v) == set(vi), sorted(set(info_v) ^ set(vi))
        for kk, s in vi.items():
            assert json_type_ok(info_v[kk], s), (kk, info_v[kk], s)
        assert info_v["is_depth_map"] is False and info_v["video.g"] == 2 and info_v["video.crf"] == 18
    # the joint feature exists exactly when there are joints (never a column of zeros)
    assert ("observation.state.joint_position" in feats) == joints
    if joints:
        assert feats["observation.state.joint_position"]["names"] == [f"q{j}" for j in range(7)]


def test_episodes_parquet_matches_lerobot(dataset):
    root, _ = dataset
    info = json.loads((root / "meta/info.json").read_text())
    ref = REF["episodes_parquet"]
    schema = pq.read_schema(root / "meta/episodes/chunk-000/file-000.parquet")
    got = {f.name: arrow_type(f.type) for f in schema}
    want = dict(ref["columns"])
    video = [k for k, f in info["features"].items() if f["dtype"] == "video"]
    for vk in video:
        want.update({c.format(video_key=vk): t for c, t in ref["per_video_columns"].items()})
    for k, f in info["features"].items():
        img = f["dtype"] in ("video", "image")
        for s in ref["stats"]:
            kind = ("image" if img else "vector") + ("_count" if s == "count" else "")
            want[f"stats/{k}/{s}"] = ref["stat_types"][kind]
    assert set(got) == set(want), sorted(set(got) ^ set(want))
    for k, t in want.items():
        assert got[k] == t, (k, got[k], t)


def test_stats_and_tasks_match_lerobot(dataset):
    root, _ = dataset
    stats = json.loads((root / "meta/stats.json").read_text())
    info = json.loads((root / "meta/info.json").read_text())
    assert set(stats) == set(info["features"])
    for k, st in stats.items():
        assert set(st) == set(REF["stats_json"]["stats"]), k
    ref = REF["tasks_parquet"]
    tasks = pq.read_table(root / "meta/tasks.parquet")
    assert {f.name: arrow_type(f.type) for f in tasks.schema} == ref["columns"]
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ref["pandas_index_columns"]
    assert tasks.column("task").to_pylist() == ["pick", "place"]


def test_fte_record_names_cameras_keys_and_layouts(dataset):
    root, joints = dataset
    fte = json.loads((root / "meta/fte.json").read_text())
    assert fte["cameras"] == ["front", "wrist"] and fte["camera_keys"] == ["images_0", "images_2"]
    assert fte["video_keys"] == {"front": "observation.images.front", "wrist": "observation.images.wrist"}
    assert fte["rot6d"] == "columns" and fte["action"] == "delta"
    assert fte["joint_states"] == ("observation.state.joint_position" if joints else "absent")
