"""Datasets in the Spot's own conventions, checked against independent references.

References, none of them fte's code:

* a robot state the authors' recorder logged (AssistiveRoboticsUNH/spot-meta-teleop,
  ``state_example.json``): the arm's joint angles, ``body_tform_link_wr1`` and ``body_tform_hand``
  from its ``transforms_snapshot``, and ``gripper_open_percentage``;
* pinocchio's forward kinematics of the packaged URDF;
* the authors' rollout and controller (their Diffusion Policy fork ``rollout/spot_rollout.py``,
  ``spot_controller.apply_action``): ``ee_states = [pos, R[:, 0], R[:, 1], open_percentage / 100]``
  of ``get_a_tform_b(snapshot, "body", "hand")``, and actions applied as ``p + dp`` in the body
  frame, ``R_curr @ R_rel`` with ``R_rel`` Gram-Schmidt of the rot6d columns;
* the contract their ``SpotZarrImageDataset`` and ``push_pick_place_task.yaml`` impose (re-stated
  here: keys, shapes, dtypes, ``shape_meta``), and PyAV's decoding of the LeRobot videos (RGB).
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.cli import main
from fte.io.conventions import FTE_CONVENTIONS, Conventions

pin = pytest.importorskip("pinocchio")

# --- the real Spot state (spot-meta-teleop state_example.json) -------------------------------
SPOT_STATE_Q = {"arm_sh0": 0.0004487037658691406, "arm_sh1": -3.123401165008545, "arm_el0": 3.1458680629730225,
                "arm_el1": 1.5696303844451904, "arm_wr0": -0.00035452842712402344, "arm_wr1": -1.5688562393188477,
                "arm_f1x": -0.018494009971618652}
SPOT_STATE_WR1 = ((0.3584391176700592, 2.9811490094289184e-05, 0.26007840037345886),
                  (0.00038253722595982254, 0.011233022436499596, 4.2736814066302031e-05, 0.99993681907653809))
SPOT_STATE_HAND = ((0.55395978689193726, 4.8207260988419876e-05, 0.25568500161170959),
                   (0.00038253722595982254, 0.011233022436499596, 4.2736814066302031e-05, 0.99993681907653809))
SPOT_STATE_OPEN_PERCENT = 1.1779606342315674

# --- what the authors' training config reads (push_pick_place_task.yaml, SpotZarrImageDataset) --
SHAPE_META = {"action": {"shape": [10]},
              "obs": {"images_0": {"shape": [3, 240, 320], "type": "rgb"},
                      "images_2": {"shape": [3, 240, 320], "type": "rgb"},
                      "joint_states": {"shape": [7], "type": "low_dim"},
                      "ee_states": {"shape": [10], "type": "low_dim"}}}
RGB_KEYS, LOWDIM_KEYS = ("images_0", "images_2"), ("joint_states", "ee_states")
HORIZON, N_OBS, N_ACT = 16, 2, 8


def _urdf():
    from fte.robot import spot_arm_urdf

    m = pin.buildModelFromUrdf(str(spot_arm_urdf()))
    return m, m.createData()


def _pin_hand_states(joints: np.ndarray) -> np.ndarray:
    """ee_states from joint rows (arm_q: 6 arm joints + arm_f1x) with pinocchio, as the rollout
    builds them: the hand (arm_link_wr1 + 0.19557 m along x) in body, rot6d columns, open fraction."""
    m, d = _urdf()
    names = ["arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1", "arm_f1x"]
    fid = m.getFrameId("arm_link_wr1")
    out = []
    for row in joints:
        q = pin.neutral(m)
        for nm, v in zip(names, row):
            q[m.joints[m.getJointId(nm)].idx_q] = v
        pin.framesForwardKinematics(m, d, q)
        w = d.oMf[fid]
        r = w.rotation
        p = w.translation + r @ np.array([0.19557, 0.0, 0.0])
        out.append(np.concatenate([p, r[:, 0], r[:, 1], [row[6] / -1.57]]))
    return np.array(out)


def test_the_hand_frame_and_open_fraction_match_a_real_spot_state():
    """The packaged URDF at the logged joint angles puts arm_link_wr1 where the robot reported it,
    and fte's stored end effector (the hand) and gripper value are the robot's own numbers."""
    from fte.robot import load_robot, robot_conventions, spot_arm_options, stored_ee_states

    m, d = _urdf()
    q = pin.neutral(m)
    for nm, v in SPOT_STATE_Q.items():
        q[m.joints[m.getJointId(nm)].idx_q] = v
    pin.framesForwardKinematics(m, d, q)
    w = d.oMf[m.getFrameId("arm_link_wr1")]
    np.testing.assert_allclose(w.translation, SPOT_STATE_WR1[0], atol=1e-6)
    assert (Rotation.from_matrix(w.rotation).inv() * Rotation.from_quat(SPOT_STATE_WR1[1])).magnitude() < 1e-6

    robot = load_robot(spot_arm_options(gripper_map=(-0.8, 0.0)))
    conv = robot_conventions(robot)
    assert (conv.frame, conv.ee_frame, conv.gripper) == ("body", "hand", "open_fraction")
    joints = np.array([[SPOT_STATE_Q[n] for n in ("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1",
                                                  "arm_f1x")]])
    p, quat, g = stored_ee_states(robot, conv, joints)
    np.testing.assert_allclose(p[0], SPOT_STATE_HAND[0], atol=2e-6)
    assert (Rotation.from_quat(quat[0]).inv() * Rotation.from_quat(SPOT_STATE_HAND[1])).magnitude() < 1e-6
    assert g[0] == pytest.approx(SPOT_STATE_OPEN_PERCENT / 100, abs=1e-4)


@pytest.mark.parametrize("preset", ["identity", "spot_arm", "panda"])
def test_conventions_round_trip_poses_objects_and_gripper(preset):
    """to_file then from_file gives back fte's poses, object poses and gripper values, for every
    robot the project ships; stored gripper values are the open fraction only where declared."""
    rng = np.random.default_rng(3)
    if preset == "identity":
        conv = FTE_CONVENTIONS
    else:
        from fte.robot import load_robot, robot_conventions, robot_preset

        try:
            conv = robot_conventions(load_robot(robot_preset(preset)))
        except Exception as e:  # panda needs example-robot-data (in the test extra)
            pytest.skip(str(e))
    pos = rng.normal(0, 0.3, (4, 25, 3))
    quat = Rotation.random(100, random_state=1).as_quat().reshape(4, 25, 4)
    p2, q2 = conv.poses_from_file(*conv.poses_to_file(pos, quat))
    np.testing.assert_allclose(p2, pos, atol=1e-12)
    ang = (Rotation.from_quat(q2.reshape(-1, 4)).inv() * Rotation.from_quat(quat.reshape(-1, 4))).magnitude()
    assert ang.max() < 1e-9
    obj = np.concatenate([pos[0], quat[0]], axis=1)
    o2 = conv.objects_from_file(conv.objects_to_file(obj))
    np.testing.assert_allclose(o2[:, :3], obj[:, :3], atol=1e-12)
    g = np.linspace(0, 1, 11)
    np.testing.assert_allclose(conv.gripper_from_file(conv.gripper_to_file(g)), g, atol=1e-12)
    stored = conv.gripper_to_file(g)
    assert (np.all(np.diff(stored) < 0) if conv.gripper == "open_fraction" else np.array_equal(stored, g))
    # the record a file keeps gives the same conversion back
    back = Conventions.from_attrs(conv.attrs())
    np.testing.assert_allclose(back.poses_to_file(pos, quat)[0], conv.poses_to_file(pos, quat)[0], atol=1e-11)


def test_a_recording_without_fte_attributes_is_read_in_the_robots_conventions(tmp_path):
    """An expert as the authors' recorder writes it (hand pose in body, open fraction, no fte
    attributes) reads into the same demo as the example's own: the task's robot decides."""
    from fte.config import load_config
    from fte.examples import example_task, write_example
    from fte.task.robot import load_expert

    task = write_example("push-pick-place", tmp_path / "ex", scene_assets=False)
    with h5py.File(tmp_path / "ex" / "expert.h5", "a") as f:
        for k in [k for k in f["data"].attrs if k.startswith("fte_")]:
            del f["data"].attrs[k]
        g = f["data/demo_0/obs/gripper"][:, 0]
        assert g.max() == pytest.approx(0.8 / 1.57, abs=1e-6) and g.min() == 0.0  # 1 = open
    cfg = load_config(task)
    d = load_expert(cfg)
    _, e = example_task("push-pick-place", tmp_path / "ex")
    np.testing.assert_allclose(d.pos, e.pos, atol=1e-6)
    np.testing.assert_allclose(d.gripper, e.gripper, atol=1e-6)
    assert (Rotation.from_quat(d.quat_xyzw).inv() * Rotation.from_quat(e.quat_xyzw)).magnitude().max() < 1e-5


@pytest.fixture(scope="module")
def spot_run(tmp_path_factory):
    """push-pick-place as the README writes it, 2 demos, with demos.h5 images too."""
    import yaml

    from fte.examples import write_example

    root = tmp_path_factory.mktemp("spot")
    task = write_example("push-pick-place", root / "ex", scene_assets=False)
    cfg = yaml.safe_load(task.read_text())
    cfg["output"]["h5_images"] = True
    task.write_text(yaml.safe_dump(cfg, sort_keys=False))
    out = root / "out"
    assert main(["synth", str(task), "--out", str(out), "--num-demos", "2", "--no-plots", "--no-report",
                 "--quiet"]) == 0
    return out


def _zarr(out):
    import zarr

    return zarr.open_group(str(out / "dataset.zarr"), mode="r")


def test_ee_states_are_the_hand_pose_the_robot_reports(spot_run):
    """lowdim_ee_states rebuilt from lowdim_joint_states by pinocchio (the hand in body, rot6d
    columns, the open fraction of arm_f1x) to 1e-5, as the authors' rollout builds them."""
    z = _zarr(spot_run)
    ee, js = z["data/lowdim_ee_states"][:], z["data/lowdim_joint_states"][:]
    assert js.shape[1] == 7 and list(z["data/lowdim_joint_states"].attrs["names"])[-1] == "arm_f1x"
    ref = _pin_hand_states(js.astype(np.float64))
    np.testing.assert_allclose(ee, ref, atol=1e-5)
    assert 0.0 <= ee[:, 9].min() and ee[:, 9].max() <= 1.0 and ee[:, 9].max() > 0.4  # opens: 1 = open


