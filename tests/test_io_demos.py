"""Expert-demo readers (teleop HDF5, robomimic, NPZ, CSV), the teleop writer and the action vector.

Input files are built here directly with h5py / numpy / csv, independent of our writer, and the
action vector is checked against a closed-form reference written in this file.
"""

from __future__ import annotations

import csv
import json
import warnings

import h5py
import numpy as np
import pytest

from fte.demo import make_demo
from fte.errors import FteError
from fte.io.actions import actions_from_poses, poses_from_actions
from fte.io.csvfile import read_csv
from fte.io.loaders import load_demo, sniff_h5_format
from fte.io.npz import read_npz
from fte.io.robomimic import read_robomimic
from fte.io.teleop_h5 import (
    TeleopH5Writer,
    list_demo_keys,
    read_teleop_h5,
    write_teleop_h5,
)

JOINTS = [f"arm0.j{i}" for i in range(7)]


# ---------------------------------------------------------------------------------------------
# independent references and raw file builders


def quat_to_matrix(q):
    """Closed-form unit quaternion (xyzw) -> rotation matrix, (T, 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    x, y, z, w = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_mul(a, b):
    """Hamilton product of xyzw quaternions."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        -1,
    )


def trajectory(n=60, seed=0, rate=50.0):
    """A smooth random trajectory: t, pos, sign-continuous unit quat_xyzw, gripper with one close."""
    rng = np.random.default_rng(seed)
    t = 1.5 + np.arange(n) / rate
    pos = np.array([0.5, 0.0, 0.3]) + np.cumsum(rng.normal(0, 0.004, (n, 3)), axis=0)
    # Integrate small random body rotations with quaternion products (no scipy involved).
    q = np.empty((n, 4))
    q[0] = [0.0, 0.0, 0.0, 1.0]
    for k in range(1, n):
        w = rng.normal(0, 0.06, 3)
        ang = np.linalg.norm(w)
        dq = np.concatenate([np.sin(ang / 2) * w / ang, [np.cos(ang / 2)]])
        q[k] = quat_mul(q[k - 1], dq)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    g = (np.arange(n) >= n // 2).astype(np.float64)
    return t, pos, q, g


def write_raw_teleop(path, demos, *, joint_names=None, data_attrs=None, joint_dtype="str"):
    """A teleop HDF5 built with plain h5py. ``demos``: key -> dict of obs arrays (+ 'attrs')."""
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        for k, v in (data_attrs or {}).items():
            data.attrs[k] = v
        if joint_names is not None:
            if joint_dtype == "bytes":
                f.create_dataset("arm_joint_names", data=np.array([n.encode() for n in joint_names], dtype="S"))
            else:
                f.create_dataset("arm_joint_names", data=joint_names, dtype=h5py.string_dtype())
        for key, obs in demos.items():
            g = data.create_group(key)
            for k, v in obs.get("attrs", {}).items():
                g.attrs[k] = v
            o = g.create_group("obs")
            for k, v in obs.items():
                if k != "attrs":
                    o.create_dataset(k, data=v)


def teleop_obs(t, pos, q, g, **more):
    d = {
        "eef_pos": pos.astype(np.float32),
        "eef_quat": q.astype(np.float32),
        "gripper": g.reshape(-1, 1).astype(np.float32),
        "t": t.reshape(-1, 1),
    }
    d.update(more)
    return d


def write_raw_robomimic(path, demos, *, env_args=None):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        if env_args is not None:
            data.attrs["env_args"] = json.dumps(env_args)
        f.create_group("mask").create_dataset("train", data=np.array([b"demo_0"]))
        for key, obs in demos.items():
            g = data.create_group(key)
            if "actions" in obs:
                g.create_dataset("actions", data=obs["actions"])
            g.attrs["num_samples"] = len(obs["robot0_eef_pos"])
            o = g.create_group("obs")
            for k, v in obs.items():
                if k != "actions":
                    o.create_dataset(k, data=v)


def write_raw_csv(path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def assert_same_rotation(q1, q2, atol):
    d = np.abs(np.sum(q1 * q2, axis=-1))
    np.testing.assert_allclose(d, 1.0, atol=atol)


# ---------------------------------------------------------------------------------------------
# actions


def test_actions_match_closed_form_reference():
    t, pos, q, g = trajectory(40, seed=1)
    q_flipped = q.copy()
    q_flipped[::3] *= -1  # sign of the input quaternions must not matter
    a = actions_from_poses(pos, q_flipped, g)
    assert a.shape == (40, 10) and a.dtype == np.float32
    m = quat_to_matrix(q)
    rel = np.einsum("tji,tjk->tik", m[:-1], m[1:])  # R_t^T R_{t+1}
    ref = np.concatenate([pos[1:] - pos[:-1], rel[:, :, 0], rel[:, :, 1], g[1:, None]], axis=1)
    np.testing.assert_allclose(a[:-1], ref, atol=1e-6)
    np.testing.assert_allclose(a[-1], [0, 0, 0, 1, 0, 0, 0, 1, 0, g[-1]], atol=0)


def test_actions_integrate_back_to_poses():
    t, pos, q, g = trajectory(400, seed=2)
    a = actions_from_poses(pos, q, g.reshape(-1, 1))
    p2, q2 = poses_from_actions(pos[0], q[0], a)
    assert p2.shape == (400, 3) and q2.shape == (400, 4)
    np.testing.assert_allclose(p2, pos, atol=1e-5)
    np.testing.assert_allclose(q2, q, atol=1e-5)  # same sign too: q is sign-continuous from q[0]


def test_actions_single_sample_and_bad_shapes():
    a = actions_from_poses(np.zeros((1, 3)), np.array([[0, 0, 0, 1.0]]), np.array([0.7]))
    np.testing.assert_allclose(a, [[0, 0, 0, 1, 0, 0, 0, 1, 0, 0.7]], atol=1e-7)
    p, q = poses_from_actions(np.ones(3), [0, 0, 0, 1.0], a)
    np.testing.assert_allclose(p, [[1, 1, 1]])
    with pytest.raises(FteError, match="gripper"):
        actions_from_poses(np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), np.zeros(4))
    with pytest.raises(FteError, match="actions"):
        poses_from_actions(np.zeros(3), [0, 0, 0, 1.0], np.zeros((5, 9)))


# ---------------------------------------------------------------------------------------------
# teleop HDF5 reader on hand-built files


@pytest.mark.parametrize("joint_dtype", ["str", "bytes"])
def test_read_teleop_raw(tmp_path, joint_dtype):
    t, pos, q, g = trajectory(50)
    joints = np.random.default_rng(3).normal(size=(50, 7))
    flags = np.zeros(50, np.uint8)
    flags[[10, 11, 30]] = 1  # a held button (10, 11) counts once
    imgs = np.random.default_rng(4).integers(0, 255, (50, 6, 8, 3), dtype=np.uint8)
    path = tmp_path / "demo.h5"
    obs = teleop_obs(t, pos, q, g, arm_q=joints.astype(np.float32), marks=flags, images_0=imgs)
    write_raw_teleop(path, {"demo_0": obs}, joint_names=JOINTS, joint_dtype=joint_dtype)

    d = read_teleop_h5(path)
    assert d.source == f"{path}[demo_0]"
    assert d.n == 50
    np.testing.assert_allclose(d.t, t)
    np.testing.assert_allclose(d.pos, pos, atol=1e-6)
    assert_same_rotation(d.quat_xyzw, q, 1e-6)
    np.testing.assert_allclose(d.gripper, g)
    np.testing.assert_allclose(d.joints, joints, atol=1e-6)
    assert d.joint_names == tuple(JOINTS)
    assert d.marks == (10, 30)
    assert d.extras == {}  # images only when asked
    d2 = read_teleop_h5(path, load_images=True)
    np.testing.assert_array_equal(d2.extras["images_0"], imgs)


@pytest.mark.parametrize(
    "where, value, expected",
    [
        ("obs/marks", "flags", (12, 33)),
        ("obs/mark", np.array([33, 12]), (12, 33)),
        ("obs/marks", np.array([[12], [33]]), (12, 33)),
        ("attr", np.array([12, 33]), (12, 33)),
        ("attr", json.dumps([12, 33]), (12, 33)),
        ("attr", 12, (12,)),
    ],
)
def test_read_teleop_marks_variants(tmp_path, where, value, expected):
    t, pos, q, g = trajectory(45)
    if isinstance(value, str) and value == "flags":
        value = np.zeros(45, np.uint8)
        value[[12, 33]] = 1
    obs = teleop_obs(t, pos, q, g)
    if where == "attr":
        obs["attrs"] = {"segment_marks": value}
    else:
        obs[where.split("/")[1]] = value
    write_raw_teleop(tmp_path / "m.h5", {"demo_0": obs})
    assert read_teleop_h5(tmp_path / "m.h5").marks == expected


def test_read_teleop_time_fallbacks(tmp_path):
    t, pos, q, g = trajectory(30)
    obs = teleop_obs(t, pos, q, g)
    obs["timestamp"] = obs.pop("t")[:, 0]
    write_raw_teleop(tmp_path / "a.h5", {"demo_0": obs})
    np.testing.assert_allclose(read_teleop_h5(tmp_path / "a.h5").t, t)

    obs = teleop_obs(t, pos, q, g)
    del obs["t"]
    obs["attrs"] = {"rate_hz": 25.0}
    write_raw_teleop(tmp_path / "b.h5", {"demo_0": obs})
    np.testing.assert_allclose(read_teleop_h5(tmp_path / "b.h5").t, np.arange(30) / 25.0)

    obs = teleop_obs(t, pos, q, g)
    del obs["t"]
    write_raw_teleop(tmp_path / "c.h5", {"demo_0": obs})
    with pytest.raises(FteError, match=r"c\.h5\[demo_0\]: data/demo_0/obs/t: missing dataset"):
        read_teleop_h5(tmp_path / "c.h5")


def test_multi_demo_selection(tmp_path):
    path = tmp_path / "multi.h5"
    demos = {}
    for i in (10, 0, 2):
        t, pos, q, g = trajectory(20 + i, seed=i)
        demos[f"demo_{i}"] = teleop_obs(t, pos, q, g)
    write_raw_teleop(path, demos)
    assert list_demo_keys(path) == ["demo_0", "demo_2", "demo_10"]  # by the integer, not as text

    with pytest.warns(UserWarning, match=r"3 demos.*using 'demo_0'.*demo_2, demo_10"):
        d = read_teleop_h5(path)
    assert d.n == 20
    for key in ("demo_10", 10, "10"):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            d = load_demo(path, demo_key=key)
        assert d.n == 30 and d.source == f"{path}[demo_10]"
    with pytest.raises(FteError, match=r"multi\.h5: demo_key: no demo 'demo_7'; available: demo_0, demo_2, demo_10"):
        read_teleop_h5(path, demo_key="demo_7")
    with pytest.raises(FteError, match="available: demo_0, demo_2, demo_10"):
        load_demo(path, demo_key="demo_7")


def test_read_teleop_structural_errors(tmp_path):
    with h5py.File(tmp_path / "nodata.h5", "w") as f:
        f.create_dataset("x", data=np.zeros(3))
    with pytest.raises(FteError, match=r"nodata\.h5: data: missing group"):
        read_teleop_h5(tmp_path / "nodata.h5")
    with h5py.File(tmp_path / "noobs.h5", "w") as f:
        f.create_group("data/demo_0").create_dataset("actions", data=np.zeros((4, 10)))
    with pytest.raises(FteError, match=r"data/demo_0/obs: missing group"):
        read_teleop_h5(tmp_path / "noobs.h5")
    (tmp_path / "junk.h5").write_bytes(b"not hdf5 at all")
    with pytest.raises(FteError, match=r"junk\.h5: not a readable HDF5 file"):
        read_teleop_h5(tmp_path / "junk.h5")
    with pytest.raises(FteError, match="file not found"):
        read_teleop_h5(tmp_path / "absent.h5")


# ---------------------------------------------------------------------------------------------
# teleop HDF5 writer


def test_writer_schema_and_roundtrip(tmp_path):
    t, pos, q, g = trajectory(40, seed=5)
    t2, pos2, q2, g2 = trajectory(25, seed=6, rate=50.0)
    joints = np.random.default_rng(7).normal(size=(40, 7))
    imgs = np.random.default_rng(8).integers(0, 255, (40, 12, 16, 3), dtype=np.uint8)
    path = tmp_path / "out.h5"
    with TeleopH5Writer(path, joint_names=JOINTS, attrs={"task": "pick", "cfg": {"seed": 3}}) as w:
        w.add_demo("demo_0", t, pos, q, g.reshape(-1, 1), joints=joints, images={"0": imgs, "images_1": imgs[..., ::-1]},
                   attrs={"operator": "a", "goal": np.array([1.0, 2.0]), "ok": True}, marks=[8, 20])
        w.add_demo(1, t2, pos2, q2, g2)
        assert not path.exists()  # only renamed into place on close
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]

    with h5py.File(path, "r") as f:
        assert [n.decode() for n in f["arm_joint_names"][()]] == JOINTS
        data = f["data"]
        assert data.attrs["total"] == 65
        assert json.loads(data.attrs["env_args"])["env_kwargs"]["control_freq"] == pytest.approx(50.0)
        assert data.attrs["task"] == "pick" and json.loads(data.attrs["cfg"]) == {"seed": 3}
        d0 = data["demo_0"]
        assert d0.attrs["num_samples"] == 40
        # Numeric arrays are stored as native attributes, dicts and lists as JSON.
        assert list(d0.attrs["goal"]) == [1.0, 2.0] and d0.attrs["operator"] == "a" and d0.attrs["ok"]
        o = d0["obs"]
        for name, shape, dtype in [
            ("eef_pos", (40, 3), np.float32), ("eef_quat", (40, 4), np.float32), ("gripper", (40, 1), np.float32),
            ("t", (40, 1), np.float64), ("arm_q", (40, 7), np.float32), ("images_0", (40, 12, 16, 3), np.uint8),
            ("images_1", (40, 12, 16, 3), np.uint8), ("marks", (40,), np.uint8),
        ]:
            assert o[name].shape == shape and o[name].dtype == dtype, name
        assert o["images_0"].chunks == (1, 12, 16, 3) and o["images_0"].compression == "gzip"
        np.testing.assert_array_equal(o["images_1"][()], imgs[..., ::-1])
        assert np.flatnonzero(o["marks"][()]).tolist() == [8, 20]
        act = d0["actions"][()]
        assert act.shape == (40, 10) and act.dtype == np.float32
        # The stored actions follow the closed form and integrate back to the stored poses.
        m = quat_to_matrix(q)
        rel = np.einsum("tji,tjk->tik", m[:-1], m[1:])
        np.testing.assert_allclose(act[:-1, 3:9], np.concatenate([rel[:, :, 0], rel[:, :, 1]], 1), atol=1e-6)
        np.testing.assert_allclose(act[:-1, 9], g[1:])
        p_int, q_int = poses_from_actions(pos[0], q[0], act)
        np.testing.assert_allclose(p_int, pos, atol=1e-5)
        np.testing.assert_allclose(q_int, q, atol=1e-5)
        assert "arm_q" not in data["demo_1/obs"] and "marks" not in data["demo_1/obs"]

    d = read_teleop_h5(path, "demo_0", load_images=True)
    np.testing.assert_allclose(d.t, t, rtol=0, atol=0)
    np.testing.assert_allclose(d.pos, pos, atol=1e-6)
    np.testing.assert_allclose(d.quat_xyzw, q, atol=1e-6)
    np.testing.assert_allclose(d.joints, joints, atol=1e-6)
    assert d.marks == (8, 20) and d.joint_names == tuple(JOINTS)
    assert set(d.extras) == {"images_0", "images_1"}
    d1 = read_teleop_h5(path, 1)
    assert d1.n == 25 and d1.joints is None


