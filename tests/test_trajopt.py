"""The demo-anchored trajectory-optimisation baseline (1001 DEMOS style)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.optimize import approx_fprime
from scipy.spatial.transform import Rotation

from fte.baselines.trajopt import (
    OrientationProblem,
    PositionProblem,
    TrajOptOptions,
    obstacle_rho,
    spline_basis,
    synthesize_trajopt,
)
from fte.config import config_from_dict
from fte.demo import make_demo
from fte.errors import FteError
from fte.examples import get_example
from fte.gaussians import GaussianScene
from fte.io.teleop_h5 import TeleopH5Writer, read_teleop_h5
from fte.motion.avoid import AvoidContext
from fte.motion.perturb import goals_from_perturbations, sample_perturbations
from fte.motion.segment import segment
from fte.motion.skill import Goals, fit
from fte.rotations import geodesic_angle
from fte.scene.density import DensityField
from fte.scene.obstacles import obstacle_index
from fte.task import perturb_spec, plan_task

N_DEMOS = 8


# -- fixtures ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ppp():
    ex = get_example("push-pick-place")
    cfg = config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    goals = goals_from_perturbations(m, perturb_spec(cfg), sample_perturbations(perturb_spec(cfg), m.n_segments, N_DEMOS, 0))
    return m, goals


@pytest.fixture(scope="module")
def ppp_batch(ppp):
    m, goals = ppp
    return synthesize_trajopt(m, goals)


def _scene(means, scale=0.004, opacity=0.9):
    n = len(means)
    return GaussianScene(means=np.asarray(means, np.float32),
                         quats_wxyz=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                         scales=np.full((n, 3), scale, np.float32), opacities=np.full(n, opacity, np.float32),
                         sh=np.zeros((n, 1, 3), np.float32))


def _solid_pillar(center=(0.5, 0.06), radius=0.03, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    r = radius * np.sqrt(rng.uniform(0, 1, n))
    th = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.0, 0.35, n)
    return _scene(np.stack([center[0] + r * np.cos(th), center[1] + r * np.sin(th), z], 1))


@pytest.fixture(scope="module")
def pillar_field():
    return DensityField.from_layers({"static": obstacle_index(_solid_pillar())})


def _line_demo():
    # A 3 s minimum-jerk stroke along x at z = 0.2, tool pointing down.
    t = np.arange(0, 3.0001, 1 / 30)
    s = t / 3
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = np.stack([0.3 + 0.4 * mj, 0 * mj, 0.2 + 0 * mj], 1)
    return make_demo(t, pos, np.tile([1.0, 0, 0, 0], (len(t), 1)), np.zeros(len(t)))


def _fd(fun, x, eps=1e-6):
    """Central differences of a scalar function of an (n, 3) array."""
    g = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        xp, xm = x.copy(), x.copy()
        xp[idx] += eps
        xm[idx] -= eps
        g[idx] = (fun(xp) - fun(xm)) / (2 * eps)
    return g


# -- the batch on push-pick-place ----------------------------------------------------------------


def test_every_segment_reaches_its_goal(ppp, ppp_batch):
    m, goals = ppp
    b = ppp_batch
    ends = b.bounds[1:]
    err = np.linalg.norm(b.pos[:, ends] - goals.pos, axis=2)
    assert err.max() < 2e-3
    ang = np.degrees(geodesic_angle(b.quat_xyzw[:, ends].reshape(-1, 4), goals.quat_xyzw.reshape(-1, 4)))
    assert ang.max() < 1e-3
    # Each demo starts at its own start pose.
    np.testing.assert_allclose(b.pos[:, 0], goals.start_pos, atol=1e-12)
    assert np.degrees(geodesic_angle(b.quat_xyzw[:, 0], goals.start_quat_xyzw)).max() < 1e-6


def test_same_schema_as_the_dmp_rollout(ppp, ppp_batch):
    m, goals = ppp
    b, r = ppp_batch, m.rollout(goals)
    assert b.pos.shape == r.pos.shape and b.quat_xyzw.shape == r.quat_xyzw.shape
    np.testing.assert_array_equal(b.bounds, r.bounds)
    np.testing.assert_array_equal(b.t, r.t)
    np.testing.assert_array_equal(b.gripper, r.gripper)
    np.testing.assert_allclose(np.linalg.norm(b.quat_xyzw, axis=2), 1.0, atol=1e-12)
    # Sign-continuous quaternions, as the rollout's.
    assert np.all(np.einsum("ntj,ntj->nt", b.quat_xyzw[:, 1:], b.quat_xyzw[:, :-1]) > 0)
    assert b.goals is goals


def test_costs_decrease_and_extras(ppp_batch):
    ex = ppp_batch.extras
    for k in ("opt_time_s", "opt_cost_initial", "opt_cost_final", "opt_iterations", "opt_converged"):
        assert ex[k].shape == (N_DEMOS,)
    assert np.all(ex["opt_cost_final"] < ex["opt_cost_initial"])
    assert np.all(ex["opt_time_s"] > 0) and np.all(ex["opt_iterations"] > 0)
    assert ex["opt_converged"].all()
    assert "rho" not in ex  # no collision metric without an avoid context


def test_motion_stays_smooth(ppp, ppp_batch):
    # The funnel spreads the start offsets: accelerations stay of the expert's order.
    m, _ = ppp
    b = ppp_batch
    acc = np.gradient(np.gradient(b.pos, b.t[0], axis=1), b.t[0], axis=1)
    d = m.demo
    acc_e = np.gradient(np.gradient(d.pos, d.t, axis=0), d.t, axis=0)
    assert np.linalg.norm(acc, axis=2).max() < 3.0 * np.linalg.norm(acc_e, axis=1).max()


def test_expert_goals_reproduce_the_expert(ppp):
    m, _ = ppp
    d = m.demo
    b = synthesize_trajopt(m, m.expert_goals())
    err = np.linalg.norm(b.pos[0] - d.pos, axis=1)
    assert err.mean() < 2e-3 and err.max() < 1e-2
    assert np.degrees(geodesic_angle(b.quat_xyzw[0], d.quat_xyzw)).max() < 5.0  # the view term tilts a little
    # Without the view term the orientation rule gives the expert's orientations back exactly.
    b0 = synthesize_trajopt(m, m.expert_goals(), options=TrajOptOptions(view_weight=0.0))
    assert np.degrees(geodesic_angle(b0.quat_xyzw[0], d.quat_xyzw)).max() < 1e-5
    np.testing.assert_allclose(b0.pos, b.pos, atol=1e-12)  # positions do not depend on the view term


def test_deterministic_and_independent_of_the_batch(ppp, ppp_batch):
    m, goals = ppp
    again = synthesize_trajopt(m, goals)
    np.testing.assert_array_equal(again.pos, ppp_batch.pos)
    np.testing.assert_array_equal(again.quat_xyzw, ppp_batch.quat_xyzw)
    one = synthesize_trajopt(m, goals.take(slice(3, 4)))
    np.testing.assert_array_equal(one.pos[0], ppp_batch.pos[3])


def test_view_term_points_the_camera_at_the_goal(ppp):
    m, goals = ppp
    g = goals.take(slice(0, 3))
    cam = np.eye(4)
    cam[:3, 3] = [0.0, 0.05, 0.02]  # a wrist camera offset from the tool centre
    opts = TrajOptOptions(view_weight=10.0)

    def misalignment(b):
        out = []
        for k in range(m.n_segments):
            sl = slice(b.bounds[k], b.bounds[k + 1])
            r = Rotation.from_quat(b.quat_xyzw[:, sl].reshape(-1, 4)).as_matrix()
            c = b.pos[:, sl].reshape(-1, 3) + r @ cam[:3, 3]
            dvec = np.repeat(b.goals.pos[:, k], sl.stop - sl.start, axis=0) - c
            far = np.linalg.norm(dvec, axis=1) > 0.08
            cosv = np.einsum("ij,ij->i", r[:, :, 2], dvec) / np.linalg.norm(dvec, axis=1)
            out.append(1 - cosv[far])
        return np.concatenate(out).mean()

    off = synthesize_trajopt(m, g, options=replace(opts, view_weight=0.0), camera_offset=cam)
    on = synthesize_trajopt(m, g, options=opts, camera_offset=cam)
    assert misalignment(on) < 0.9 * misalignment(off)
    np.testing.assert_allclose(on.pos, off.pos, atol=1e-12)


def test_writes_a_valid_teleop_file(ppp, ppp_batch, tmp_path):
    b = ppp_batch
    path = tmp_path / "trajopt.h5"
    with TeleopH5Writer(path) as w:
        for i in range(2):
            w.add(b.demo(i, source="trajopt"), key=i, attrs={"method": "trajopt"})
    for i in range(2):
        d = read_teleop_h5(path, f"demo_{i}")
        np.testing.assert_allclose(d.pos, b.pos[i], atol=1e-6)
        np.testing.assert_allclose(d.t, b.t[i], atol=1e-12)
        assert np.degrees(geodesic_angle(d.quat_xyzw, b.quat_xyzw[i])).max() < 1e-3
        assert list(d.marks) == list(b.bounds[1:-1])


# -- gradients against finite differences -------------------------------------------------------


def _position_problem(field, opts):
    # A 30-sample segment whose anchor runs through the pillar, knots off the anchor.
    m = 10
    s = np.linspace(0, 1, 30)
    w, _ = spline_basis(np.linspace(0, 1, m), s)
    anchor = np.stack([0.35 + 0.3 * s, 0.045 + 0.0 * s, 0.2 + 0.02 * np.sin(3 * s)], 1)
    start = np.array([0.35, 0.0, 0.2])
    rng = np.random.default_rng(5)
    p = PositionProblem(w, opts.funnel(s), anchor, start, np.array([0.05, -0.02, 0.01]), anchor[-1],
                        0.1, opts, rho_fn=lambda q: obstacle_rho(field, q), collision_fade=np.linspace(1, 0.5, 30),
                        rho_th=0.3)
    knots = np.stack([np.interp(np.linspace(0, 1, m), s, anchor[:, a]) for a in range(3)], 1)
    x = knots[1:] + rng.normal(0, 0.004, (m - 1, 3))
    return p, x, w, s, anchor, start


def test_position_term_gradients(pillar_field):
    opts = TrajOptOptions(jerk_weight=0.5, acc_weight=0.3)
    p, x, *_ = _position_problem(pillar_field, opts)
    terms = p.terms(x)
    assert set(terms) == {"anchor", "terminal", "acc", "jerk", "collision"}
    assert terms["collision"][0] > 0  # the hinge is active somewhere
    for name, (_, grad) in terms.items():
        fd = _fd(lambda y: p.terms(y)[name][0], x)
        np.testing.assert_allclose(grad, fd, rtol=2e-5, atol=1e-6 * max(1.0, np.abs(fd).max()), err_msg=name)
    # And the total, the way the optimiser sees it (flattened).
    c, g = p.cost(x)
    fd = approx_fprime(x.ravel(), lambda v: p.cost(v.reshape(-1, 3))[0], 1e-7)
    np.testing.assert_allclose(g.ravel(), fd, rtol=1e-3, atol=1e-3 * np.abs(fd).max())


def test_position_term_values(pillar_field):
    # Independent reference: each term written out with loops over samples and knots.
    opts = TrajOptOptions(jerk_weight=0.5, acc_weight=0.3)
    p, x, w, s, anchor, start = _position_problem(pillar_field, opts)
    terms = p.terms(x)
    knots = np.vstack([start, x])
    path = np.array([sum(w[t, j] * knots[j] for j in range(len(knots))) for t in range(len(s))])
    f = opts.funnel_floor + (1 - opts.funnel_floor) * s**opts.funnel_power
    want = opts.anchor_weight * np.mean([f[t] * np.sum((path[t] - anchor[t]) ** 2) for t in range(len(s))]) / 0.01**2
    assert terms["anchor"][0] == pytest.approx(want, rel=1e-10)
    assert terms["terminal"][0] == pytest.approx(opts.terminal_weight * np.sum((x[-1] - anchor[-1]) ** 2) / 1e-4)
    h = 0.1
    ext = [start - h * np.array([0.05, -0.02, 0.01])] + list(knots)
    acc = [(ext[j - 1] - 2 * ext[j] + ext[j + 1]) / h**2 for j in range(1, len(ext) - 1)]
    assert terms["acc"][0] == pytest.approx(opts.acc_weight * np.mean([a @ a for a in acc]), rel=1e-10)
    jerk = [(ext[j + 3] - 3 * ext[j + 2] + 3 * ext[j + 1] - ext[j]) / h**3 for j in range(len(ext) - 3)]
    assert terms["jerk"][0] == pytest.approx(opts.jerk_weight * np.mean([v @ v for v in jerk]) / 100.0, rel=1e-10)
    sden, _ = pillar_field.query(path)
    rho = sden ** (1 / 8.0)
    hinge = np.maximum(0.0, rho - 0.5 * 0.3)
    fade = np.linspace(1, 0.5, 30)
    want = opts.collision_weight * np.mean(fade * hinge**2) / 0.3**2
    assert terms["collision"][0] == pytest.approx(want, rel=1e-10)


def _orientation_problem(view=True):
    m = 9
    rng = np.random.default_rng(7)
    ra = (Rotation.from_rotvec(rng.normal(0, 0.3, (m, 3))) * Rotation.from_quat([1.0, 0, 0, 0])).as_matrix()
    pos = np.stack([np.linspace(0.3, 0.6, m), np.linspace(0.0, 0.1, m), np.full(m, 0.25)], 1)
    opts = TrajOptOptions(view_weight=0.7, rot_acc_weight=0.2)
    p = OrientationProblem(ra, pos, np.array([0.1, -0.05, 0.2]), np.array([0.65, 0.12, 0.02]), opts.funnel(
        np.linspace(0, 1, m)), 0.12, opts, cam_axis=np.array([0.0, 0.6, 0.8]), cam_pos=np.array([0.0, 0.05, 0.03]),
        view_gate=np.linspace(1, 0.2, m), view=view)
    x = rng.normal(0, 0.2, (m - 2, 3))
    return p, x, ra, pos, opts


def test_orientation_term_gradients():
    p, x, *_ = _orientation_problem()
    terms = p.terms(x)
    assert set(terms) == {"rot_anchor", "rot_acc", "view"}
    for name, (_, grad) in terms.items():
        fd = _fd(lambda y: p.terms(y)[name][0], x)
        np.testing.assert_allclose(grad, fd, rtol=2e-5, atol=1e-7 * max(1.0, np.abs(fd).max()), err_msg=name)


def test_view_term_value():
    # Independent reference: the camera pose from scipy Rotations, the angle by arccos.
    p, x, ra, pos, opts = _orientation_problem()
    val = p.terms(x)["view"][0]
    gate = np.linspace(1, 0.2, len(ra))
    want = 0.0
    for j in range(1, len(ra) - 1):
        r = (Rotation.from_rotvec(x[j - 1]) * Rotation.from_matrix(ra[j])).as_matrix()
        axis = r @ np.array([0.0, 0.6, 0.8])
        dvec = np.array([0.65, 0.12, 0.02]) - (pos[j] + r @ np.array([0.0, 0.05, 0.03]))
        theta = np.arccos(np.clip(axis @ dvec / np.linalg.norm(dvec), -1, 1))
        want += gate[j] * (1 - np.cos(theta))
    assert val == pytest.approx(opts.view_weight * want / (len(ra) - 2), rel=1e-10)
    p_off, *_ = _orientation_problem(view=False)
    assert "view" not in p_off.terms(x)


def test_fast_density_matches_the_field_query(pillar_field):
    from fte.baselines.trajopt import _RhoFn

    rng = np.random.default_rng(3)
    pts = rng.uniform([0.42, -0.02, 0.0], [0.58, 0.14, 0.36], (200, 3))
    fn = _RhoFn(pillar_field, pillar_field.pose_array(), np.ones(1, bool), 8.0)
    r1, g1 = fn(pts)
    r0, g0 = obstacle_rho(pillar_field, pts)
    np.testing.assert_allclose(r1, r0, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(g1, g0, rtol=1e-10, atol=1e-12)
    assert (r0 > 0.3).any()


# -- collision ----------------------------------------------------------------------------------


def test_collision_term_reduces_the_density_on_a_pillar(pillar_field):
    m = fit(_line_demo())
    eg = m.expert_goals(4)
    gp = eg.pos.copy()
    gp[:, 0, 1] += [0.04, 0.06, 0.08, 0.1]
    goals = Goals(gp, eg.quat_xyzw)
    ctx = AvoidContext(pillar_field, {}, np.ones((1, 1), bool), np.ones(1, bool))
    off = synthesize_trajopt(m, goals, avoid=ctx.with_enabled(False))
    on = synthesize_trajopt(m, goals, avoid=ctx)
    th = ctx.options.rho_th
    assert off.extras["collided"].all()  # the anchored paths run through the pillar
    assert not on.extras["collided"].any()
    assert np.all(on.extras["rho_max"] < 0.6 * off.extras["rho_max"])
    for k in ("rho", "rho_max", "clearance", "collided"):
        assert k in on.extras and len(on.extras[k]) == 4
    np.testing.assert_allclose(on.extras["clearance"], th - on.extras["rho_max"])
    assert np.linalg.norm(on.pos[:, -1] - gp[:, 0], axis=1).max() < 2e-3
    assert np.all(on.extras["opt_cost_final"] < on.extras["opt_cost_initial"])


def test_scene_collision_metric_is_ftes(ppp):
    # With the example's own scene the metric in extras is FTE's collision_extras of the output.
    from fte.motion.perturb import object_poses
    from fte.motion.skill import collision_extras
    from fte.plan import avoid_context
    from fte.task import build_task_scene

    m, _ = ppp
    ex = get_example("push-pick-place")
    cfg = config_from_dict(ex.config())
    pb = sample_perturbations(perturb_spec(cfg), m.n_segments, 3, 0)
    g = goals_from_perturbations(m, perturb_spec(cfg), pb)
    ctx = avoid_context(plan_task(cfg), m, build_task_scene(cfg), object_poses(perturb_spec(cfg), pb))
    b = synthesize_trajopt(m, g, avoid=ctx)
    want = collision_extras(b.pos, b.bounds, ctx)
    np.testing.assert_array_equal(b.extras["rho"], want["rho"])
    np.testing.assert_array_equal(b.extras["collided"], want["collided"])
    assert not b.extras["collided"].any()


# -- input checks -------------------------------------------------------------------------------


def test_bad_input_raises(ppp):
    m, goals = ppp
    with pytest.raises(FteError):
        TrajOptOptions(knots_per_segment=3)
    with pytest.raises(FteError):
        TrajOptOptions(funnel_floor=0.0)
    with pytest.raises(FteError):
        TrajOptOptions(acc_weight=-1.0)
    with pytest.raises(FteError, match="camera_offset"):
        synthesize_trajopt(m, goals.take(slice(0, 1)), camera_offset=np.eye(3))
    with pytest.raises(FteError, match="segments"):
        synthesize_trajopt(m, Goals(goals.pos[:, :2], goals.quat_xyzw[:, :2]))
