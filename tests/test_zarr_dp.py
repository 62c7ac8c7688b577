"""Episode, resample_episode and the Diffusion Policy zarr writer.

References are written here in plain numpy/scipy: the rot6d layout (first two columns of R),
linear interpolation, constant-axis slerp in closed form, a zero-order hold by explicit search,
and cumulative episode ends.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.io.actions import poses_from_actions
from fte.io.episode import Episode, resample_episode
from fte.io.zarr_dp import DPZarrWriter, write_dp_zarr

H, W = 12, 16


def make_episode(n: int, seed: int, cameras=("front", "wrist"), joints: bool = True, **kw) -> Episode:
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 10.0
    pos = np.stack([0.4 + 0.1 * np.sin(t + seed), 0.05 * np.cos(2 * t), 0.2 + 0.02 * t], 1)
    rv = np.stack([np.pi - 0.3 * np.sin(0.5 * t + seed), 0.2 * np.sin(0.8 * t), 0.4 * np.cos(0.6 * t)], 1)
    quat = Rotation.from_rotvec(rv).as_quat()
    grip = (t > t[n // 2]).astype(float)
    imgs = {c: rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8) for c in cameras}
    jq = rng.normal(size=(n, 7)) if joints else None
    names = tuple(f"arm_j{j}" for j in range(7)) if joints else ()
    return Episode(t, pos, quat, grip, joints=jq, joint_names=names, images=imgs, task="pick", **kw)


def ref_state(ep: Episode) -> np.ndarray:
    m = Rotation.from_quat(ep.eef_quat_xyzw).as_matrix()
    return np.concatenate([ep.eef_pos, m[:, :, 0], m[:, :, 1], ep.gripper[:, None]], axis=1)


# ------------------------------------------------------------------------------------------
# Episode / resample_episode


def test_episode_defaults_and_state():
    ep = make_episode(9, 0)
    assert ep.actions.shape == (9, 10) and ep.actions.dtype == np.float32
    assert ep.lowdim_ee_states.dtype == np.float32
    np.testing.assert_allclose(ep.lowdim_ee_states, ref_state(ep), atol=1e-6)
    assert ep.n == len(ep) == 9 and ep.camera_names == ("front", "wrist")
    # action gripper is the next sample's gripper; last step repeats the last value
    np.testing.assert_array_equal(ep.actions[:-1, 9], ep.gripper[1:])
    assert ep.actions[-1, 9] == ep.gripper[-1]


def test_episode_rejects_bad_input():
    ep = make_episode(5, 0)
    with pytest.raises(FteError, match="eef_pos"):
        Episode(ep.t, ep.eef_pos[:4], ep.eef_quat_xyzw, ep.gripper)
    with pytest.raises(FteError, match="strictly increasing"):
        Episode(ep.t[::-1], ep.eef_pos, ep.eef_quat_xyzw, ep.gripper)
    with pytest.raises(FteError, match="images"):
        Episode(ep.t, ep.eef_pos, ep.eef_quat_xyzw, ep.gripper, images={"a": np.zeros((5, 4, 4, 3))})


def test_resample_episode_reference():
    # 100 Hz source, constant rotation axis so slerp is linear in the angle
    t = np.arange(0, 2.047, 0.01)
    pos = np.stack([np.sin(t), t**2, np.cos(3 * t)], 1)
    ang = 0.8 * t
    axis = np.array([1.0, 2.0, 2.0]) / 3.0
    quat = Rotation.from_rotvec(ang[:, None] * axis).as_quat()
    grip = np.where(t >= 1.0, 1.0, 0.0) + np.where(t >= 1.5, 0.5, 0.0)
    joints = np.stack([t, -t], 1)
    tn, pn, qn, gn, jn = resample_episode(t, pos, quat, grip, rate_hz=10, joints=joints)

    expect_t = np.arange(21) / 10.0
    expect_t = np.append(expect_t, t[-1])  # remainder 0.04 s > a quarter period: appended
    assert tn[0] == t[0] and tn[-1] == t[-1]
    np.testing.assert_allclose(tn, expect_t, atol=1e-12)
    for k in range(3):
        np.testing.assert_allclose(pn[:, k], np.interp(tn, t, pos[:, k]), atol=1e-12)
    np.testing.assert_allclose(jn, np.stack([np.interp(tn, t, joints[:, 0]), np.interp(tn, t, joints[:, 1])], 1),
                               atol=1e-12)
    ref_q = Rotation.from_rotvec(np.interp(tn, t, ang)[:, None] * axis).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(qn * ref_q, axis=1)), 1.0, atol=1e-12)
    assert np.all(np.sum(qn[1:] * qn[:-1], axis=1) > 0) and np.dot(qn[0], quat[0]) > 0
    # zero-order hold: last source sample at or before each new time
    ref_g = np.array([grip[max(i for i in range(len(t)) if t[i] <= x + 1e-9)] for x in tn])
    np.testing.assert_array_equal(gn, ref_g)
    assert set(np.unique(gn)) <= set(np.unique(grip))
    # a trailing gripper joint (an affine function of the gripper) is held with it, never blended:
    # the joint states agree with the gripper value the frames are drawn at
    ts = np.array([0.0, 0.05, 0.13, 0.2, 0.26, 0.3])  # the gripper closes between two new times
    gs = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    fj = np.stack([ts, 0.2 - 1.3 * gs], 1)
    args = (ts, np.zeros((6, 3)), np.tile([0, 0, 0, 1.0], (6, 1)), gs)
    tb, _, _, gb, jb = resample_episode(*args, rate_hz=10, joints=fj, hold_joints=1)
    np.testing.assert_allclose(tb, [0.0, 0.1, 0.2, 0.3], atol=1e-12)
    np.testing.assert_array_equal(gb, [0.0, 0.0, 1.0, 1.0])
    np.testing.assert_array_equal(jb[:, 1], 0.2 - 1.3 * gb)
    np.testing.assert_allclose(jb[:, 0], tb, atol=1e-12)  # the arm's joints still interpolated
    _, _, _, _, jl = resample_episode(*args, rate_hz=10, joints=fj)  # linear: a blend at 0.1 s
    assert jl[1, 1] == pytest.approx(0.2 - 1.3 * 0.625)
    with pytest.raises(FteError, match="hold_joints"):
        resample_episode(*args, rate_hz=10, joints=fj, hold_joints=3)


def test_resample_short_remainder_lands_on_last_sample():
    t = np.array([0.0, 0.5, 1.01])
    tn, *_ = resample_episode(t, np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)), np.zeros(3), rate_hz=10)
    np.testing.assert_allclose(tn, np.append(np.arange(10) / 10, 1.01))
    with pytest.raises(FteError, match="rate_hz"):
        resample_episode(t, np.zeros((3, 3)), np.tile([0, 0, 0, 1.0], (3, 1)), np.zeros(3), rate_hz=0)


# ------------------------------------------------------------------------------------------
# DPZarrWriter


def _zjson(path):
    with open(path) as f:
        return json.load(f)


@pytest.mark.parametrize("chunk_frames", [None, 8])
def test_dp_zarr_layout_and_content(tmp_path, chunk_frames):
    eps = [make_episode(n, s) for s, n in enumerate([20, 17, 23])]
    out = tmp_path / "demos.zarr"
    with DPZarrWriter(out, cameras=["front", "wrist"], has_joints=True, chunk_frames=chunk_frames) as w:
        for ep in eps:
            w.add_episode(ep)
        assert not out.exists()  # only at close
    assert sorted(os.listdir(tmp_path)) == ["demos.zarr"]

    # zarr format v2 on disk
    assert _zjson(out / ".zgroup")["zarr_format"] == 2
    assert _zjson(out / "data" / ".zgroup")["zarr_format"] == 2
    za = _zjson(out / "data" / "action" / ".zarray")
    assert za["zarr_format"] == 2 and za["compressor"]["id"] == "blosc" and za["dtype"] == "<f4"
    ze = _zjson(out / "meta" / "episode_ends" / ".zarray")
    assert ze["compressor"] is None and ze["dtype"] == "<i8"
    # one dataset key per camera, default images_<i>: data/rgb_images_0 is the first camera
    assert _zjson(out / "data" / "rgb_images_0" / ".zarray")["chunks"] == [1, H, W, 3]

    root = zarr.open(str(out), mode="r")
    n = sum(ep.n for ep in eps)
    ends = root["meta/episode_ends"][:]
    assert ends.dtype == np.int64
    np.testing.assert_array_equal(ends, np.cumsum([ep.n for ep in eps]))
    assert set(root["data"].array_keys()) == {"action", "lowdim_ee_states", "lowdim_joint_states", "rgb_images_0",
                                              "rgb_images_1"}
    for key, shape, dtype in [("action", (n, 10), np.float32), ("lowdim_ee_states", (n, 10), np.float32),
                              ("lowdim_joint_states", (n, 7), np.float32), ("rgb_images_0", (n, H, W, 3), np.uint8)]:
        assert root["data"][key].shape == shape and root["data"][key].dtype == dtype
    if chunk_frames:
        assert root["data/action"].chunks == (chunk_frames, 10)

    act = root["data/action"][:]
    state = root["data/lowdim_ee_states"][:]
    joints = root["data/lowdim_joint_states"][:]
    starts = np.concatenate([[0], ends[:-1]])
    for ep, a, b in zip(eps, starts, ends):
        np.testing.assert_array_equal(root["data/rgb_images_0"][a:b], ep.images["front"])
        np.testing.assert_array_equal(root["data/rgb_images_1"][a:b], ep.images["wrist"])
        np.testing.assert_allclose(state[a:b], ref_state(ep), atol=1e-6)
        np.testing.assert_allclose(joints[a:b], ep.joints, atol=1e-6)
        np.testing.assert_array_equal(act[a:b], ep.actions)
        # actions integrate back to the stored poses
        s = state[a:b].astype(np.float64)
        m0 = np.stack([s[0, 3:6], s[0, 6:9], np.cross(s[0, 3:6], s[0, 6:9])], axis=1)
        p, q = poses_from_actions(s[0, :3], Rotation.from_matrix(m0).as_quat(), act[a:b])
        np.testing.assert_allclose(p, s[:, :3], atol=1e-5)
        m = Rotation.from_quat(q).as_matrix()
        np.testing.assert_allclose(np.concatenate([m[:, :, 0], m[:, :, 1]], 1), s[:, 3:9], atol=1e-5)
        np.testing.assert_array_equal(act[a:b][:-1, 9], s[1:, 9])
    # names and layouts in the metadata
    fte = root.attrs["fte"]
    assert fte["cameras"] == ["front", "wrist"] and fte["camera_keys"] == ["images_0", "images_1"]
    assert fte["rgb_keys"] == {"front": "rgb_images_0", "wrist": "rgb_images_1"}
    assert fte["rot6d"] == "columns" and fte["action"] == "delta"
    assert fte["joint_states"] == "data/lowdim_joint_states" and fte["joint_names"] == [f"arm_j{j}" for j in range(7)]
    assert root["data/lowdim_joint_states"].attrs["names"] == [f"arm_j{j}" for j in range(7)]
    assert dict(root["data/rgb_images_1"].attrs) == {"camera": "wrist", "key": "images_1", "channel_order": "rgb"}
    assert root["data/lowdim_ee_states"].attrs["names"][3:9] == ["eef_R00", "eef_R10", "eef_R20", "eef_R01", "eef_R11",
                                                                 "eef_R21"]


def test_dp_zarr_without_joints_or_cameras(tmp_path):
    eps = [make_episode(6, s, cameras=(), joints=False) for s in range(2)]
    out = tmp_path / "lowdim.zarr"
    assert write_dp_zarr(out, eps) == 12
    root = zarr.open(str(out), mode="r")
    assert set(root["data"].array_keys()) == {"action", "lowdim_ee_states"}
    np.testing.assert_array_equal(root["meta/episode_ends"][:], [6, 12])
    # no joints: said so, and no array of zeros
    assert root.attrs["fte"]["joint_states"] == "absent" and root.attrs["fte"]["joint_names"] == []


def test_dp_zarr_checks_episodes(tmp_path):
    out = tmp_path / "x.zarr"
    with pytest.raises(FteError, match="wrist"):
        with DPZarrWriter(out, cameras=["wrist"]) as w:
            w.add_episode(make_episode(5, 0, cameras=("front",)))
    with pytest.raises(FteError, match="joints"):
        with DPZarrWriter(out, has_joints=True) as w:
            w.add_episode(make_episode(5, 0, joints=False))
    with pytest.raises(FteError, match="joints"):  # the first episode had none: later ones may not either
        with DPZarrWriter(out) as w:
            w.add_episode(make_episode(5, 0, cameras=(), joints=False))
            w.add_episode(make_episode(5, 1, cameras=()))
    with pytest.raises(FteError, match="rot6d"):
        with DPZarrWriter(out) as w:
            w.add_episode(make_episode(5, 0, cameras=()))
            w.add_episode(make_episode(5, 1, cameras=(), rot6d="rows"))
    with pytest.raises(FteError, match="camera_keys"):
        DPZarrWriter(out, cameras=["a", "b"], camera_keys=["k", "k"])
    with pytest.raises(FteError, match="no episodes"):
        with DPZarrWriter(out):
            pass
    assert os.listdir(tmp_path) == []


def test_dp_zarr_failure_leaves_nothing_and_keeps_old(tmp_path):
    out = tmp_path / "demos.zarr"
    with pytest.raises(RuntimeError):
        with DPZarrWriter(out, cameras=["front"], has_joints=True) as w:
            w.add_episode(make_episode(10, 0))
            raise RuntimeError("crash mid-write")
    assert os.listdir(tmp_path) == []
    write_dp_zarr(out, [make_episode(4, 1)])
    with pytest.raises(RuntimeError):
        with DPZarrWriter(out, cameras=["front"]) as w:
            w.add_episode(make_episode(10, 0))
            raise RuntimeError("crash")
    assert sorted(os.listdir(tmp_path)) == ["demos.zarr"]
    np.testing.assert_array_equal(zarr.open(str(out), mode="r")["meta/episode_ends"][:], [4])


def test_dp_zarr_zip(tmp_path):
    eps = [make_episode(7, s) for s in range(2)]
    out = tmp_path / "demos.zarr.zip"
    write_dp_zarr(out, eps, cameras=["front"])
    assert sorted(os.listdir(tmp_path)) == ["demos.zarr.zip"]
    store = zarr.storage.ZipStore(str(out), mode="r")
    root = zarr.open_group(store, mode="r")
    np.testing.assert_array_equal(root["meta/episode_ends"][:], [7, 14])
    np.testing.assert_array_equal(root["data/rgb_images_0"][7:14], eps[1].images["front"])
    store.close()


@pytest.mark.parametrize("codec", ["blosc", "jpegxl"])
def test_image_chunks_written_directly_are_zarrs_own_and_read_back(tmp_path, codec):
    # The writer encodes image chunks itself (no zarr call per frame); the files must be the ones
    # zarr writes for the same array (bytes), including no file for a frame equal to the fill
    # value, and FrameReader must give zarr's rows back.
    from fte.io.image_codecs import image_compressor
    from fte.io.zarr_dp import FrameReader

    if codec == "jpegxl":
        pytest.importorskip("imagecodecs")
    comp = image_compressor(codec)
    ep = make_episode(7, 3, cameras=("front",))
    frames = ep.images["front"].copy()
    frames[2] = 0  # the fill value: zarr stores no chunk
    frames[4] = np.arange(H * W * 3).reshape(H, W, 3) % 7  # compresses well
    ep = Episode(ep.t, ep.eef_pos, ep.eef_quat_xyzw, ep.gripper, joints=ep.joints, joint_names=ep.joint_names,
                 images={"front": frames}, task="pick")
    with DPZarrWriter(tmp_path / "ours.zarr", cameras=("front",), image_compressor=comp) as w:
        w.add_episode(ep)
    ref = zarr.open_group(str(tmp_path / "ref.zarr"), mode="w", zarr_format=2).create_array(
        "x", shape=frames.shape, chunks=(1, H, W, 3), dtype=np.uint8, compressors=comp, fill_value=0)
    ref[:] = frames
    ours = tmp_path / "ours.zarr" / "data" / "rgb_images_0"
    names = sorted(p.name for p in ours.iterdir() if not p.name.startswith("."))
    assert names == sorted(p.name for p in (tmp_path / "ref.zarr" / "x").iterdir() if not p.name.startswith("."))
    assert "2.0.0.0" not in names and len(names) == 6
    for n in names:
        assert (ours / n).read_bytes() == (tmp_path / "ref.zarr" / "x" / n).read_bytes(), n
    z = zarr.open_group(str(tmp_path / "ours.zarr"), mode="r")
    via_zarr = z["data"]["rgb_images_0"][:]
    if codec == "blosc":
        np.testing.assert_array_equal(via_zarr, frames)
    r = FrameReader(tmp_path / "ours.zarr")
    np.testing.assert_array_equal(r.read("rgb_images_0", 0, 7), via_zarr)
    np.testing.assert_array_equal(r.read("rgb_images_0", 2, 5), via_zarr[2:5])
    with pytest.raises(FteError):
        r.read("rgb_images_0", 5, 9)