def test_write_teleop_h5_demos_roundtrip(tmp_path):
    t, pos, q, g = trajectory(30, seed=9)
    imgs = np.zeros((30, 4, 4, 3), np.uint8)
    imgs[:, 0, 0, 0] = np.arange(30)
    a = make_demo(t, pos, q, g, marks=[5, 6, 20], joints=np.ones((30, 7)), joint_names=JOINTS,
                  extras={"images_0": imgs})
    b = make_demo(t[:12], pos[:12], q[:12], g[:12])
    path = tmp_path / "demos.hdf5"
    assert write_teleop_h5(path, [a, b]) == ["demo_0", "demo_1"]
    ra = read_teleop_h5(path, "demo_0", load_images=True)
    assert ra.marks == (5, 6, 20)  # adjacent marks survive (stored as indices)
    np.testing.assert_allclose(ra.pos, a.pos, atol=1e-6)
    np.testing.assert_allclose(ra.quat_xyzw, a.quat_xyzw, atol=1e-6)
    np.testing.assert_allclose(ra.gripper, a.gripper)
    np.testing.assert_array_equal(ra.extras["images_0"], imgs)
    assert ra.joint_names == tuple(JOINTS)
    rb = read_teleop_h5(path, "demo_1")
    assert rb.n == 12 and rb.marks == ()
    c = make_demo(t, pos, q, g, marks=[7, 19])
    write_teleop_h5(tmp_path / "c.h5", [c], keys=["demo_4"])
    with h5py.File(tmp_path / "c.h5") as f:
        assert f["data/demo_4/obs/marks"].dtype == np.uint8
    assert read_teleop_h5(tmp_path / "c.h5").marks == (7, 19)