def test_actions_applied_as_the_spot_controller_does_give_the_next_state(spot_run):
    """p + dp (body frame), R_curr @ R_rel (Gram-Schmidt of the rot6d columns), the absolute gripper:
    each stored action takes the stored state to the next one."""
    z = _zarr(spot_run)
    ee, act, ends = z["data/lowdim_ee_states"][:], z["data/action"][:], z["meta/episode_ends"][:]

    def rot6d_to_matrix(r6):  # as the controller's utils do: columns b1, b2, b1 x b2
        b1 = r6[:3] / np.linalg.norm(r6[:3])
        a2 = r6[3:] - np.dot(b1, r6[3:]) * b1
        b2 = a2 / np.linalg.norm(a2)
        return np.column_stack((b1, b2, np.cross(b1, b2)))

    start = 0
    worst_p = worst_r = 0.0
    for end in ends:
        for t in range(start, end - 1):
            r_cur = rot6d_to_matrix(ee[t, 3:9].astype(np.float64))
            r_cmd = r_cur @ rot6d_to_matrix(act[t, 3:9].astype(np.float64))
            worst_p = max(worst_p, np.abs(ee[t, :3] + act[t, :3] - ee[t + 1, :3]).max())
            worst_r = max(worst_r, np.abs(np.concatenate([r_cmd[:, 0], r_cmd[:, 1]]) - ee[t + 1, 3:9]).max())
            assert act[t, 9] == ee[t + 1, 9]
        start = end
    assert worst_p < 1e-5 and worst_r < 1e-5


