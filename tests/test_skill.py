"""Chained pose DMPs: reproduction, continuity at the joints, determinism, tied segments."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.config import config_from_dict
from fte.examples import get_example
from fte.methods import synthesize
from fte.motion.perturb import goals_from_perturbations, sample_perturbations
from fte.motion.segment import segment
from fte.motion.skill import Goals, fit
from fte.rotations import geodesic_angle
from fte.task import perturb_spec, plan_task


def test_expert_goals_reproduce_the_expert(demo):
    m = fit(demo, segment(demo))
    b = m.rollout(m.expert_goals())
    assert np.sqrt(np.mean(np.sum((b.pos[0] - demo.pos) ** 2, 1))) < 2e-5
    assert np.degrees(geodesic_angle(b.quat_xyzw[0], demo.quat_xyzw)).max() < 0.01
    np.testing.assert_allclose(b.t[0], demo.t, atol=1e-12)
    np.testing.assert_array_equal(b.gripper[0], demo.gripper)
    assert list(b.bounds) == [0, 200, 400, 599]


def _one_sided_rates(p, t, i):
    # Second-order one-sided derivatives just before and just after sample i.
    h = t[1] - t[0]
    left = (3 * p[i] - 4 * p[i - 1] + p[i - 2]) / (2 * h)
    right = (-3 * p[i] + 4 * p[i + 1] - p[i + 2]) / (2 * h)
    return left, right


def test_continuity_at_segment_joints(demo):
    m = fit(demo, segment(demo))
    g = m.expert_goals(16)
    rng = np.random.default_rng(0)
    gp = g.pos + rng.normal(0, 0.03, g.pos.shape)
    rot = Rotation.from_rotvec(rng.normal(0, 0.15, g.pos.shape))
    gq = (rot * Rotation.from_quat(g.quat_xyzw)).as_quat()
    b = m.rollout(Goals(gp, gq))
    for i in b.bounds[1:-1]:
        for n in range(16):
            lv, rv = _one_sided_rates(b.pos[n], b.t[n], i)
            assert np.linalg.norm(lv - rv) < 2e-3, "linear velocity jumps at a joint"
            # Body angular velocity: the same one-sided rates on the chart at the joint orientation.
            r = Rotation.from_quat(b.quat_xyzw[n])
            chart = (r[i].inv() * r[i - 2 : i + 3]).as_rotvec()
            wl, wr = _one_sided_rates(chart, b.t[n][i - 2 : i + 3], 2)
            assert np.linalg.norm(wl - wr) < 5e-3, "angular velocity jumps at a joint"
    # Without the velocity hand-over the same joints would kink: the check above is sensitive.
    lv, rv = _one_sided_rates(demo.pos, demo.t, 200)
    assert np.linalg.norm(lv) > 0.05


def test_goals_are_reached(demo):
    m = fit(demo, segment(demo))
    g = m.expert_goals(8)
    gp = g.pos + np.random.default_rng(1).normal(0, 0.05, g.pos.shape)
    b = m.rollout(gp)
    assert np.abs(b.pos[:, b.bounds[1:]] - gp).max() < 1e-3


def _cfg(name="push-pick-place", **over):
    c = get_example(name).config()
    c.update(over)
    return config_from_dict(c)


@pytest.fixture(scope="module")
def ppp():
    ex = get_example("push-pick-place")
    d = ex.expert()
    return d, fit(d, segment(d))


def test_same_seed_same_output_whatever_the_batch_size(ppp):
    d, m = ppp
    cfg = _cfg()
    a = synthesize(m, plan_task(cfg), 24, seed=5, batch_size=24).batch
    b = synthesize(m, plan_task(cfg), 24, seed=5, batch_size=7).batch
    c = synthesize(m, plan_task(cfg), 10, seed=5, batch_size=3).batch
    for name in ("t", "pos", "quat_xyzw", "gripper"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        np.testing.assert_array_equal(getattr(a, name)[:10], getattr(c, name))
    e = synthesize(m, plan_task(cfg), 24, seed=6).batch
    assert np.abs(e.pos - a.pos).max() > 1e-3


def test_segments_tied_to_an_object_move_with_it(ppp):
    d, m = ppp
    c = get_example("push-pick-place").config()
    c["perturb"] = {"objects": {"box": {"trans_sigma_m": [0.03, 0.03, 0], "rot_sigma_deg": [0, 0, 15]}}}
    cfg = config_from_dict(c)
    pb = sample_perturbations(perturb_spec(cfg), m.n_segments, 16, 0)
    goals = goals_from_perturbations(m, perturb_spec(cfg), pb)
    gp, _ = m.goal_poses()
    box0 = cfg.objects["box"].pose.matrix()
    from fte.motion.perturb import object_poses

    box = object_poses(perturb_spec(cfg), pb)["box"]
    tied = [k for k, s in enumerate(cfg.segments) if s.object == "box"]
    for n in range(16):
        delta = box[n] @ np.linalg.inv(box0)
        for k in range(m.n_segments):
            want = delta[:3, :3] @ gp[k] + delta[:3, 3] if k in tied else gp[k]
            np.testing.assert_allclose(goals.pos[n, k], want, atol=1e-12)
    # The lift (start and goal both tied to the box) is the expert's lift moved with the box.
    b = m.rollout(goals)
    k = 3
    a0, a1 = b.bounds[k], b.bounds[k + 1]
    for n in range(16):
        delta = box[n] @ np.linalg.inv(box0)
        want = d.pos[a0 : a1 + 1] @ delta[:3, :3].T + delta[:3, 3]
        assert np.abs(b.pos[n, a0 : a1 + 1] - want).max() < 2e-3


def test_shared_boundaries_stay_shared(ppp):
    d, m = ppp
    cfg = _cfg()
    b = synthesize(m, plan_task(cfg), 8, seed=0).batch
    # A perturbed goal of segment k is where segment k+1 starts: one shared sample.
    np.testing.assert_allclose(b.pos[:, b.bounds[1:]], b.goals.pos, atol=1e-3)
    assert b.pos.shape[1] == d.n


def test_time_scale_changes_timing_not_path(ppp):
    d, m = ppp
    g = m.expert_goals(2)
    g2 = Goals(g.pos, g.quat_xyzw, time_scale=np.array([1.0, 1.3]))
    b = m.rollout(g2)
    np.testing.assert_allclose(b.pos[0], b.pos[1], atol=1e-9)
    np.testing.assert_allclose(b.t[1] - b.t[1, 0], 1.3 * (b.t[0] - b.t[0, 0]), atol=1e-9)


def test_rollout_accepts_plain_arrays(demo):
    m = fit(demo, segment(demo))
    p, q = m.goal_poses()
    b7 = m.rollout(np.concatenate([p, q], axis=1)[None])
    b3 = m.rollout(p[None])
    np.testing.assert_allclose(b7.pos, b3.pos, atol=1e-12)