def test_writer_exception_leaves_nothing(tmp_path):
    t, pos, q, g = trajectory(20)
    path = tmp_path / "out.h5"
    with pytest.raises(RuntimeError, match="boom"):
        with TeleopH5Writer(path) as w:
            w.add_demo("demo_0", t, pos, q, g)
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []

    # An existing file at path is left untouched by a failed write.
    path.write_bytes(b"previous")
    with pytest.raises(FteError):
        with TeleopH5Writer(path) as w:
            w.add_demo("demo_0", t, pos, q, g)
            w.add_demo("demo_0", t, pos, q, g)  # duplicate key
    assert path.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.h5"]


def test_writer_input_errors(tmp_path):
    t, pos, q, g = trajectory(20)
    path = tmp_path / "bad.h5"
    with TeleopH5Writer(path, joint_names=JOINTS) as w:
        with pytest.raises(FteError, match=r"bad\.h5\[demo_0\]: gripper: length 19 does not match the 20"):
            w.add_demo("demo_0", t, pos, q, g[:-1])
        with pytest.raises(FteError, match=r"pos: expected shape \(T, 3\)"):
            w.add_demo("demo_0", t, pos[:, :2], q, g)
        with pytest.raises(FteError, match=r"images_0: expected \(20, H, W, C\) uint8"):
            w.add_demo("demo_0", t, pos, q, g, images=[np.zeros((20, 4, 4, 3), np.float32)])
        with pytest.raises(FteError, match="6 columns for 7 joint names"):
            w.add_demo("demo_0", t, pos, q, g, joints=np.zeros((20, 6)))
        w.add_demo("demo_0", t, pos, q, g)
    with pytest.raises(FteError, match="already closed"):
        w.add_demo("demo_1", t, pos, q, g)
    assert list_demo_keys(path) == ["demo_0"]
    with pytest.raises(FteError, match="does not exist"):
        TeleopH5Writer(tmp_path / "no" / "dir.h5")


