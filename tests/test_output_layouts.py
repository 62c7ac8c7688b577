"""Action / rot6d layouts, arm joints and the JPEG XL image codec in the written datasets.

Independent references, in plain numpy/scipy: scipy's rotation matrices (their rows and
columns), pytorch3d's ``rotation_6d_to_matrix`` (Gram-Schmidt on the first two ROWS, as
Diffusion Policy's ``RotationTransformer`` decodes) rewritten in numpy, ``np.interp`` for the
resampled joints, and a numcodecs codec with Diffusion Policy's own ``JpegXl`` signature
(``diffusion_policy/codecs/imagecodecs_numcodecs.py``) to read the zarr.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.io.actions import actions_from_poses, poses_from_actions
from fte.io.episode import Episode
from fte.io.lerobot import write_lerobot
from fte.io.zarr_dp import write_dp_zarr


def p3d_rotation_6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    """pytorch3d.transforms.rotation_6d_to_matrix in numpy: b1, b2 by Gram-Schmidt, stacked as ROWS."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.linalg.norm(b2, axis=-1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-2)


def turning_episode(n: int = 25, **kw) -> Episode:
    t = np.arange(n) / 10.0
    pos = np.stack([0.5 + 0.1 * np.sin(t), 0.1 * t, 0.2 + 0.05 * np.cos(t)], 1)
    rot = Rotation.from_euler("zyx", np.stack([1.2 * t, 0.3 * np.sin(t), 0.2 * t], 1))  # turns ~170 deg
    return Episode(t, pos, rot.as_quat(), (t > 1.0).astype(float), task="turn", **kw)


def geodesic_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.degrees(np.linalg.norm(Rotation.from_matrix(np.swapaxes(a, -1, -2) @ b).as_rotvec(), axis=-1))


def test_rows_layout_decodes_with_pytorch3d_convention(tmp_path):
    ep = turning_episode(rot6d="rows")
    write_dp_zarr(tmp_path / "r.zarr", [ep])
    z = zarr.open(str(tmp_path / "r.zarr"), mode="r")
    st, act = z["data/lowdim_ee_states"][:].astype(np.float64), z["data/action"][:].astype(np.float64)
    m = Rotation.from_quat(ep.eef_quat_xyzw).as_matrix()
    np.testing.assert_allclose(st[:, 3:6], m[:, 0, :], atol=1e-6)  # the first two rows of R
    np.testing.assert_allclose(st[:, 6:9], m[:, 1, :], atol=1e-6)
    assert geodesic_deg(p3d_rotation_6d_to_matrix(st[:, 3:9]), m).max() < 1e-3
    inc = p3d_rotation_6d_to_matrix(act[:-1, 3:9])  # delta actions: R_{t+1} = R_t @ inc
    assert geodesic_deg(m[:-1] @ inc, m[1:]).max() < 1e-3
    assert z.attrs["fte"]["rot6d"] == "rows"
    # the default (columns) layout decoded with the rows convention gives R^T: the inverse rotation
    cols = turning_episode()
    assert geodesic_deg(p3d_rotation_6d_to_matrix(cols.lowdim_ee_states[:, 3:9].astype(np.float64)), m).max() > 30


@pytest.mark.parametrize("rot6d", ["columns", "rows"])
def test_absolute_actions_are_next_target_poses(tmp_path, rot6d):
    ep = turning_episode(rot6d=rot6d, action_kind="absolute")
    write_lerobot(tmp_path / "ds", [ep], fps=10)
    d = pq.read_table(tmp_path / "ds" / "data" / "chunk-000" / "file-000.parquet")
    act = np.asarray(d.column("action").to_pylist())
    m = Rotation.from_quat(ep.eef_quat_xyzw).as_matrix()
    nxt = np.append(np.arange(1, ep.n), ep.n - 1)
    np.testing.assert_allclose(act[:, :3], ep.eef_pos[nxt], atol=1e-6)
    want = np.concatenate([m[nxt, :, 0], m[nxt, :, 1]], 1) if rot6d == "columns" else \
        np.concatenate([m[nxt, 0, :], m[nxt, 1, :]], 1)
    np.testing.assert_allclose(act[:, 3:9], want, atol=1e-6)
    np.testing.assert_array_equal(act[:, 9], ep.gripper[nxt])
    fte = json.loads((tmp_path / "ds" / "meta" / "fte.json").read_text())
    assert (fte["action"], fte["rot6d"]) == ("absolute", rot6d)


