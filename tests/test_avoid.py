"""Obstacle-aware rollout, the gripper-scale obstacle field, and the collision metric."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fte.config import config_from_dict
from fte.demo import make_demo
from fte.examples import get_example
from fte.gaussians import GaussianScene
from fte.motion.avoid import AvoidContext, AvoidOptions, body_density, rollout_avoid
from fte.motion.dmp import fit_dmp, forcing_transform, rollout
from fte.motion.segment import segment
from fte.motion.skill import Goals, fit
from fte.plan import segment_obstacles
from fte.scene.density import DensityField, query
from fte.scene.layers import FIXTURES_LAYER
from fte.scene.obstacles import INFLATE_PER_RADIUS, obstacle_index, reduce_gaussians
from fte.task import build_task_scene, plan_task


def _scene(means, scale=0.004, opacity=0.9):
    n = len(means)
    return GaussianScene(means=np.asarray(means, np.float32), quats_wxyz=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                         scales=np.full((n, 3), scale, np.float32), opacities=np.full(n, opacity, np.float32),
                         sh=np.zeros((n, 1, 3), np.float32))


def _pillar(center=(0.5, 0.06), radius=0.04, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.0, 0.35, n)
    return _scene(np.stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th), z], 1))


def _line_demo():
    t = np.arange(0, 3.0001, 1 / 30)
    s = t / 3
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = np.stack([0.3 + 0.4 * mj, 0 * mj, 0.2 + 0 * mj], 1)
    return make_demo(t, pos, np.tile([1.0, 0, 0, 0], (len(t), 1)), np.zeros(len(t)))


def _field(scene, **kw):
    return DensityField.from_layers({"static": obstacle_index(scene, **kw)})


def test_reduce_gaussians_moment_matching():
    rng = np.random.default_rng(1)
    mu = rng.uniform(0, 0.009, (5, 3))  # all in one 1 cm voxel
    a = rng.uniform(0.2, 0.8, 5)
    cov = np.stack([np.diag(rng.uniform(1e-6, 4e-6, 3)) for _ in range(5)])
    m, c, o = reduce_gaussians(mu, cov, a, 0.01, 0.0)
    w = a / a.sum()
    mean = (w[:, None] * mu).sum(0)
    want = sum(w[i] * (cov[i] + np.outer(mu[i] - mean, mu[i] - mean)) for i in range(5))
    np.testing.assert_allclose(m[0], mean, atol=1e-12)
    np.testing.assert_allclose(c[0], want, atol=1e-15)
    assert o[0] == pytest.approx(1 - np.prod(1 - a))


def test_obstacle_field_matches_brute_force_p_norm():
    rng = np.random.default_rng(2)
    sc = _scene(rng.uniform(0, 0.1, (300, 3)), scale=0.002, opacity=0.5)
    r, vox, p = 0.015, 0.01, 8.0
    idx = obstacle_index(sc, ee_radius_m=r, voxel_m=vox, power=p, opacity_min=0.0)
    mu, cv, a = reduce_gaussians(sc.means, sc.covariances(), sc.opacities, vox, 0.0)
    cv = cv + (INFLATE_PER_RADIUS * r) ** 2 * np.eye(3)
    inv = np.linalg.inv(cv)
    pts = rng.uniform(-0.03, 0.13, (200, 3))

    def ref(x):
        d = x[None] - mu
        q = np.einsum("ni,nij,nj->n", d, inv, d)
        # 3-sigma smooth cutoff of the index, in the transformed Gaussians' terms.
        w = np.where(q < 9.0, a**p * (np.exp(-0.5 * p * q) - np.exp(-0.5 * 9.0 * p)), 0.0)
        return w.sum() ** (1 / p)

    want = np.array([ref(x) for x in pts])
    s, g = query(idx, pts)
    rho = s ** (1 / p)
    np.testing.assert_allclose(rho, want, rtol=1e-8, atol=1e-12)
    # Gradient of rho = S^(1/p) against central differences.
    h = 1e-6
    fd = np.stack([[(ref(x + h * e) - ref(x - h * e)) / (2 * h) for e in np.eye(3)] for x in pts[:20]])
    grad = g[:20] * (rho[:20] / (p * np.maximum(s[:20], 1e-300)))[:, None]
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6)


def test_inflation_sets_the_contact_distance():
    # One opaque cluster: rho_b = 0.3 at ee_radius from it.
    sc = _scene([[0.0, 0.0, 0.0]], scale=1e-4, opacity=0.999)
    idx = obstacle_index(sc, ee_radius_m=0.02, voxel_m=0.0, opacity_min=0.0)
    s, _ = query(idx, np.array([[0.02, 0.0, 0.0], [0.03, 0.0, 0.0]]))
    rho = s ** (1 / 8.0)
    assert rho[0] == pytest.approx(0.3, rel=0.01) and rho[1] < 0.1


def test_no_obstacle_gives_the_nominal_rollout():
    t = np.linspace(0, 2, 120)
    y = np.stack([0.3 * t, 0.1 * np.sin(t), 0.05 * t**2], 1)
    d = fit_dmp(t, y, n_basis=20)
    rng = np.random.default_rng(3)
    g = d.g + rng.normal(0, 0.03, (5, 3))
    y0 = np.repeat(d.y0[None], 5, 0)
    s = forcing_transform(d.y0, d.g, y0, g)
    yn, vn = rollout(d, y0, g, None, s)
    field = _field(_pillar(center=(5.0, 5.0)))  # far away
    ya, va, rho = rollout_avoid(d, y0, g, np.zeros((5, 3)), s, field, field.pose_array(), np.ones(1, bool))
    np.testing.assert_allclose(ya, yn, atol=1e-9)
    np.testing.assert_allclose(va, vn, atol=1e-8)
    assert np.all(rho == 0)


def test_coupled_rollout_matches_an_adaptive_ode_solver():
    # Independent reference: the same coupled ODE (coupling evaluated continuously, with the
    # obstacle field queried by the public API) integrated by RK45; the kernel holds the coupling
    # over each of its sub-steps, so they agree to O(h) — millimetres, against centimetres of avoidance.
    d0 = _line_demo()
    d = fit_dmp(d0.t, d0.pos, n_basis=30)
    field = _field(_pillar())
    o = AvoidOptions(substeps=32)
    g = (d.g + np.array([0.0, 0.06, 0.0]))[None]
    y0 = d.y0[None]
    s = forcing_transform(d.y0, d.g, y0, g)
    yn, vn = rollout(d, y0, g, None, s)
    ya, _, _ = rollout_avoid(d, y0, g, np.zeros((1, 3)), s, field, field.pose_array(), np.ones(1, bool), o)
    tau, f = d.tau, d.forcing @ s[0].T
    p = 8.0

    def sm(x):
        return 0.0 if x <= 0 else 1.0 if x >= 1 else x * x * (3 - 2 * x)

    def rho_grad(x):
        sv, gv = field.query(x[None])
        sv, gv = float(sv[0]), gv[0]
        if sv <= 0:
            return 0.0, np.zeros(3)
        r = sv ** (1 / p)
        return r, gv * r / (p * sv)

    def rhs(tt, x):
        yy, vv = x[:3], x[3:]
        yd = vv / tau
        sp = np.linalg.norm(yd)
        r0, g0 = rho_grad(yy)
        rb, gs = r0, g0.copy()
        if sp > 1e-6:
            r1, g1 = rho_grad(yy + yd * min(sp * o.lookahead_s, o.lookahead_max_m) / sp)
            rb, gs = max(r0, r1), gs + g1
        gate = sm((rb - o.react_frac * o.rho_th) / (o.full_frac * o.rho_th - o.react_frac * o.rho_th))
        wg = sm(np.linalg.norm(yy - g[0]) / o.goal_fade_m) * sm((tau - tt) / (o.end_fade * tau))
        a = np.zeros(3)
        if gate > 0 and np.linalg.norm(gs) > 1e-12:
            n = -gs / np.linalg.norm(gs)
            head, tv = 0.0, np.zeros(3)
            if sp > 1e-6:
                u = yd / sp
                head = max(0.0, -n @ u)
                tv = n - (n @ u) * u
                tv = tv / np.linalg.norm(tv) if np.linalg.norm(tv) > 1e-9 else 0 * tv
            a = o.gain * gate * (o.heading_floor + (1 - o.heading_floor) * head) * wg * (n + o.gamma * tv)
        yr = np.array([np.interp(tt, d.t, yn[0, :, k]) for k in range(3)])
        ydr = np.array([np.interp(tt, d.t, vn[0, :, k]) for k in range(3)]) / tau
        e = o.return_kp * (yr - yy) + o.return_kd * (ydr - yd)
        en = np.linalg.norm(e)
        a = a + (1 - gate) * (min(1.0, o.return_max / en) if en > 0 else 0.0) * e
        fi = np.array([np.interp(tt, d.t, f[:, k]) for k in range(3)])
        return np.concatenate([vv / tau, (d.alpha_z * (d.beta_z * (g[0] - yy) - vv) + fi) / tau + a])

    sol = solve_ivp(rhs, (0, tau), np.concatenate([y0[0], np.zeros(3)]), t_eval=d.t, max_step=tau / 2000, rtol=1e-8)
    dev = np.linalg.norm(ya[0] - yn[0], axis=1).max()
    assert dev > 0.02  # it really avoided something
    assert np.linalg.norm(ya[0] - sol.y[:3].T, axis=1).max() < 0.1 * dev


def test_avoidance_on_a_pillar():
    d0 = _line_demo()
    m = fit(d0)
    field = _field(_pillar())
    rng = np.random.default_rng(0)
    g = m.expert_goals(32)
    gp = g.pos.copy()
    gp[:, 0, 1] += rng.uniform(0.0, 0.15, 32)
    ctx = AvoidContext(field, {}, np.ones((1, 1), bool), np.ones(1, bool))
    off = m.rollout(Goals(gp, g.quat_xyzw), avoid=ctx.with_enabled(False))
    on = m.rollout(Goals(gp, g.quat_xyzw), avoid=ctx)
    assert off.extras["collided"].mean() > 0.3
    assert on.extras["collided"].mean() == 0.0
    assert np.linalg.norm(on.pos[:, -1] - gp[:, 0], axis=1).max() < 5e-3
    # Batch or one at a time: the same rollouts.
    one = m.rollout(Goals(gp[3:4], g.quat_xyzw[3:4]), avoid=ctx)
    np.testing.assert_allclose(one.pos[0], on.pos[3], atol=1e-12)


def test_body_density_matches_the_field_query():
    field = _field(_pillar())
    rng = np.random.default_rng(4)
    pos = rng.uniform([0.4, -0.05, 0.0], [0.6, 0.15, 0.3], (3, 40, 3))
    got = body_density(pos, field, field.pose_array(), np.ones((1, 1), bool), np.array([0, 39]))
    s, _ = field.query(pos.reshape(-1, 3))
    np.testing.assert_allclose(got.ravel(), s ** (1 / 8.0), rtol=1e-12)


def test_default_obstacle_layers_per_segment():
    ex = get_example("push-pick-place")
    cfg = config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    sc = build_task_scene(cfg)
    active, enabled = segment_obstacles(plan_task(cfg), m, sc.field.names)
    names = sc.field.names
    col = {nm: active[:, names.index(nm)] for nm in names}
    assert not col[FIXTURES_LAYER].any()  # the table is never an obstacle
    assert col["static"].all()  # the plant always is
    # box: excluded while approaching/pushing/regrasping/lifting it and while carrying it (gripper closed)
    assert list(col["box"]) == [False, False, False, False, False, True]
    # bowl: excluded in the carry (its goal) and in the retreat (which starts in it)
    assert list(col["bowl"]) == [True, True, True, True, False, False]
    assert list(enabled) == [False, False, True, True, True, True]


def test_captured_scene_with_labels_avoids_like_the_procedural_one(tmp_path):
    # The example's scene exported as a splat + label file and read back the way a real capture
    # is: the same obstacles, the same avoidance.
    import yaml

    from fte.examples import write_example
    from fte.methods import synthesize

    task = write_example("push-pick-place", tmp_path)
    assert (tmp_path / "scene.ply").is_file() and (tmp_path / "scene_labels.npy").is_file()
    text = task.read_text()
    line = [ln for ln in text.splitlines() if ln.startswith("# scene: {source: scene.ply")][0]
    cfg_d = yaml.safe_load(text)
    cfg_d["scene"] = yaml.safe_load(line[2:])["scene"]
    cfg = config_from_dict(cfg_d, base_dir=tmp_path)
    sc = build_task_scene(cfg)
    assert {"static", FIXTURES_LAYER, "box", "bowl", "plant"} <= set(sc.field.names)
    d = get_example("push-pick-place").expert()
    m = fit(d, segment(d))
    on = synthesize(m, plan_task(cfg), 64, 0, scene=sc, avoid=True).batch
    off = synthesize(m, plan_task(cfg), 64, 0, scene=sc, avoid=False).batch
    assert on.extras["collided"].mean() == 0.0 and off.extras["collided"].mean() > 0.05
    # The same obstacles as the procedural scene: the same demos collide without avoidance.
    ref = synthesize(m, plan_task(cfg_proc := config_from_dict(yaml.safe_load(text), base_dir=tmp_path)), 64, 0,
                     scene=build_task_scene(cfg_proc), avoid=False).batch
    np.testing.assert_array_equal(off.extras["collided"], ref.extras["collided"])


def test_kernel_gains_are_taken_by_name_from_the_options():
    from fte.motion.avoid import _AvoidGains

    o = AvoidOptions(rho_th=0.5, react_frac=0.1, full_frac=0.6, lookahead_s=0.25, lookahead_max_m=0.07, gain=21.0,
                     gamma=1.25, heading_floor=0.3, return_kp=17.0, return_kd=9.0, return_max=2.5, goal_fade_m=0.04,
                     end_fade=0.15)
    g = _AvoidGains.from_options(o)
    assert g._asdict() == {
        "rho_full": 0.6 * 0.5, "rho_on": 0.1 * 0.5, "lookahead_s": 0.25, "lookahead_max_m": 0.07, "gain": 21.0,
        "gamma": 1.25, "heading_floor": 0.3, "return_kp": 17.0, "return_kd": 9.0, "return_max": 2.5,
        "goal_fade_m": 0.04, "end_fade": 0.15}
    assert all(type(v) is float for v in g)  # one numba type: a homogeneous float64 record