# ---------------------------------------------------------------------------------------------
# NPZ, robomimic, CSV


@pytest.mark.parametrize("mark_kind", ["indices", "flags", "segment_marks", "none"])
def test_read_npz(tmp_path, mark_kind):
    t, pos, q, g = trajectory(35)
    arrays = {"ee_pose": np.concatenate([pos, q], axis=1), "gripper": g, "t": t}
    flags = np.zeros(35, bool)
    flags[[9, 22]] = True
    if mark_kind == "indices":
        arrays["marks"] = np.array([22, 9])
    elif mark_kind == "flags":
        arrays["marks"] = flags.astype(np.int8)
    elif mark_kind == "segment_marks":
        arrays["segment_marks"] = np.array([9, 22])
    path = tmp_path / "session.npz"
    np.savez(path, **arrays)
    d = read_npz(path)
    assert d.source == str(path)
    np.testing.assert_allclose(d.t, t)
    np.testing.assert_allclose(d.pos, pos)
    np.testing.assert_allclose(d.quat_xyzw, q, atol=1e-12)
    np.testing.assert_allclose(d.gripper, g)
    assert d.marks == (() if mark_kind == "none" else (9, 22))


def test_read_npz_errors(tmp_path):
    t, pos, q, g = trajectory(10)
    np.savez(tmp_path / "a.npz", ee_pose=pos, gripper=g, t=t)
    with pytest.raises(FteError, match=r"a\.npz: ee_pose: expected shape \(N, 7\)"):
        read_npz(tmp_path / "a.npz")
    np.save(tmp_path / "b.npy", pos)
    with pytest.raises(FteError, match="single .npy array"):
        read_npz(tmp_path / "b.npy")
    (tmp_path / "c.npz").write_text("hello")
    with pytest.raises(FteError, match=r"c\.npz: not a readable \.npz"):
        read_npz(tmp_path / "c.npz")