@pytest.mark.parametrize("kind", ["delta", "absolute"])
@pytest.mark.parametrize("rot6d", ["columns", "rows"])
def test_poses_from_actions_inverts_every_layout(kind, rot6d):
    ep = turning_episode()
    a = actions_from_poses(ep.eef_pos, ep.eef_quat_xyzw, ep.gripper, kind=kind, rot6d=rot6d)
    p, q = poses_from_actions(ep.eef_pos[0], ep.eef_quat_xyzw[0], a, kind=kind, rot6d=rot6d)
    np.testing.assert_allclose(p, ep.eef_pos, atol=1e-5)
    np.testing.assert_allclose(np.abs(np.sum(q * ep.eef_quat_xyzw, axis=1)), 1.0, atol=1e-9)
    with pytest.raises(FteError, match="rot6d"):
        actions_from_poses(ep.eef_pos, ep.eef_quat_xyzw, ep.gripper, rot6d="diagonal")


def test_joint_states_reach_every_file_or_are_said_absent(tmp_path):
    from fte.cli import main
    from fte.config import load_config
    from fte.methods import synthesize_method
    from fte.pipeline import prepare
    from fte.task import plan_task
    from fte.task.outputs import OutputPlan, write_outputs

    assert main(["example", "write", "write-a", str(tmp_path / "task")]) == 0
    cfg = load_config(tmp_path / "task" / "task.yaml")
    demo, model = prepare(cfg)
    res = synthesize_method("fte", model, plan_task(cfg), 2, 0)
    b = res.batch
    # a synthetic arm: 7 joints, each a smooth function of time and of the end-effector position
    arm_q = np.concatenate([np.sin(b.t[..., None] * np.arange(1, 5)), b.pos], axis=-1)
    names = tuple(f"arm_j{j}" for j in range(7))
    b.extras["arm_q"] = arm_q
    out = tmp_path / "with"
    write_outputs(cfg, demo, model, res, OutputPlan(out_dir=out, formats=("dp-zarr", "lerobot"), joint_names=names))
    with h5py.File(out / "demos.h5", "r") as f:
        assert [x.decode() if isinstance(x, bytes) else x for x in f["arm_joint_names"][()]] == list(names)
        assert f["data"].attrs["fte_joint_states"] == "obs/arm_q"
        t1 = f["data/demo_1/obs/t"][:, 0]
        q1 = f["data/demo_1/obs/arm_q"][()]
    ref = np.stack([np.interp(t1, b.t[1], arm_q[1, :, j]) for j in range(7)], 1)  # resampled linearly
    np.testing.assert_allclose(q1, ref, atol=1e-6)
    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    ends = z["meta/episode_ends"][:]
    np.testing.assert_allclose(z["data/lowdim_joint_states"][ends[0]:ends[1]], ref, atol=1e-6)
    assert z["data/lowdim_joint_states"].attrs["names"] == list(names) and z.attrs["fte"]["joint_names"] == list(names)
    d = pq.read_table(out / "lerobot" / "data" / "chunk-000" / "file-000.parquet")
    np.testing.assert_allclose(np.asarray(d.column("observation.state.joint_position").to_pylist())[ends[0]:], ref,
                               atol=1e-6)
    info = json.loads((out / "lerobot" / "meta" / "info.json").read_text())
    assert info["features"]["observation.state.joint_position"]["names"] == list(names)

    del b.extras["arm_q"]
    out = tmp_path / "without"
    write_outputs(cfg, demo, model, res, OutputPlan(out_dir=out, formats=("dp-zarr", "lerobot")))
    with h5py.File(out / "demos.h5", "r") as f:
        assert f["data"].attrs["fte_joint_states"] == "absent"
        assert "arm_joint_names" not in f and "arm_q" not in f["data/demo_0/obs"]
    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    assert z.attrs["fte"]["joint_states"] == "absent" and "lowdim_joint_states" not in z["data"]
    assert json.loads((out / "lerobot" / "meta" / "fte.json").read_text())["joint_states"] == "absent"