def test_the_zarr_is_what_the_authors_training_config_reads(spot_run):
    """The contract of SpotZarrImageDataset with push_pick_place_task.yaml: data/action (T, 10)
    float32, data/lowdim_<key> for each low-dim key with shape_meta's width, data/rgb_<key> (T, H,
    W, 3) uint8 whose (3, H, W) is shape_meta's, meta/episode_ends int64 cumulative to T, every
    episode at least as long as its sampler needs nothing more (it pads)."""
    z = _zarr(spot_run)
    act = z["data/action"]
    t_n = act.shape[0]
    assert act.dtype == np.float32 and act.shape == (t_n, SHAPE_META["action"]["shape"][0])
    for k in LOWDIM_KEYS:
        a = z[f"data/lowdim_{k}"]
        assert a.dtype == np.float32 and a.shape == (t_n, SHAPE_META["obs"][k]["shape"][0])
    for k in RGB_KEYS:
        a = z[f"data/rgb_{k}"]
        assert a.dtype == np.uint8 and a.shape[0] == t_n and a.shape[-1] == 3
        assert [a.shape[3], a.shape[1], a.shape[2]] == SHAPE_META["obs"][k]["shape"]
    ends = z["meta/episode_ends"][:]
    assert ends.dtype == np.int64 and ends[-1] == t_n and np.all(np.diff(np.r_[0, ends]) > 0)
    assert HORIZON >= N_OBS + N_ACT - 1
    # the dataset's __getitem__: images /255 as (To, 3, H, W), low-dim float32 as (To, D)
    rgb = np.moveaxis(z["data/rgb_images_0"][0:N_OBS].astype(np.float32) / 255.0, -1, 1)
    assert rgb.shape == (N_OBS, 3, 240, 320) and 0.0 <= rgb.min() and rgb.max() <= 1.0