def test_read_robomimic(tmp_path):
    t, pos, q, g = trajectory(40)
    opening = 0.08 * (1 - g) + 0.002
    qpos = np.stack([opening / 2, -opening / 2], axis=1)
    actions = np.concatenate([np.zeros((40, 6)), np.where(g[:, None] > 0, 1.0, -1.0)], axis=1)
    demos = {
        "demo_0": {"robot0_eef_pos": pos, "robot0_eef_quat": q, "robot0_gripper_qpos": qpos,
                   "robot0_joint_pos": np.zeros((40, 7)), "actions": actions},
        "demo_1": {"robot0_eef_pos": pos[:25], "robot0_eef_quat": q[:25], "actions": actions[:25],
                   "agentview_image": np.zeros((25, 4, 4, 3), np.uint8)},
    }
    path = tmp_path / "low_dim.hdf5"
    write_raw_robomimic(path, demos, env_args={"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 10}})
    assert list_demo_keys(path) == ["demo_0", "demo_1"]  # the 'mask' group is not under data
    d = read_robomimic(path, "demo_0")
    assert d.source == f"{path}[demo_0]"
    np.testing.assert_allclose(d.t, np.arange(40) / 10.0)
    np.testing.assert_allclose(d.pos, pos)
    np.testing.assert_allclose(d.quat_xyzw, q, atol=1e-12)
    np.testing.assert_allclose(d.gripper, opening)  # finger distance
    assert d.joints.shape == (40, 7)
    d1 = read_robomimic(path, 1, load_images=True)  # no gripper_qpos: last action column
    np.testing.assert_allclose(d1.gripper, actions[:25, -1])
    assert d1.extras["agentview_image"].shape == (25, 4, 4, 3)
    assert sniff_h5_format(path) == "robomimic"
    assert load_demo(path, demo_key="demo_1").n == 25

    nofreq = tmp_path / "nofreq.hdf5"
    write_raw_robomimic(nofreq, {"demo_0": demos["demo_0"]})
    with pytest.warns(UserWarning, match="assuming 20 Hz"):
        d = read_robomimic(nofreq)
    np.testing.assert_allclose(d.t, np.arange(40) / 20.0)


def test_read_csv_any_column_order(tmp_path):
    t, pos, q, g = trajectory(25)
    mark = np.zeros(25, int)
    mark[[7, 15]] = 1
    cols = {"t": t, "x": pos[:, 0], "y": pos[:, 1], "z": pos[:, 2], "qx": q[:, 0], "qy": q[:, 1],
            "qz": q[:, 2], "qw": q[:, 3], "gripper": g, "mark": mark}
    order = ["qw", "gripper", "z", "t", "mark", "qx", "x", "qz", "y", "qy"]
    header = [" QW", "Gripper ", "z", "t", "mark", "qx", "x", "qz", "y", "qy"]
    rows = [[repr(float(cols[c][i])) if c != "mark" else ("" if mark[i] == 0 else "1") for c in order] for i in range(25)]
    path = tmp_path / "demo.csv"
    write_raw_csv(path, header, rows)
    d = read_csv(path)
    assert d.source == str(path)
    np.testing.assert_allclose(d.t, t, rtol=0, atol=0)
    np.testing.assert_allclose(d.pos, pos, rtol=0, atol=0)
    np.testing.assert_allclose(d.quat_xyzw, q, atol=1e-15)
    np.testing.assert_allclose(d.gripper, g)
    assert d.marks == (7, 15)

    # Without the optional mark column, with a comment line and a trailing blank line.
    with open(tmp_path / "plain.csv", "w") as fh:
        fh.write("# recorded by hand\n" + ",".join(CSV_HDR) + "\n")
        for i in range(25):
            fh.write(",".join(repr(float(cols[c][i])) for c in CSV_HDR) + "\n")
        fh.write("\n")
    d = read_csv(tmp_path / "plain.csv")
    assert d.n == 25 and d.marks == ()


CSV_HDR = ["t", "x", "y", "z", "qx", "qy", "qz", "qw", "gripper"]


# ---------------------------------------------------------------------------------------------
# load_demo dispatch


def test_load_demo_dispatch(tmp_path):
    t, pos, q, g = trajectory(30)
    write_raw_teleop(tmp_path / "tele.hdf5", {"demo_0": teleop_obs(t, pos, q, g)})
    write_raw_robomimic(tmp_path / "robo.h5", {"demo_0": {"robot0_eef_pos": pos, "robot0_eef_quat": q,
                                                          "actions": np.zeros((30, 7))}},
                        env_args={"env_kwargs": {"control_freq": 20}})
    np.savez(tmp_path / "s.npz", ee_pose=np.concatenate([pos, q], 1), gripper=g, t=t)
    write_raw_csv(tmp_path / "c.csv", CSV_HDR, np.concatenate([t[:, None], pos, q, g[:, None]], 1).tolist())
    for name in ("tele.hdf5", "robo.h5", "s.npz", "c.csv"):
        d = load_demo(tmp_path / name)
        assert d.n == 30 and str(tmp_path / name) in d.source
        np.testing.assert_allclose(d.pos, pos, atol=1e-6)
    assert sniff_h5_format(tmp_path / "tele.hdf5") == "teleop-h5"

    # fmt forces the reader whatever the extension.
    (tmp_path / "c.txt").write_bytes((tmp_path / "c.csv").read_bytes())
    assert load_demo(tmp_path / "c.txt", fmt="csv").n == 30
    with pytest.raises(FteError, match=r"c\.txt: unknown extension '\.txt'"):
        load_demo(tmp_path / "c.txt")
    with pytest.raises(FteError, match="fmt: unknown format 'bag'"):
        load_demo(tmp_path / "c.csv", fmt="bag")
    with pytest.raises(FteError, match=r"robo\.h5\[demo_0\]: data/demo_0/obs/eef_pos: missing dataset"):
        load_demo(tmp_path / "robo.h5", fmt="teleop-h5")
    with pytest.raises(FteError, match="demo_key applies to HDF5 files only"):
        load_demo(tmp_path / "c.csv", demo_key="demo_0")
    with pytest.raises(FteError, match=r"missing\.npz: file not found"):
        load_demo(tmp_path / "missing.npz")
    with pytest.raises(FteError, match="not a file"):
        load_demo(tmp_path)

    with h5py.File(tmp_path / "other.h5", "w") as f:
        f.create_group("data/demo_0/obs").create_dataset("joint_pos", data=np.zeros((5, 7)))
    with pytest.raises(FteError, match=r"other\.h5\[demo_0\]: data/demo_0/obs: expected eef_pos .* it holds: joint_pos"):
        load_demo(tmp_path / "other.h5")
