"""Rendering synthesized demos: moved objects, the gripper, cameras, and the datasets written."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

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
    from fte.motion.attach import object_trajectories

    t_n = 30
    pos = np.stack([np.linspace(0, 0.3, t_n), np.zeros(t_n), np.full(t_n, 0.1)], 1)
    quat = Rotation.from_euler("z", np.linspace(0, 90, t_n)[:, None], degrees=True).as_quat()
    box = np.eye(4)
    box[:3, 3] = [0.0, 0.0, 0.05]
    traj = object_trajectories(pos, quat, np.array([0, 10, 20, 29]), [(), ("box",), ()], {"box": box})["box"]
    np.testing.assert_allclose(traj[:11], np.repeat(box[None], 11, 0), atol=1e-12)  # still until it starts
    ee = np.tile(np.eye(4), (t_n, 1, 1))
    ee[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    ee[:, :3, 3] = pos
    rel = np.linalg.inv(ee[10]) @ box
    np.testing.assert_allclose(traj[10:21], ee[10:21] @ rel, atol=1e-12)  # carried rigidly
    np.testing.assert_allclose(traj[21:], np.repeat(traj[20][None], t_n - 21, 0))  # left where released


@pytest.fixture(scope="module")
def rendered_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("render")
    assert main(["example", "write", "write-a", str(root / "task")]) == 0
    cfg = yaml.safe_load((root / "task" / "task.yaml").read_text())
    for cam in cfg["cameras"]:
        cam["width"], cam["height"] = 64, 48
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
        assert g["obs/images_0"].shape == (t_n, 48, 64, 3) and g["obs/images_0"].dtype == np.uint8
        assert g["obs/images_1"].shape == (t_n, 48, 64, 3)
        t = g["obs/t"][:, 0]
        assert np.median(np.diff(t)) == pytest.approx(0.2)  # the dataset rate, not 30 Hz
        img = g["obs/images_0"][t_n // 2]
        assert img.std() > 5  # a scene, not a blank frame
        assert "front" in json.loads(g.attrs["fte_camera_perturbation"])
    import zarr

    z = zarr.open(str(out / "dataset.zarr"), mode="r")
    ends = z["meta/episode_ends"][:]
    assert len(ends) == 2 and z["data/rgb_front"].shape == (ends[-1], 48, 64, 3)
    assert z["data/action"].shape == (ends[-1], 10)
    info = json.loads((out / "lerobot" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == int(ends[-1]) and info["fps"] == 5
    assert (out / "lerobot" / "videos" / "observation.images.wrist" / "chunk-000" / "file-000.mp4").is_file()
    assert (out / "plots" / "contact_front.png").stat().st_size > 1000
    m = json.loads((out / "metrics.json").read_text())
    assert m["outputs"]["cameras"] == ["front", "wrist"] and m["outputs"]["rate_hz"] == 5.0


def test_interrupted_render_leaves_nothing_finished(tmp_path, monkeypatch):
    from fte.scene.render import demos as rd

    assert main(["example", "write", "write-a", str(tmp_path / "task")]) == 0
    cfg = yaml.safe_load((tmp_path / "task" / "task.yaml").read_text())
    for cam in cfg["cameras"]:
        cam["width"], cam["height"] = 32, 24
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
    left = sorted(p.name for p in out.iterdir())
    assert "demos.h5" not in left and "dataset.zarr" not in left and "lerobot" not in left
    assert not [p for p in left if p.startswith(".")]  # no temporaries either
