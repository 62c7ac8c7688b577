"""Feasibility reasons on joint paths with closed-form speeds and accelerations."""

import numpy as np
import pytest

from fte.robot import (
    IKResult,
    check_feasibility,
    joint_speeds,
    load_robot,
    spot_arm_options,
)

pytest.importorskip("pinocchio")


def _ik(q, success=None):
    N, T = q.shape[:2]
    ok = np.ones((N, T), bool) if success is None else success
    z = np.zeros((N, T))
    return IKResult(q=q, success=ok, pos_err_m=z, rot_err_rad=z, iterations=np.zeros((N, T), np.int32))


def test_reasons_per_demo():
    r = load_robot(spot_arm_options(acceleration_limits=(50.0,) * 6))
    t = np.linspace(0.0, 2.0, 2001)
    w = 2 * np.pi
    q = np.tile(r.rest_q, (5, len(t), 1))
    # demo 1: joint 0 at amplitude 2 rad, omega 2 pi: speed 12.6 rad/s > 10 (and accel 79 > 50)
    q[1, :, 0] = r.rest_q[0] + 2.0 * np.sin(w * t)
    q[1, :, 0] = np.clip(q[1, :, 0], r.lower[0], r.upper[0])
    # demo 2: speed 0.3*2pi = 1.9 rad/s (fine) but accel 0.3*(2pi)^2*... : amplitude 0.3 at omega 4 pi
    q[2, :, 1] = r.rest_q[1] + 0.4 * np.sin(2 * w * t)  # speed 5.0 rad/s, accel 63 > 50
    # demo 3: beyond the upper limit of arm_el0 (pi)
    q[3, 1000:, 2] = r.upper[2] + 0.01
    ok = np.ones(q.shape[:2], bool)
    ok[4, 500] = False  # demo 4: IK failed once
    f = check_feasibility(r, _ik(q, ok), t)
    np.testing.assert_array_equal(f.velocity, [False, True, False, True, False])  # demo 3: the limit jump
    np.testing.assert_array_equal(f.acceleration, [False, True, True, True, False])
    np.testing.assert_array_equal(f.joint_limit, [False, False, False, True, False])
    np.testing.assert_array_equal(f.ik_failed, [False, False, False, False, True])
    np.testing.assert_array_equal(f.feasible, [True, False, False, False, False])
    np.testing.assert_allclose(f.max_speed_ratio[1], 2.0 * w / 10.0, rtol=1e-3)
    np.testing.assert_allclose(f.max_accel_ratio[2], 0.4 * (2 * w) ** 2 / 50.0, rtol=1e-3)
    sh = f.rejection_shares()
    assert sh["any"] == pytest.approx(0.8) and sh["ik_failed"] == pytest.approx(0.2)


def test_no_acceleration_check_without_limits_and_nonuniform_time():
    r = load_robot(spot_arm_options())
    t = np.cumsum(np.r_[0.0, np.random.default_rng(0).uniform(0.05, 0.15, 99)])
    q = np.tile(r.rest_q, (1, 100, 1))
    q[0, :, 3] = 0.01 * t ** 2  # speed 0.02 t, accel 0.02
    v, a = joint_speeds(q, t)
    np.testing.assert_allclose(v[0, :, 3], 0.01 * (t[1:] + t[:-1]), atol=1e-12)
    np.testing.assert_allclose(a[0, :, 3], 0.02, atol=1e-9)
    f = check_feasibility(r, _ik(q), t)
    assert f.feasible.all() and np.isnan(f.max_accel_ratio).all()
