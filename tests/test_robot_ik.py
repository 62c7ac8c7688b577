"""IK along demos: targets made by pinocchio's own forward kinematics from known joint paths."""

import numpy as np
import pytest

from fte.errors import FteError
from fte.io.teleop_h5 import TeleopH5Writer, read_teleop_h5
from fte.robot import load_robot, q0_from_demo, solve_ik, spot_arm_options
from fte.robot.ik import arm_q_of_demo

pin = pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def spot():
    return load_robot(spot_arm_options())


def pin_tool_poses(robot, q, g):
    """Task-frame fte tool poses by pinocchio (framesForwardKinematics), (T, 3) and (T, 4) xyzw."""
    from scipy.spatial.transform import Rotation

    m, d = robot.model, robot.model.createData()
    fid = m.getFrameId(robot.options.tool_frame)
    off = robot.options.tool_offset.matrix()
    P, Q = [], []
    for qi, gi in zip(q, g):
        qf = np.zeros(m.nq)
        qf[robot.arm_qidx] = qi
        qf[robot.gripper_qidx] = -1.57 + gi * 1.57
        pin.framesForwardKinematics(m, d, qf)
        M = robot.task_from_base @ d.oMf[fid].homogeneous @ off
        P.append(M[:3, 3])
        Q.append(Rotation.from_matrix(M[:3, :3]).as_quat())
    return np.array(P), np.array(Q)


def smooth_joint_path(robot, T=60, seed=0):
    """A smooth joint path around the rest pose, inside the limits."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, T)[:, None]
    amp = rng.uniform(-0.5, 0.5, robot.n)
    ph = rng.uniform(0, np.pi, robot.n)
    q = robot.rest_q + amp * np.sin(2 * np.pi * s * 0.7 + ph) - amp * np.sin(ph)
    return np.clip(q, robot.lower + 0.05, robot.upper - 0.05)


def test_ik_from_the_recorded_start_returns_the_recorded_joints(spot):
    qs = np.stack([smooth_joint_path(spot, seed=s) for s in range(4)])
    g = np.zeros(qs.shape[:2])
    PQ = [pin_tool_poses(spot, q, gi) for q, gi in zip(qs, g)]
    P, Q = np.stack([p for p, _ in PQ]), np.stack([q for _, q in PQ])
    res = solve_ik(spot, P, Q, qs[:, 0], g)
    assert res.success.all()
    assert res.pos_err_m.max() < 1e-5 and res.rot_err_rad.max() < 1e-4
    np.testing.assert_allclose(res.q, qs, atol=1e-5)


def test_ik_from_rest_reaches_every_pose_continuously(spot):
    qs = smooth_joint_path(spot, T=80, seed=7)
    P, Q = pin_tool_poses(spot, qs, np.zeros(len(qs)))
    res = solve_ik(spot, P, Q)  # from the rest pose
    assert res.q.shape == (1, 80, 6)
    assert res.success.all()
    assert res.pos_err_m.max() <= spot.tol_pos_m and res.rot_err_rad.max() <= spot.tol_rot_rad
    assert (res.q >= spot.lower).all() and (res.q <= spot.upper).all()
    # continuous: no step much larger than the recorded path's own steps (no branch flips)
    assert np.abs(np.diff(res.q[0], axis=0)).max() < 3 * np.abs(np.diff(qs, axis=0)).max() + 1e-3
    # the pose the joints give (by pinocchio) is the target
    P2, Q2 = pin_tool_poses(spot, res.q[0], np.zeros(len(qs)))
    assert np.linalg.norm(P2 - P, axis=1).max() <= spot.tol_pos_m


def test_unreachable_samples_fail_and_stay_within_limits(spot):
    qs = smooth_joint_path(spot, T=30, seed=3)
    P, Q = pin_tool_poses(spot, qs, np.zeros(30))
    P = P.copy()
    P[15:20] += [2.0, 0.0, 0.0]  # 2 m out of reach
    res = solve_ik(spot, P, Q, qs[0])
    assert not res.success[0, 15:20].any()
    assert res.success[0, :15].all() and res.success[0, 22:].all()
    assert (res.q >= spot.lower - 1e-12).all() and (res.q <= spot.upper + 1e-12).all()


def test_expert_arm_q_round_trip(spot, tmp_path):
    """An expert file written with known joints (Spot's 7-column arm_q) gives its joints back."""
    q = smooth_joint_path(spot, T=50, seed=11)
    g = np.clip(np.linspace(-0.5, 1.5, 50), 0, 1)
    P, Q = pin_tool_poses(spot, q, g)
    grip_joint = -1.57 + g * 1.57
    arm_q = np.c_[q, grip_joint]
    names = spot.arm_joints + ("arm_f1x",)
    path = tmp_path / "expert.h5"
    with TeleopH5Writer(path, joint_names=names) as w:
        w.add_demo(0, np.arange(50) / 10.0, P, Q, g, joints=arm_q)
    demo = read_teleop_h5(path)
    assert demo.arm_q.shape == (50, 7) and demo.arm_joint_names == names
    q0 = q0_from_demo(spot, demo)
    np.testing.assert_allclose(q0, q[0], atol=1e-6)
    res = solve_ik(spot, demo.pos, demo.quat_xyzw, q0, demo.gripper)
    assert res.success.all()
    np.testing.assert_allclose(res.q[0], arm_q_of_demo(spot, demo), atol=2e-5)
    np.testing.assert_allclose(res.q[0], q, atol=2e-5)


def test_arm_q_of_the_wrong_width_is_an_error(spot, tmp_path):
    path = tmp_path / "bad.h5"
    with TeleopH5Writer(path) as w:
        w.add_demo(0, np.arange(5) / 10.0, np.zeros((5, 3)), np.tile([0, 0, 0, 1.0], (5, 1)), np.zeros(5),
                   joints=np.zeros((5, 4)))
    demo = read_teleop_h5(path)
    with pytest.raises(FteError, match=r"bad\.h5\[demo_0\]: arm_q: 4 columns; expected 6 .* or 7"):
        q0_from_demo(spot, demo)


def test_panda_ik_redundant_arm():
    try:
        from fte.robot import panda_options

        r = load_robot(panda_options())
    except FteError as e:
        pytest.skip(f"example-robot-data is not installed ({e})")
    from scipy.spatial.transform import Rotation

    m, d = r.model, r.model.createData()
    fid = m.getFrameId("panda_hand_tcp")
    qs = smooth_joint_path(r, T=40, seed=5)
    P, Q = [], []
    for qi in qs:
        qf = r.full_q(qi, 0.0)
        pin.framesForwardKinematics(m, d, qf)
        P.append(d.oMf[fid].translation.copy())
        Q.append(Rotation.from_matrix(d.oMf[fid].rotation).as_quat())
    res = solve_ik(r, np.array(P), np.array(Q), qs[0])
    assert res.success.all()
    assert np.abs(np.diff(res.q[0], axis=0)).max() < 0.2
