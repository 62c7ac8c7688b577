"""The hand in the obstacle coupling: its points against pinocchio's posed collision geometry, and a
rollout whose tool point passes an obstacle that its hand would hit, checked with DensityField.density
(a different kernel) on the hand's points posed in numpy."""

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from fte.gaussians import GaussianScene
from fte.motion.avoid import AvoidOptions, HandBody, rollout_avoid
from fte.motion.dmp import fit_dmp, forcing_transform
from fte.robot import hand_body, hand_joints, load_robot, spot_arm_options
from fte.scene.density import DensityField, build_density_index

pin = pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def spot():
    return load_robot(spot_arm_options())


def _pinocchio_surface(robot, gripper, joints, n=200_000, seed=1):
    """Dense area-weighted samples of the collision meshes of ``joints``, posed by pinocchio, in the
    tool frame (pinocchio's frame placement of the tool times fte's tool offset)."""
    gm = pin.buildGeomFromUrdf(robot.model, str(robot.urdf), pin.GeometryType.COLLISION,
                               package_dirs=list(robot.package_dirs))
    d, gd = robot.model.createData(), gm.createData()
    qf = robot.full_q(robot.rest_q, gripper)
    pin.forwardKinematics(robot.model, d, qf)
    pin.updateGeometryPlacements(robot.model, d, gm, gd)
    pin.updateFramePlacements(robot.model, d)
    tool = d.oMf[robot.model.getFrameId(robot.options.tool_frame)].homogeneous @ robot.options.tool_offset.matrix()
    inv = np.linalg.inv(tool)
    tris = []
    for o, M in zip(gm.geometryObjects, gd.oMg):
        if o.parentJoint not in joints:
            continue
        g = o.geometry
        v = np.array(g.vertices()) @ M.rotation.T + M.translation
        f = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))])
        tris.append(v[f])
    t = np.concatenate(tris)
    area = 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    k = rng.choice(len(t), n, p=area / area.sum())
    u, w = rng.random(n), rng.random(n)
    flip = u + w > 1
    u[flip], w[flip] = 1 - u[flip], 1 - w[flip]
    p = t[k, 0] + u[:, None] * (t[k, 1] - t[k, 0]) + w[:, None] * (t[k, 2] - t[k, 0])
    return p @ inv[:3, :3].T + inv[:3, 3]


def test_hand_points_lie_on_the_hand_as_pinocchio_poses_it(spot):
    joints = set(hand_joints(spot).tolist())
    assert {spot.model.names[j] for j in joints} == {"arm_wr1", "arm_f1x"}  # the wrist roll and the jaw
    h = hand_body(spot, spacing_m=0.03, inset_m=0.0)
    assert h.points.shape[0] == 3 and 20 <= h.n <= 80
    np.testing.assert_array_equal(h.points[:, 0], 0.0)  # row 0: the tool point
    for s, g in enumerate(h.gripper):
        ref = cKDTree(_pinocchio_surface(spot, g, joints))
        d, _ = ref.query(h.points[s, 1:])
        assert d.max() < 3e-3, (g, d.max())  # on the surface (dense samples ~1 mm apart)
        # Every part of the hand is near a kept point (the subset covers it, at the open gripper).
        if g == 0.0:
            cover, _ = cKDTree(h.points[s]).query(ref.data[::50])
            assert cover.max() < 0.03 + 3e-3
    # The open jaw reaches far along the closing axis (tool y), the closed one does not.
    assert h.points[0, :, 1].max() > h.points[2, :, 1].max() + 0.05


def test_inset_points_sit_inside_the_surface(spot):
    joints = set(hand_joints(spot).tolist())
    h = hand_body(spot, spacing_m=0.03, inset_m=0.01)
    d, _ = cKDTree(_pinocchio_surface(spot, 1.0, joints)).query(h.points[2, 1:])
    # Off the surface by at most the inset (less near edges and in the thin jaw, where another face
    # is closer), and clearly off it for most points.
    assert d.max() < 0.01 + 1.5e-3 and np.median(d) > 0.004 and (d > 0.009).mean() > 0.25


def _wall(x_lo, x_hi, y0, z_lo, z_hi, step=0.01):
    """Gaussians on the plane y = y0, x_lo <= x < x_hi, z_lo <= z < z_hi, 1 cm apart."""
    xs, zs = np.meshgrid(np.arange(x_lo, x_hi, step), np.arange(z_lo, z_hi, step), indexing="ij")
    pts = np.stack([xs.ravel(), np.full(xs.size, y0), zs.ravel()], 1)
    n = len(pts)
    return GaussianScene(means=pts.astype(np.float32), quats_wxyz=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                         scales=np.full((n, 3), 0.006, np.float32), opacities=np.full(n, 0.9, np.float32),
                         sh=np.zeros((n, 1, 3), np.float32))