# Diffusion Policy's JpegXl (diffusion_policy/codecs/imagecodecs_numcodecs.py): the parameters its
# __init__ takes; numcodecs' from_config calls cls(**config), so a stored key outside them fails.
_DP_READER = textwrap.dedent('''
    import sys, numpy as np, numcodecs, zarr, imagecodecs
    from numcodecs.abc import Codec

    class JpegXl(Codec):
        codec_id = "imagecodecs_jpegxl"
        def __init__(self, level=None, effort=None, distance=None, lossless=None, decodingspeed=None,
                     photometric=None, planar=None, usecontainer=None, index=None, keeporientation=None,
                     numthreads=None):
            self.index, self.keeporientation, self.numthreads = index, keeporientation, numthreads
        def encode(self, buf):
            raise NotImplementedError
        def decode(self, buf, out=None):
            return imagecodecs.jpegxl_decode(buf, index=self.index, keeporientation=self.keeporientation,
                                             numthreads=self.numthreads, out=out)

    numcodecs.register_codec(JpegXl)
    np.save(sys.argv[2], zarr.open(sys.argv[1], mode="r")["data/rgb_images_0"][:])
''')


def test_jpegxl_zarr_reads_with_diffusion_policys_codec(tmp_path):
    pytest.importorskip("imagecodecs")
    from fte.io.image_codecs import image_compressor

    yy, xx = np.mgrid[0:96, 0:128].astype(float)
    frames = np.stack([np.stack([120 + 80 * np.sin(xx / 17 + k / 3), 110 + 70 * np.cos(yy / 13 - k / 5),
                                 100 + 60 * np.sin((xx + yy) / 23)], -1) for k in range(6)])
    frames = np.clip(np.round(frames), 0, 255).astype(np.uint8)
    ep = turning_episode(6)
    ep = Episode(ep.t, ep.eef_pos, ep.eef_quat_xyzw, ep.gripper, images={"front": frames})
    for quality in (90, 100):
        path = tmp_path / f"q{quality}.zarr"
        write_dp_zarr(path, [ep], image_compressor=image_compressor("jpegxl", quality))
        cfg = json.loads((path / "data" / "rgb_images_0" / ".zarray").read_text())["compressor"]
        assert cfg["id"] == "imagecodecs_jpegxl"
        assert set(cfg) - {"id"} <= {"level", "effort", "distance", "lossless", "decodingspeed", "photometric",
                                     "planar", "usecontainer", "index", "keeporientation", "numthreads"}
        subprocess.run([sys.executable, "-c", _DP_READER, str(path), str(tmp_path / "got.npy")], check=True)
        got = np.load(tmp_path / "got.npy")
        if quality == 100:
            np.testing.assert_array_equal(got, frames)  # lossless
        else:
            mse = np.mean((got.astype(float) - frames) ** 2)
            assert 0 < mse and 10 * np.log10(255**2 / mse) > 40.0  # smooth frames, distance 1.0


def test_jpegxl_without_imagecodecs_names_the_extra(monkeypatch):
    from fte.io import image_codecs

    image_codecs._jpegxl_class.cache_clear()
    monkeypatch.setitem(sys.modules, "imagecodecs", None)
    monkeypatch.setitem(sys.modules, "imagecodecs.numcodecs", None)
    with pytest.raises(FteError, match=r"follow-the-expert\[datasets\]"):
        image_codecs.image_compressor("jpegxl", 90)
    image_codecs._jpegxl_class.cache_clear()
    with pytest.raises(FteError, match="blosc"):
        image_codecs.image_compressor("blosc", 90)


def test_output_config_fields_are_validated():
    from fte.config import config_from_dict

    cam = {"name": "front", "look_at": {"eye": [1, 0, 1], "target": [0, 0, 0]}}
    cfg = config_from_dict({"expert": "e.h5", "cameras": [cam, {**cam, "name": "side", "key": "images_2"}],
                            "output": {"rot6d": "rows", "action": "absolute", "h5_images": True,
                                       "image_codec": "jpegxl", "image_quality": 80}})
    assert cfg.camera_keys == ("images_0", "images_2")
    o = cfg.output
    assert (o.rot6d, o.action, o.h5_images, o.image_codec, o.image_quality) == ("rows", "absolute", True, "jpegxl", 80)
    d = config_from_dict({"expert": "e.h5"}).output
    assert (d.rot6d, d.action, d.h5_images, d.image_codec, d.image_quality) == ("columns", "delta", False, "blosc", None)
    for bad, msg in [({"output": {"image_quality": 80}}, "image_quality"),
                     ({"output": {"image_codec": "jpegxl", "image_quality": 0}}, "image_quality"),
                     ({"output": {"rot6d": "diagonal"}}, "rot6d"),
                     ({"output": {"action": "velocity"}}, "action"),
                     ({"cameras": [cam, {**cam, "name": "side", "key": "images_0"}]}, "keys must be unique"),
                     ({"cameras": [{**cam, "key": "a/b"}]}, "key")]:
        with pytest.raises(FteError, match=msg):
            config_from_dict({"expert": "e.h5", **bad})
