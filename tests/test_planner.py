"""The RoboSplat-style planner baseline: keyframes, RRT-Connect, min-jerk timing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

pytest.importorskip("ompl")

import fte.config  # noqa: E402
from fte.baselines import PlannerOptions, synthesize_planner  # noqa: E402
from fte.demo import make_demo  # noqa: E402
from fte.errors import FteError  # noqa: E402
from fte.examples import get_example  # noqa: E402
from fte.gaussians import GaussianScene  # noqa: E402
from fte.io.teleop_h5 import TeleopH5Writer, read_teleop_h5  # noqa: E402
from fte.methods import synthesize_method  # noqa: E402
from fte.motion.avoid import AvoidContext  # noqa: E402
from fte.motion.perturb import goals_from_perturbations, sample_perturbations  # noqa: E402
from fte.motion.segment import segment  # noqa: E402
from fte.motion.skill import Goals, collision_extras, fit  # noqa: E402
from fte.scene.density import DensityField  # noqa: E402
from fte.scene.obstacles import obstacle_index  # noqa: E402
from fte.task import perturb_spec, plan_task

N_DEMOS = 8
# Against obstacles a query takes ~10 ms here; a generous budget keeps a loaded machine from
# turning a slow query into a fallback (the budget itself is tested separately).
OBSTACLES = PlannerOptions(obstacles=True, time_budget_s=1.0)


@pytest.fixture(scope="module")
def ppp():
    ex = get_example("push-pick-place")
    cfg = fte.config.config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    goals = goals_from_perturbations(m, perturb_spec(cfg), sample_perturbations(perturb_spec(cfg), m.n_segments, N_DEMOS, 0))
    return cfg, m, goals, synthesize_planner(m, goals), m.rollout(goals)


def _angle_deg(q1, q2):
    return np.degrees((Rotation.from_quat(q1).inv() * Rotation.from_quat(q2)).magnitude())


def test_reaches_every_keyframe_from_the_start_pose(ppp):
    _, m, goals, b, _ = ppp
    assert b.n == N_DEMOS
    np.testing.assert_allclose(b.pos[:, 0], goals.start_pos, atol=1e-12)
    assert _angle_deg(b.quat_xyzw[:, 0], goals.start_quat_xyzw).max() < 1e-6
    at = b.bounds[1:]
    assert np.linalg.norm(b.pos[:, at] - goals.pos, axis=-1).max() < 1e-3
    assert _angle_deg(b.quat_xyzw[:, at].reshape(-1, 4), goals.quat_xyzw.reshape(-1, 4)).max() < 0.5
    assert np.all(b.extras["plan_failures"] == 0)


def test_same_samples_timestamps_and_gripper_as_fte(ppp):
    _, m, goals, b, f = ppp
    assert b.pos.shape == f.pos.shape and b.quat_xyzw.shape == f.quat_xyzw.shape
    np.testing.assert_array_equal(b.bounds, f.bounds)
    np.testing.assert_array_equal(b.t, f.t)
    np.testing.assert_array_equal(b.gripper, f.gripper)
    assert b.goals is goals


def test_timestamps_follow_time_scaling(ppp):
    _, m, goals, b, _ = ppp
    scale = goals.time_scale
    assert np.ptp(scale) > 0.01  # the example perturbs durations
    for k, sm in enumerate(m.models):
        a, z = b.bounds[k], b.bounds[k + 1]
        want = scale[:, None] * (m.demo.t[m.segments[k].start:m.segments[k].stop + 1] - m.demo.t[m.segments[k].start])
        np.testing.assert_allclose(b.t[:, a:z + 1] - b.t[:, a:a + 1], want, atol=1e-9)
    np.testing.assert_allclose(b.t[:, -1] - b.t[:, 0], scale * (m.demo.t[-1] - m.demo.t[0]), rtol=1e-12)


def test_free_space_is_a_straight_min_jerk_interpolation(ppp):
    # Without obstacles RRT-Connect + shortcutting give the straight segment between keyframes;
    # the reference is closed form: lerp / slerp at s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5.
    _, m, goals, b, _ = ppp
    kp = np.concatenate([goals.start_pos[:, None], goals.pos], 1)
    kq = np.concatenate([goals.start_quat_xyzw[:, None], goals.quat_xyzw], 1)
    for k in range(m.n_segments):
        a, z = b.bounds[k], b.bounds[k + 1]
        tau = (b.t[:, a:z + 1] - b.t[:, a:a + 1]) / (b.t[:, z:z + 1] - b.t[:, a:a + 1])
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        want = kp[:, k, None] + s[..., None] * (kp[:, k + 1, None] - kp[:, k, None])
        np.testing.assert_allclose(b.pos[:, a:z + 1], want, atol=1e-9)
        for i in range(b.n):
            sl = Slerp([0.0, 1.0], Rotation.from_quat(kq[i, k:k + 2]))(np.clip(s[i], 0, 1))
            assert _angle_deg(b.quat_xyzw[i, a:z + 1], sl.as_quat()).max() < 1e-6


def test_path_is_continuous(ppp):
    _, m, goals, b, _ = ppp
    dp = np.linalg.norm(np.diff(b.pos, axis=1), axis=-1)
    dq = _angle_deg(b.quat_xyzw[:, :-1].reshape(-1, 4), b.quat_xyzw[:, 1:].reshape(-1, 4))
    assert dp.max() < 0.02 and dq.max() < 3.0
    # Minimum-jerk: at rest at every keyframe (first step is tiny compared to the segment's peak).
    for k in range(m.n_segments):
        a, z = b.bounds[k], b.bounds[k + 1]
        seg = dp[:, a:z]
        assert np.all(seg[:, 0] <= 0.05 * seg.max(axis=1) + 1e-12)
        assert np.all(seg[:, -1] <= 0.05 * seg.max(axis=1) + 1e-12)
    # Sign-continuous quaternions, like FTE's output.
    assert np.all(np.einsum("ntj,ntj->nt", b.quat_xyzw[:, 1:], b.quat_xyzw[:, :-1]) > 0)


def test_respects_the_time_budget(ppp):
    _, m, goals, b, _ = ppp
    o = PlannerOptions()
    pt = b.extras["plan_time_s"]
    assert pt.shape == (N_DEMOS,) and np.all(pt > 0)
    assert np.all(pt < m.n_segments * (o.time_budget_s + 0.02))
    assert b.extras["plan_failures"].dtype.kind == "i"


def test_writes_valid_teleop_files(ppp, tmp_path):
    _, m, goals, b, _ = ppp
    path = tmp_path / "planner.h5"
    with TeleopH5Writer(path, attrs={"fte_method": "planner"}) as w:
        for i in range(2):
            w.add_demo(f"demo_{i}", b.t[i], b.pos[i], b.quat_xyzw[i], b.gripper[i], marks=b.bounds[1:-1],
                       attrs={"fte_method": "planner"})
    d = read_teleop_h5(path, "demo_1")
    np.testing.assert_allclose(d.t, b.t[1], atol=1e-12)
    np.testing.assert_allclose(d.pos, b.pos[1], atol=1e-6)
    assert _angle_deg(d.quat_xyzw, b.quat_xyzw[1]).max() < 1e-3
    np.testing.assert_allclose(d.gripper, b.gripper[1], atol=1e-6)
    assert list(d.marks) == list(b.bounds[1:-1])


def test_task_helper_uses_fte_goals(ppp):
    cfg, m, goals, b, _ = ppp
    r = synthesize_method("planner", m, plan_task(cfg), 3, 0)
    np.testing.assert_array_equal(r.batch.goals.pos, goals.pos[:3])
    np.testing.assert_array_equal(r.batch.t, b.t[:3])
    np.testing.assert_allclose(r.batch.pos, b.pos[:3], atol=1e-12)
    assert r.wall_time_s > 0 and set(r.object_poses) == set(cfg.objects)


def test_bad_input():
    with pytest.raises(FteError):
        PlannerOptions(time_budget_s=0.0)
    d = _line_demo()
    m = fit(d)
    with pytest.raises(FteError, match="AvoidContext"):
        synthesize_planner(m, m.expert_goals(1), options=PlannerOptions(obstacles=True))
    with pytest.raises(FteError, match="segments"):
        synthesize_planner(m, np.zeros((1, 2, 3)))


# ----------------------------------------------------------------------------------------------
# Against obstacles: a pillar of Gaussians between start and goal
# ----------------------------------------------------------------------------------------------


def _pillar(center=(0.5, 0.06), radius=0.04, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    th = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.0, 0.35, n)
    means = np.stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th), z], 1)
    return GaussianScene(means=means.astype(np.float32), quats_wxyz=np.tile([1, 0, 0, 0], (n, 1)).astype(np.float32),
                         scales=np.full((n, 3), 0.004, np.float32), opacities=np.full(n, 0.9, np.float32),
                         sh=np.zeros((n, 1, 3), np.float32))


def _line_demo():
    t = np.arange(0, 3.0001, 1 / 30)
    s = t / 3
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    pos = np.stack([0.3 + 0.4 * mj, 0 * mj, 0.2 + 0 * mj], 1)
    return make_demo(t, pos, np.tile([1.0, 0, 0, 0], (len(t), 1)), np.zeros(len(t)))


@pytest.fixture(scope="module")
def pillar():
    m = fit(_line_demo())
    field = DensityField.from_layers({"static": obstacle_index(_pillar())})
    ctx = AvoidContext(field, {}, np.ones((1, 1), bool), np.ones(1, bool))
    g = m.expert_goals(3)
    gp = g.pos.copy()
    gp[:, 0, 1] += [0.04, 0.08, 0.12]  # every straight line crosses the pillar
    turn = Rotation.from_euler("z", [[10], [-20], [30]], degrees=True) * Rotation.from_quat(g.quat_xyzw[:, 0])
    goals = Goals(gp, turn.as_quat()[:, None])
    on = synthesize_planner(m, goals, avoid=ctx, options=OBSTACLES)
    return m, ctx, goals, on


def _rho(ctx, pos):
    # Independent of the planner: the field's own query, rho = S**(1/p).
    s = ctx.field.density(pos)
    return np.where(s > 0, s, 0.0) ** (1.0 / ctx.power)


def test_planning_against_obstacles_keeps_clear(pillar):
    m, ctx, goals, on = pillar
    off = synthesize_planner(m, goals, avoid=ctx)
    th = ctx.options.rho_th
    assert np.all(off.extras["collided"]) and _rho(ctx, off.pos).max(axis=1).min() > th
    assert np.all(on.extras["plan_failures"] == 0)
    assert not on.extras["collided"].any()
    assert _rho(ctx, on.pos).max() < th
    assert np.linalg.norm(on.pos[:, -1] - goals.pos[:, 0], axis=1).max() < 1e-9
    assert _angle_deg(on.quat_xyzw[:, -1], goals.quat_xyzw[:, 0]).max() < 1e-6
    assert np.linalg.norm(np.diff(on.pos, axis=1), axis=-1).max() < 0.02
    # The collision metric exactly as FTE reports it.
    want = collision_extras(on.pos, on.bounds, ctx)
    for key, v in want.items():
        np.testing.assert_array_equal(on.extras[key], v)


def _fine(pos, k=8):
    # Points along the polyline between samples.
    f = np.linspace(0, 1, k)[None, None, :, None]
    return (pos[:, :-1, None] + f * np.diff(pos, axis=1)[:, :, None]).reshape(-1, 3)


def test_density_margin_keeps_clear_between_samples(pillar):
    # At the threshold itself a shortcut path grazes it between the checks; a 10 % margin keeps
    # the whole polyline clear.
    m, ctx, goals, on = pillar
    th = ctx.options.rho_th
    safe = synthesize_planner(m, goals, avoid=ctx, options=replace(OBSTACLES, rho_margin=0.1))
    assert np.all(safe.extras["plan_failures"] == 0)
    assert _rho(ctx, _fine(safe.pos)).max() < th
    assert _rho(ctx, _fine(on.pos)).max() < 1.05 * th


def test_deterministic_and_independent_of_batching(pillar):
    m, ctx, goals, on = pillar
    o = OBSTACLES
    again = synthesize_planner(m, goals, avoid=ctx, options=o)
    np.testing.assert_array_equal(again.pos, on.pos)
    np.testing.assert_array_equal(again.quat_xyzw, on.quat_xyzw)
    one = synthesize_planner(m, goals.take(slice(2, 3)), avoid=ctx.take(slice(2, 3)), options=o, indices=[2])
    np.testing.assert_array_equal(one.pos[0], on.pos[2])
    other = synthesize_planner(m, goals, avoid=ctx, options=replace(OBSTACLES, seed=5))
    assert not np.array_equal(other.pos, on.pos)  # the paths do come from the sampler


def test_budget_exhausted_falls_back_to_the_straight_line(pillar):
    m, ctx, goals, _ = pillar
    o = PlannerOptions(obstacles=True, time_budget_s=1e-6)
    b = synthesize_planner(m, goals, avoid=ctx, options=o)
    assert np.all(b.extras["plan_failures"] == 1)
    assert np.all(b.extras["plan_time_s"] < o.time_budget_s + 0.02)
    free = synthesize_planner(m, goals)
    np.testing.assert_allclose(b.pos, free.pos, atol=1e-12)
    assert b.extras["collided"].all()