def test_coupling_keeps_the_hand_clear_where_the_tool_point_passes():
    # A straight move along x at y = 0 past a wall of Gaussians in the plane y = 0.1 (x 0.2..0.4).
    # The tool point passes 10 cm from it; a "hand" reaching 9 cm along +y does not.
    t = np.linspace(0.0, 2.0, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    y = np.stack([0.6 * s, np.zeros_like(s), np.full_like(s, 0.2)], 1)
    dmp = fit_dmp(t, y)
    wall = _wall(0.2, 0.4, 0.1, 0.0, 0.4)
    field = DensityField.from_layers({"static": build_density_index(wall)})
    pa = field.pose_array({})
    active = np.array([True])
    n = 3
    y0 = np.tile(y[0], (n, 1))
    g = y[-1] + np.array([[0.0, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, -0.01, 0.0]])
    v0 = np.zeros((n, 3))
    S = forcing_transform(dmp.y0, dmp.g, y0, g, "similarity")
    # The hand: the tool point and points along +y up to 9 cm, at one opening.
    pts = np.concatenate([np.zeros((1, 3)), np.stack([np.zeros(6), np.linspace(0.015, 0.09, 6), np.zeros(6)], 1)])
    hand = HandBody(points=pts[None], gripper=np.array([0.0]))
    rot = np.broadcast_to(np.eye(3), (n, len(t), 3, 3)).copy()
    o = AvoidOptions(rho_th=0.3)

    def hand_density(pos):
        world = pos[:, :, None, :] + pts[None, None]  # identity orientation
        return field.density(world.reshape(-1, 3)).reshape(world.shape[:3]).max(axis=2)

    y_off, _, _ = rollout_avoid(dmp, y0, g, v0, S, field, pa, active, o)
    y_on, _, rho = rollout_avoid(dmp, y0, g, v0, S, field, pa, active, o, hand=hand, hand_rot=rot,
                                 gripper=np.zeros(len(t)))
    assert hand_density(y_off).max() > 0.3  # the tool point's coupling leaves the hand in the wall
    assert field.density(y_off.reshape(-1, 3)).max() < 0.05  # ... while the tool point is clear
    assert hand_density(y_on).max() < 0.3  # with the hand in the coupling, it stays clear
    np.testing.assert_allclose(rho, hand_density(y_on), atol=1e-9)  # the kernel reports the hand's density
    np.testing.assert_allclose(y_on[:, -1], g, atol=2e-3)  # and the goals are still reached

    # Skipping layers out of the hand's reach changes nothing (the same rollout with no culling).
    class NoCull(DensityField):
        def layer_boxes(self):
            b = np.empty((len(self.names), 2, 3))
            b[:, 0], b[:, 1] = -np.inf, np.inf
            return b

    nc = NoCull(**{f: getattr(field, f) for f in field.__dataclass_fields__})
    y_nc, _, _ = rollout_avoid(dmp, y0, g, v0, S, nc, pa, active, o, hand=hand, hand_rot=rot,
                               gripper=np.zeros(len(t)))
    np.testing.assert_array_equal(y_nc, y_on)


def test_hand_orientation_follows_the_rotations():
    # The same hand turned by a half turn about z points along -y: away from the wall, no deflection
    # (and the tool point alone stays out of reach of the wall, so both are the nominal rollout).
    t = np.linspace(0.0, 2.0, 201)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    y = np.stack([0.6 * s, np.zeros_like(s), np.full_like(s, 0.2)], 1)
    dmp = fit_dmp(t, y)
    field = DensityField.from_layers({"static": build_density_index(_wall(0.2, 0.4, 0.1, 0.0, 0.4))})
    pts = np.concatenate([np.zeros((1, 3)), np.stack([np.zeros(6), np.linspace(0.015, 0.09, 6), np.zeros(6)], 1)])
    hand = HandBody(points=pts[None], gripper=np.array([0.0]))
    y0, g, v0 = y[:1].copy(), y[-1:].copy(), np.zeros((1, 3))
    S = forcing_transform(dmp.y0, dmp.g, y0, g, "similarity")
    turned = np.broadcast_to(Rotation.from_euler("z", 180, degrees=True).as_matrix(), (1, len(t), 3, 3)).copy()
    args = (dmp, y0, g, v0, S, field, field.pose_array({}), np.array([True]), AvoidOptions())
    plain, _, _ = rollout_avoid(*args)
    away, _, _ = rollout_avoid(*args, hand=hand, hand_rot=turned, gripper=np.zeros(len(t)))
    np.testing.assert_allclose(away, plain, atol=1e-12)


def test_hand_body_rejects_bad_shapes():
    with pytest.raises(ValueError, match="HandBody"):
        HandBody(points=np.zeros((2, 3, 3)), gripper=np.array([0.0]))
