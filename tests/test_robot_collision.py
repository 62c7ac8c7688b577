"""Arm collision points: posed against pinocchio's geometry placements; densities against
DensityField.density (a different kernel) with per-segment exclusions and per-demo object poses."""

import numpy as np
import pytest

from fte.motion.avoid import AvoidContext
from fte.robot import (
    arm_collisions,
    arm_collisions_from_density,
    collision_points,
    load_robot,
    posed_collision_points,
    spot_arm_options,
    tool_poses,
)
from fte.robot.meshes import load_meshes
from fte.scene.density import DensityField, build_density_index

pin = pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def spot():
    return load_robot(spot_arm_options())


def test_points_are_deterministic_and_on_every_collision_link(spot):
    a = collision_points(spot, 300, seed=3)
    b = collision_points(spot, 300, seed=3)
    np.testing.assert_array_equal(a.local, b.local)
    assert a.n == 300 and set(a.link) == set(range(len(a.link_names)))
    assert "arm_link_sh1" not in a.link_names  # it has no collision geometry
    c = collision_points(spot, 300, seed=4)
    assert not np.allclose(a.local, c.local)


def test_posed_points_match_pinocchio_geometry_placements(spot):
    cp = collision_points(spot, 200, seed=0)
    meshes = load_meshes(spot, "collision")
    gm = pin.buildGeomFromUrdf(spot.model, str(spot.urdf), pin.GeometryType.COLLISION,
                               package_dirs=list(spot.package_dirs))
    gd = gm.createData()
    d = spot.model.createData()
    # recover each point's mesh-frame coordinates via its own mesh (point -> nearest triangle plane)
    rng = np.random.default_rng(0)
    q = rng.uniform(spot.lower, spot.upper, size=(2, 3, spot.n))
    g = rng.uniform(0, 1, (2, 3))
    P = posed_collision_points(spot, cp, q, g)
    assert P.shape == (2, 3, 200, 3)
    # mesh index of each point: the mesh of its joint whose surface is closest
    names = [m.name for m in meshes]
    for i in range(2):
        for k in range(3):
            qf = spot.full_q(q[i, k], g[i, k])
            pin.forwardKinematics(spot.model, d, qf)
            pin.updateGeometryPlacements(spot.model, d, gm, gd)
            for p in range(0, 200, 7):
                j = cp.joint[p]
                cands = [gi for gi, o in enumerate(gm.geometryObjects) if o.parentJoint == j]
                # the point in each candidate's mesh frame, posed by pinocchio's oMg
                best = None
                for gi in cands:
                    o = gm.geometryObjects[gi]
                    local = o.placement.actInv(cp.local[p])
                    world = spot.task_from_base @ np.r_[gd.oMg[gi].act(local), 1.0]
                    best = world[:3] if best is None else best
                    np.testing.assert_allclose(world[:3], best, atol=1e-9)  # every mesh of the joint agrees
                np.testing.assert_allclose(P[i, k, p], best, atol=1e-9)
    assert len(names) == len(gm.geometryObjects)


def _field_and_context(spot, q):
    """A static blob at the arm's elbow in demo 0 and a movable 'box' layer posed per demo."""
    cp = collision_points(spot, 256, seed=1)
    pts = posed_collision_points(spot, cp, q)
    elbow = pts[0, 5, np.flatnonzero(np.array(cp.link_names)[cp.link] == "arm_link_el0")[0]]
    blob = (elbow[None] + np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, 1)), np.full((1, 3), 0.03), np.ones(1))
    box = (np.zeros((1, 3)), np.tile([1.0, 0, 0, 0], (1, 1)), np.full((1, 3), 0.02), np.ones(1))
    field = DensityField.from_layers({"static": build_density_index(blob), "box": build_density_index(box)})
    N = q.shape[0]
    # the box sits at the tool of demo 1 at sample 2 (segment 0) and sample 8 (segment 1), far for the others
    tp = tool_poses(spot, q)
    poses = np.tile(np.eye(4), (N, 1, 1))
    poses[:, :3, 3] = [5.0, 5.0, 5.0]
    poses[1, :3, 3] = tp[1, 2, :3, 3]
    active = np.array([[True, True], [True, False]])  # segment 1 excludes the box
    ctx = AvoidContext(field, {"box": poses}, active, np.ones(2, bool), power=1.0)
    return cp, ctx, field, poses


