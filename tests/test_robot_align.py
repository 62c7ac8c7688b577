"""ICP of a splat of the robot, moved by a known Sim(3), to the robot's surface points."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.robot import (
    load_robot,
    posed_robot_gaussians,
    robot_surface_points,
    spot_arm_options,
)
from fte.robot.surface import robot_surface
from fte.scene.align import align_scene
from fte.scene.transform import Sim3, transform_scene

pytest.importorskip("pinocchio")


def test_icp_recovers_a_known_sim3_of_a_robot_splat():
    r = load_robot(spot_arm_options())
    q = np.array([0.3, -1.0, 1.6, 0.4, 0.7, 1.0])
    # a capture's Gaussians lie on the surface: the discs without their inset
    splat = posed_robot_gaussians(r, q, 0.3, surface=robot_surface(r, spacing_m=0.006, seed=5, inset_ratio=0.0))
    true = Sim3(0.7, Rotation.from_rotvec([0.3, -0.2, 0.9]).as_matrix(), np.array([0.4, -1.2, 0.3]))
    capture = transform_scene(splat, true.inverse())  # the capture frame: robot frame moved by true^-1
    target = robot_surface_points(r, q, 0.3, n_points=15_000, seed=1)
    assert target.shape == (15_000, 3)
    res = align_scene(capture, target, with_scale=True)  # from align's own coarse search
    est = res.transform
    assert est.scale == pytest.approx(0.7, rel=5e-3)
    ang = Rotation.from_matrix(est.rotation @ true.rotation.T).magnitude()
    assert np.rad2deg(ang) < 0.5
    # the recovered transform puts the splat where the robot is, to about a millimetre
    moved = est.apply(capture.means.astype(np.float64))
    np.testing.assert_allclose(moved.mean(0), splat.means.astype(np.float64).mean(0), atol=2e-3)
    np.testing.assert_allclose(est.translation, true.translation, atol=3e-3)
    assert res.rmse_m < 5e-3  # nearest-neighbour spacing of two independent samplings


def test_surface_points_follow_the_configuration():
    r = load_robot(spot_arm_options())
    a = robot_surface_points(r, r.rest_q, n_points=500, seed=0, frame="base")
    b = robot_surface_points(r, r.rest_q + 0.3, n_points=500, seed=0, frame="base")
    t = robot_surface_points(r, r.rest_q, n_points=500, seed=0)
    np.testing.assert_allclose(t, a + r.task_from_base[:3, 3], atol=1e-12)  # the base is only translated
    assert np.linalg.norm(a - b, axis=1).max() > 0.1
