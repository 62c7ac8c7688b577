"""Retiming the expert's hesitations: closed-form durations, the path untouched, the config and the example."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.demo import make_demo
from fte.errors import FteError
from fte.motion.retime import RetimeOptions, hesitation_rate, retime_hesitations

HZ = 30.0


def _move_hold_move(v=0.2, move_s=2.0, hold_s=1.0, *, rot_rate=0.0, grip_in_hold=False, joints=False):
    """x moves at ``v`` m/s, holds still for ``hold_s`` (optionally turning about z at ``rot_rate``
    rad/s, or closing the gripper over the hold), moves on."""
    n1, nh = int(move_s * HZ), int(hold_s * HZ)
    t = np.arange(2 * n1 + nh + 1) / HZ
    x = np.concatenate([np.arange(n1) * v / HZ, np.full(nh, n1 * v / HZ), n1 * v / HZ + np.arange(n1 + 1) * v / HZ])
    pos = np.stack([x, np.zeros_like(x), np.full_like(x, 0.2)], 1)
    yaw = np.zeros_like(x)
    yaw[n1:n1 + nh] = rot_rate * np.arange(nh) / HZ
    yaw[n1 + nh:] = yaw[n1 + nh - 1] + rot_rate / HZ if rot_rate else 0.0
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    g = np.zeros_like(x)
    if grip_in_hold:
        g[n1:n1 + nh] = np.linspace(0, 1, nh)
        g[n1 + nh:] = 1.0
    jq = np.random.default_rng(0).normal(size=(len(t), 6)) if joints else None
    d = make_demo(t, pos, q, g, marks=(n1, n1 + nh), joints=jq)
    return d, n1, nh


def test_a_still_hold_is_played_max_speedup_times_faster_and_motion_keeps_its_time():
    o = RetimeOptions(enabled=True)
    d, n1, nh = _move_hold_move()
    f = hesitation_rate(d.t, d.pos, d.quat_xyzw, d.gripper, o)
    half = int(round(o.window_s * HZ)) // 2 + 1  # the window's reach past an edge
    # 0.2 m/s is above the 0.08 m/s floor: the moves keep every interval's length exactly.
    assert np.all(f[:n1 - half] == 1.0) and np.all(f[n1 + nh + half:] == 1.0)
    # Inside the hold nothing moves: the fastest allowed play.
    np.testing.assert_allclose(f[n1 + half:n1 + nh - half], 1.0 / o.max_speedup)
    r = retime_hesitations(d, o)
    saved = d.duration - r.duration
    # The hold's 1 s becomes 0.25 s, up to the window's blur at its two edges.
    assert 0.75 - 2 * half / HZ <= saved <= 0.75 + 1e-12
    assert r.t[0] == d.t[0] and np.all(np.diff(r.t) > 0)


def test_only_the_timestamps_change():
    d, _, _ = _move_hold_move(joints=True)
    r = retime_hesitations(d, RetimeOptions(enabled=True))
    assert r.pos is d.pos and r.quat_xyzw is d.quat_xyzw and r.gripper is d.gripper and r.joints is d.joints
    assert r.marks == d.marks and r.n == d.n
    assert not np.array_equal(r.t, d.t)


def test_turning_in_place_and_actuating_the_gripper_count_as_motion():
    o = RetimeOptions(enabled=True)
    for kw in ({"rot_rate": 1.0}, {"grip_in_hold": True}):
        d, n1, nh = _move_hold_move(**kw)
        f = hesitation_rate(d.t, d.pos, d.quat_xyzw, d.gripper, o)
        assert np.all(f[n1 + 4:n1 + nh - 4] == 1.0), kw
    # Tremor-sized turning (under rot_noise_rad_s) is not motion.
    d, n1, nh = _move_hold_move(rot_rate=0.25)
    f = hesitation_rate(d.t, d.pos, d.quat_xyzw, d.gripper, o)
    np.testing.assert_allclose(f[n1 + 4:n1 + nh - 4], 1.0 / o.max_speedup)


@pytest.mark.parametrize("floor,speedup", [(0.05, 2.0), (0.08, 4.0), (0.3, 4.0), (0.5, 1.0)])
def test_each_interval_is_sped_to_the_floor_and_never_slowed(floor, speedup):
    # A plain reference: per interval, dt * clip(speed / floor, 1/speedup, 1), no window.
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.02, 0.05, 200))
    pos = np.cumsum(rng.normal(0, 0.004, (200, 3)), axis=0)
    q = np.tile([0.0, 0.0, 0.0, 1.0], (200, 1))
    d = make_demo(t, pos, q, np.zeros(200))
    o = RetimeOptions(enabled=True, speed_floor_m_s=floor, max_speedup=speedup, window_s=0.0)
    r = retime_hesitations(d, o)
    want = [d.t[0]]
    for i in range(199):
        dt = d.t[i + 1] - d.t[i]
        s = np.linalg.norm(d.pos[i + 1] - d.pos[i]) / dt
        want.append(want[-1] + dt * min(1.0, max(s / floor, 1.0 / speedup)))
    np.testing.assert_allclose(r.t, want, rtol=0, atol=1e-12)
    assert r.duration <= d.duration


def test_off_by_default_and_bad_options_are_errors():
    d, _, _ = _move_hold_move()
    assert retime_hesitations(d, RetimeOptions()) is d
    with pytest.raises(FteError, match="speed_floor_m_s"):
        RetimeOptions(speed_floor_m_s=0.0)
    with pytest.raises(FteError, match="max_speedup"):
        RetimeOptions(max_speedup=0.5)


def test_the_task_config_section_reaches_the_fitted_model(tmp_path):
    import yaml

    from fte.config import load_config
    from fte.examples import write_example
    from fte.pipeline import prepare

    path = write_example("push-pick-place", tmp_path / "ex", scene_assets=False)
    cfg = load_config(path)
    assert cfg.retime.enabled  # the example plays the operator's hovering faster
    demo, model = prepare(cfg)
    raw = yaml.safe_load(path.read_text())
    raw["retime"] = {"enabled": False}
    path.write_text(yaml.safe_dump(raw))
    demo0, model0 = prepare(load_config(path))
    # The same samples, marks and segments; the expert's 14.2 s now take about 12.
    np.testing.assert_array_equal(demo.pos, demo0.pos)
    assert [s.start for s in model.segments] == [s.start for s in model0.segments]
    assert 11.0 < demo.duration < 13.0 and demo0.duration == pytest.approx(14.2, abs=0.05)
    # What the DMPs were fitted to is the retimed clock.
    assert sum(m.t[-1] for m in model.models) == pytest.approx(demo.duration)
    assert sum(m.t[-1] for m in model0.models) == pytest.approx(demo0.duration)
    raw["retime"] = {"enabled": True, "speed_floor": 0.1}
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(FteError, match="speed_floor"):
        load_config(path)


@pytest.mark.parametrize("n,k", [(426, 7), (426, 6), (10, 7), (5, 7), (3, 7)])
def test_the_motion_window_is_scipys_edge_padded_moving_average(n, k):
    from scipy.ndimage import uniform_filter1d

    from fte.motion.retime import _moving_average

    x = np.random.default_rng(n + k).random(n)
    size = min(k | 1, (n - 1) | 1)  # odd and no longer than the signal
    np.testing.assert_allclose(_moving_average(x, k), uniform_filter1d(x, size=size, mode="nearest"), rtol=0, atol=1e-13)