def test_images_are_bgr_in_the_zarr_and_demos_h5_and_rgb_in_lerobot(spot_run):
    """The zarr's and demos.h5's frames are the LeRobot video's frames (decoded by PyAV as RGB) with
    the channels reversed, and every file says so."""
    import av

    z = _zarr(spot_run)
    assert z.attrs["fte"]["channel_order"] == "bgr"
    zf = z["data/rgb_images_0"][:]
    with h5py.File(spot_run / "demos.h5", "r") as f:
        assert f["data"].attrs["fte_channel_order"] == "bgr"
        n0 = f["data/demo_0/obs/eef_pos"].shape[0]
        np.testing.assert_array_equal(f["data/demo_0/obs/images_0"][()], zf[:n0])
    meta = json.loads((spot_run / "lerobot" / "meta" / "fte.json").read_text())
    assert meta["channel_order"] == "rgb"
    cam0 = meta["cameras"][meta["camera_keys"].index("images_0")]  # the camera stored as images_0
    video = spot_run / "lerobot" / "videos" / f"observation.images.{cam0}" / "chunk-000" / "file-000.mp4"
    with av.open(str(video)) as c:
        frames = np.stack([fr.to_ndarray(format="rgb24") for fr in c.decode(video=0)])[:n0]

    def psnr(a, b):
        mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
        return 10 * np.log10(255.0 ** 2 / max(mse, 1e-12))

    as_rgb = zf[:n0][..., ::-1]
    assert psnr(as_rgb, frames) > 30.0 and psnr(as_rgb, frames) > psnr(zf[:n0], frames) + 3.0


def test_every_file_records_the_spot_conventions(spot_run):
    with h5py.File(spot_run / "demos.h5", "r") as f:
        a = f["data"].attrs
        assert (a["fte_frame"], a["fte_ee_frame"], a["fte_gripper"]) == ("body", "hand", "open_fraction")
    z = _zarr(spot_run)
    rec = z.attrs["fte_conventions"]
    assert (rec["frame"], rec["ee_frame"], rec["gripper"]) == ("body", "hand", "open_fraction")
    meta = json.loads((spot_run / "lerobot" / "meta" / "fte.json").read_text())
    assert meta["conventions"]["ee_frame"] == "hand"
