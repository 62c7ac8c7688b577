"""Rendering synthesized demos: moved objects, the gripper, cameras, and the datasets written."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from conftest import small_cameras
from fte.cli import main
from fte.gaussians import GaussianScene
from fte.scene.render.cpu import render
from fte.scene.transform import Sim3, transform_scene
from fte.sh import sh_basis


def _psnr(a, b):
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return 10 * np.log10(1.0 / max(mse, 1e-20))


def test_rotated_object_renders_like_the_object_captured_rotated():
    # The same object captured in a rotated pose: positions and orientations rotated, and its
    # view-dependent colour f'(d) = f(R^T d) fitted to SH directly by least squares — independent
    # of the band rotation that transform_scene applies.
    rng = np.random.default_rng(0)
    n = 60
    means = rng.normal(0, 0.05, (n, 3))
    quats = rng.normal(size=(n, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    scales = rng.uniform(0.01, 0.03, (n, 3))
    sh = rng.normal(0, 0.4, (n, 16, 3))
    obj = GaussianScene(means=means.astype(np.float32), quats_wxyz=quats.astype(np.float32),
                        scales=scales.astype(np.float32), opacities=np.full(n, 0.8, np.float32), sh=sh.astype(np.float32))
    rot = Rotation.from_euler("xyz", [35, -20, 110], degrees=True)
    moved = transform_scene(obj, Sim3(1.0, rot.as_matrix(), (0.0, 0.0, 0.0)))
    dirs = rng.normal(size=(400, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    basis = sh_basis(dirs, 3)
    f_rot = np.einsum("dk,nkc->ndc", sh_basis(dirs @ rot.as_matrix(), 3), sh)  # f(R^T d)
    captured_sh = np.stack([np.linalg.lstsq(basis, f_rot[i], rcond=None)[0] for i in range(n)])
    q_xyzw = (rot * Rotation.from_quat(quats[:, [1, 2, 3, 0]])).as_quat()
    captured = dict(means=means @ rot.as_matrix().T, quats_wxyz=q_xyzw[:, [3, 0, 1, 2]], scales=scales,
                    opacities=np.full(n, 0.8), sh=captured_sh)
    from fte.scene.cameras import Camera

    for eye in ([0.5, 0.1, 0.2], [-0.2, 0.45, -0.3]):
        cam = Camera.look_at(eye, [0, 0, 0], width=64, height=48)
        a = render(moved.means, moved.quats_wxyz, moved.scales, moved.opacities, moved.sh, cam.viewmat, cam.K, 64, 48)
        b = render(**captured, viewmat=cam.viewmat, K=cam.K, width=64, height=48)
        assert _psnr(a.rgb, b.rgb) > 40.0
    # ... and rotating the positions without the SH would not match.
    wrong = transform_scene(obj, Sim3(1.0, rot.as_matrix(), (0.0, 0.0, 0.0)), rotate_sh=False)
    c = render(wrong.means, wrong.quats_wxyz, wrong.scales, wrong.opacities, wrong.sh, cam.viewmat, cam.K, 64, 48)
    assert _psnr(c.rgb, b.rgb) < 35.0


SPOT_JOINTS = ["arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1", "arm_f1x"]


def test_gripper_opens_and_closes():
    from fte.scene.gripper import procedural_gripper

    g = procedural_gripper(open_m=0.08, closed_m=0.01)
    wide, shut = g.local(0.0), g.local(1.0)
    def gap(s):  # distance between the fingers' inner faces, along the closing axis
        return 2 * np.abs(s.means[g.body.n:, 1]).min()

    assert gap(wide) == pytest.approx(0.08, abs=0.003)
    assert gap(shut) == pytest.approx(0.01, abs=0.003)
    pose = np.eye(4)
    pose[:3, 3] = [0.5, 0.0, 0.2]
    placed = g.at(pose, 0.5)
    assert placed.label_names == ("gripper",) and np.allclose(placed.means.mean(0)[:2], [0.5, 0.0], atol=0.01)


def test_objects_follow_the_end_effector_while_attached():
    from fte.motion.attach import object_motion
    from fte.scene.shapes import ObjectShape

    t_n = 30
    pos = np.stack([np.linspace(0, 0.3, t_n), np.zeros(t_n), np.full(t_n, 0.1)], 1)
    quat = Rotation.from_euler("z", np.linspace(0, 90, t_n)[:, None], degrees=True).as_quat()
    box = np.eye(4)
    box[:3, 3] = [0.0, 0.0, 0.05]
    table = np.eye(4)
    table[:3, 3] = [0.0, 0.0, -0.02]
    shapes = {"box": ObjectShape("box", (0.05, 0.05, 0.05)), "table": ObjectShape("box", (2.0, 2.0, 0.04))}
    m = object_motion(pos[None], quat[None], np.zeros((1, t_n)), np.arange(t_n) / 10.0, np.array([0, 10, 20, 29]),
                      {"box": box, "table": table}, shapes, ("box",), attach=((), ("box",), ()))
    traj = m.poses["box"][0]
    np.testing.assert_allclose(traj[:11], np.repeat(box[None], 11, 0), atol=1e-12)  # still until it starts
    ee = np.tile(np.eye(4), (t_n, 1, 1))
    ee[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    ee[:, :3, 3] = pos
    rel = np.linalg.inv(ee[10]) @ box
    np.testing.assert_allclose(traj[10:20], ee[10:20] @ rel, atol=1e-12)  # carried rigidly
    # released at the segment's end: it falls straight down onto the table top and rests there
    np.testing.assert_allclose(traj[21:, :2, 3], np.repeat(traj[20][None, :2, 3], t_n - 21, 0), atol=1e-12)
    assert np.all(np.diff(traj[20:, 2, 3]) <= 1e-12) and abs(traj[-1, 2, 3] - 0.025) < 1e-12


@pytest.fixture(scope="module")
def rendered_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    assert main(["example", "write", "write-a", str(root / "task")]) == 0
    cfg = yaml.safe_load((root / "task" / "task.yaml").read_text())
    small_cameras(cfg, 64, 48)  # the Spot cameras at a 128x96 sensor
    cfg["render"]["rate_hz"] = 5.0
    (root / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    out = root / "out"
    assert main(["synth", str(root / "task" / "task.yaml"), "--out", str(out), "--num-demos", "2", "--render",
                 "--format", "dp-zarr", "--format", "lerobot", "--quiet"]) == 0
    return out


def test_render_writes_images_and_datasets(rendered_run):
    out = rendered_run
    with h5py.File(out / "demos.h5", "r") as f:
        g = f["data/demo_1"]
        t_n = g["obs/eef_pos"].shape[0]
        # images are stored once: in the datasets, not in demos.h5 (output.h5_images defaults to false)
        assert not [k for k in g["obs"] if k.startswith("images")]
        assert f["data"].attrs["fte_h5_images"] == False  # noqa: E712 (numpy bool)
        assert json.loads(f["data"].attrs["fte_camera_keys"]) == ["images_1", "images_0", "images_2"]
        assert f["data"].attrs["fte_rot6d"] == "columns" and f["data"].attrs["fte_action"] == "delta"
        # the example's robot (the Spot Arm): its joints, arm then gripper, as in the paper's files
        assert f["data"].attrs["fte_joint_states"] == "obs/arm_q" and g["obs/arm_q"].shape == (t_n, 7)
        assert [n.decode() for n in f["arm_joint_names"][()]] == SPOT_JOINTS
        assert g.attrs["fte_feasible"] and json.loads(g.attrs["fte_infeasible_reasons"]) == []
        arm_q = g["obs/arm_q"][()]
        board = g["obs/objects/board"][()]
        t = g["obs/t"][:, 0]
        assert np.median(np.diff(t)) == pytest.approx(0.2)  # the dataset rate, not 30 Hz
        assert "front" in json.loads(g.attrs["fte_camera_perturbation"])
    import zarr

    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    ends = z["meta/episode_ends"][:]
    # one key per camera: the first camera is images_0 here as in demos.h5
    assert len(ends) == 2 and z["data/rgb_images_0"].shape == (ends[-1], 48, 64, 3)
    # the paper's rig: images_0 the hand camera, images_2 the greyscale body fisheye (3 equal channels)
    assert [z[f"data/rgb_images_{i}"].attrs["camera"] for i in range(3)] == ["hand", "front", "frontleft_fisheye"]
    assert all(z[f"data/rgb_images_{i}"].shape == (ends[-1], 48, 64, 3) for i in range(3))
    assert z["data/rgb_images_0"][t_n // 2].std() > 5  # a scene, not a blank frame
    fish = z["data/rgb_images_2"][:]
    assert fish.std() > 5 and (fish[..., 0] == fish[..., 1]).all() and (fish[..., 0] == fish[..., 2]).all()
    hand = z["data/rgb_images_0"][:]
    assert (hand[..., 0] != hand[..., 2]).mean() > 0.5  # a colour camera
    js = z["data/lowdim_joint_states"]
    assert js.shape == (ends[-1], 7) and js.dtype == np.float32
    np.testing.assert_array_equal(js[ends[0]:ends[1]], arm_q)  # demo_1 is the second episode
    # the objects' poses: the same rows as demos.h5's obs/objects, in the zarr and in LeRobot
    np.testing.assert_array_equal(z["data/lowdim_object_board"][ends[0]:ends[1]], board.astype(np.float32))
    assert json.loads(open(str(out / "dataset.zarr" / "data" / "rgb_images_0" / ".zarray")).read())["compressor"]["id"] == "blosc"
    assert z["data/action"].shape == (ends[-1], 10)
    info = json.loads((out / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == int(ends[-1]) and info["fps"] == 5
    assert info["features"]["observation.state.joint_position"]["names"] == SPOT_JOINTS
    env = info["features"]["observation.environment_state"]
    j = env["names"].index("board.x")
    assert env["shape"] == [14] and env["names"][j:j + 7] == ["board.x", "board.y", "board.z", "board.qx", "board.qy",
                                                               "board.qz", "board.qw"]
    import pyarrow.parquet as pq

    tab = pq.read_table(out / "lerobot" / "data" / "chunk-000" / "file-000.parquet")
    rows = np.stack(tab.column("observation.environment_state").to_numpy(zero_copy_only=False))
    np.testing.assert_array_equal(rows[ends[0]:ends[1], j:j + 7], board.astype(np.float32))
    assert (out / "lerobot" / "videos" / "observation.images.hand" / "chunk-000" / "file-000.mp4").is_file()
    assert (out / "plots" / "contact_front.png").stat().st_size > 1000
    m = json.loads((out / "metrics.json").read_text())
    assert m["outputs"]["cameras"] == ["front", "hand", "frontleft_fisheye"] and m["outputs"]["rate_hz"] == 5.0


def test_interrupted_render_leaves_nothing_finished(tmp_path, monkeypatch):
    from fte.scene.render import demos as rd

    assert main(["example", "write", "write-a", str(tmp_path / "task")]) == 0
    cfg = yaml.safe_load((tmp_path / "task" / "task.yaml").read_text())
    small_cameras(cfg, 32, 24)
    cfg["render"]["rate_hz"] = 2.0
    (tmp_path / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    calls = {"n": 0}
    orig = rd.DemoRenderer.render_episode

    def flaky(self, *a, **kw):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return orig(self, *a, **kw)

    monkeypatch.setattr(rd.DemoRenderer, "render_episode", flaky)
    out = tmp_path / "out"
    rc = main(["synth", str(tmp_path / "task" / "task.yaml"), "--out", str(out), "--num-demos", "3", "--render",
               "--format", "dp-zarr", "--format", "lerobot", "--quiet"])
    assert rc == 130
    assert not out.exists()  # nothing finished, no temporaries, no lock: no folder the run created


@pytest.fixture(scope="module")
def rendered_custom(tmp_path_factory):
    """One small rendered demo with every output option away from its default."""
    pytest.importorskip("imagecodecs")
    root = tmp_path_factory.mktemp("render_custom")
    assert main(["example", "write", "write-a", str(root / "task")]) == 0
    cfg = yaml.safe_load((root / "task" / "task.yaml").read_text())
    cfg["cameras"] = cfg["cameras"][:2]  # the scene camera and the hand camera
    small_cameras(cfg, 32, 24)
    cfg["cameras"][0]["key"], cfg["cameras"][1]["key"] = "images_0", "images_2"
    cfg["render"]["rate_hz"] = 2.0
    cfg["output"] = {"formats": ["dp-zarr", "lerobot"], "rot6d": "rows", "action": "absolute", "h5_images": True,
                     "image_codec": "jpegxl", "image_quality": 95}
    (root / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    out = root / "out"
    assert main(["synth", str(root / "task" / "task.yaml"), "--out", str(out), "--num-demos", "1", "--render",
                 "--no-plots", "--quiet"]) == 0
    return out


def test_output_options_reach_every_file(rendered_custom):
    import zarr

    from fte.io.image_codecs import jpegxl_distance, register_codecs

    out = rendered_custom
    with h5py.File(out / "demos.h5", "r") as f:
        a = f["data"].attrs
        assert json.loads(a["fte_camera_keys"]) == ["images_0", "images_2"] and a["fte_h5_images"]
        assert a["fte_rot6d"] == "rows" and a["fte_action"] == "absolute"
        g = f["data/demo_0"]
        h5_imgs = {k: g[f"obs/{k}"][()] for k in ("images_0", "images_2")}  # h5_images: true, keys as configured
        pos, quat, act = g["obs/eef_pos"][()], g["obs/eef_quat"][()], g["actions"][()]
    m = Rotation.from_quat(quat.astype(np.float64)).as_matrix()
    # absolute actions in the rows layout: [p_{t+1}, first two rows of R_{t+1}, g_{t+1}]
    np.testing.assert_allclose(act[:-1, :3], pos[1:], atol=1e-6)
    np.testing.assert_allclose(act[:-1, 3:9], np.concatenate([m[1:, 0, :], m[1:, 1, :]], 1), atol=2e-6)

    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    assert set(z["data"].array_keys()) == {"action", "lowdim_ee_states", "lowdim_joint_states", "rgb_images_0",
                                           "rgb_images_2", "lowdim_object_board", "lowdim_object_table"}
    assert sorted(z.attrs["fte"]["object_names"]) == ["board", "table"]
    assert z.attrs["fte"]["rot6d"] == "rows" and z.attrs["fte"]["action"] == "absolute"
    zcfg = json.loads((out / "dataset.zarr" / "data" / "rgb_images_2" / ".zarray").read_text())["compressor"]
    assert zcfg["id"] == "imagecodecs_jpegxl" and zcfg["distance"] == pytest.approx(jpegxl_distance(95))
    st = z["data/lowdim_ee_states"][:]
    np.testing.assert_allclose(st[:, 3:9], np.concatenate([m[:, 0, :], m[:, 1, :]], 1), atol=2e-6)
    register_codecs()
    for k, ref in h5_imgs.items():  # demos.h5 holds the lossless frames: the reference for the lossy zarr
        # 32x24 frames are all edges: quality 95 decodes at about 37 dB here (40+ dB at 240x320,
        # benchmarks/bench_storage.py); a wrong decode or a swapped camera is below 15 dB.
        assert _psnr(zarr.open(str(out / "dataset.zarr"), mode="r")[f"data/rgb_{k}"][:] / 255.0, ref / 255.0) > 33.0

    fte = json.loads((out / "lerobot" / "meta" / "fte.json").read_text())
    assert fte["camera_keys"] == ["images_0", "images_2"] and fte["rot6d"] == "rows" and fte["action"] == "absolute"
    info = json.loads((out / "lerobot" / "meta" / "info.json").read_text())
    assert info["features"]["action"]["names"][:4] == ["target_pos_x", "target_pos_y", "target_pos_z", "target_R00"]
    assert info["features"]["observation.state"]["names"][3:6] == ["eef_R00", "eef_R01", "eef_R02"]