def test_arm_collisions_match_the_density_field_and_see_the_elbow(spot):
    rng = np.random.default_rng(2)
    N, T = 3, 10
    q = spot.rest_q + np.cumsum(rng.normal(0, 0.02, (N, T, spot.n)), axis=1)
    q[2] = spot.rest_q + 0.8  # demo 2 away from the blob
    q = np.clip(q, spot.lower, spot.upper)
    cp, ctx, field, poses = _field_and_context(spot, q)
    bounds = np.array([0, 5, T - 1])
    res = arm_collisions(spot, cp, q, None, ctx, bounds)
    # reference: DensityField.density per segment with its exclusions
    P = posed_collision_points(spot, cp, q)
    ref = np.empty((N, T))
    for k0, k1, excl in ((0, 5, ()), (5, T, ("box",))):
        sub = P[:, k0:k1].reshape(N, -1, 3)
        rho = field.density(sub, exclude=excl, poses={"box": poses}).reshape(N, k1 - k0, -1)
        ref[:, k0:k1] = rho.max(axis=2)
    np.testing.assert_allclose(res.rho, ref, rtol=1e-12, atol=1e-14)
    assert res.collided[0] and res.link_names[res.worst_link[0]] in ("arm_link_el0", "arm_link_el1", "arm_link_hr0")
    assert not res.collided[2]
    np.testing.assert_allclose(res.clearance, ctx.options.rho_th - res.rho.max(axis=1))
    # the box at demo 1's tool is seen in segment 0 only
    assert res.rho[1, 2] > 0.5
    # the generic callable path gives the same numbers for a segment without exclusions
    alt = arm_collisions_from_density(P[:, :5], lambda p: field.density(p, poses={"box": poses}), 0.3, cp)
    np.testing.assert_allclose(alt.rho, res.rho[:, :5], rtol=1e-12, atol=1e-14)


def _box_scene(centre, size=0.08):
    from fte.scene.objects import ObjectScene
    from fte.scene.procedural import box_gaussians

    g = box_gaussians((size, size, size), seed=0)
    g = type(g)(**{**{f: getattr(g, f) for f in g.__dataclass_fields__}, "means": (g.means + np.asarray(centre)).astype(g.means.dtype)})
    return ObjectScene(g, ())


def test_arm_field_has_the_margin_not_the_end_effector_radius():
    """A point 12 mm off a box face is in the end effector's (2 cm-inflated) field, not in the
    arm's (5 mm); a point on the face is in both."""
    from fte.joint_space import arm_obstacle_field
    from fte.plan import TaskPlan
    from fte.scene.layers import TaskScene, task_density_field

    obj = _box_scene([0.5, 0.0, 0.2])
    ee = task_density_field(obj, (), ee_radius_m=0.02)
    arm = arm_obstacle_field(TaskScene(obj, ee, ()), TaskPlan(), 0.005).field
    face, off = np.array([[0.54, 0.0, 0.2]]), np.array([[0.552, 0.0, 0.2]])
    th = TaskPlan().avoid.rho_th
    from fte.scene.obstacles import DEFAULT_POWER

    def rho(f, x):  # the field stores the power sum S; rho = S^(1/p) (fte.scene.obstacles)
        return f.density(x[None])[0, 0] ** (1.0 / DEFAULT_POWER)

    assert rho(ee, off) > th and rho(arm, off) < 0.2 * th
    assert rho(arm, face) > th and rho(ee, face) > th


def test_a_box_on_the_elbows_path_is_flagged_and_a_clear_path_is_not(spot):
    from fte.joint_space import arm_obstacle_field
    from fte.plan import TaskPlan
    from fte.scene.layers import TaskScene, task_density_field

    T = 12
    a = np.clip(spot.rest_q + np.array([0.6, -0.3, 0.4, 0, 0.2, 0, 0])[: spot.n], spot.lower, spot.upper)
    q = (spot.rest_q + np.linspace(0, 1, T)[:, None] * (a - spot.rest_q))[None]
    cp = collision_points(spot, 512, seed=0)
    P = posed_collision_points(spot, cp, q)
    el = np.flatnonzero(np.isin(np.array(cp.link_names)[cp.link], ["arm_link_el0", "arm_link_el1"]))
    elbow = P[0, T // 2, el].mean(axis=0)
    out = []
    for centre in (elbow, elbow + [0.0, 0.0, 2.0]):
        obj = _box_scene(centre, 0.04)
        sc = arm_obstacle_field(TaskScene(obj, task_density_field(obj, ()), ()), TaskPlan(), 0.005)
        ctx = AvoidContext(sc.field, {}, np.ones((1, len(sc.field.names)), bool), np.ones(1, bool))
        out.append(arm_collisions(spot, cp, q, None, ctx, np.array([0, T])))
    hit, clear = out
    assert hit.collided[0] and hit.link_names[hit.worst_link[0]] in ("arm_link_el0", "arm_link_el1", "arm_link_hr0")
    assert hit.rho[0, T // 2] > ctx.options.rho_th and hit.rho[0, 0] < hit.rho[0, T // 2]
    assert not clear.collided[0] and clear.rho_max[0] == 0.0
