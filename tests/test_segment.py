"""Segmentation: operator marks, gripper events, pauses, and too-short segments."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import smooth_demo
from scipy.spatial.transform import Rotation

from fte.demo import make_demo
from fte.errors import FteError
from fte.motion.segment import SegmentOptions, gripper_events, pause_splits, segment


def test_marks_define_segments():
    d = smooth_demo(marks=(150, 420))
    segs = segment(d)
    assert [(s.start, s.stop) for s in segs] == [(0, 150), (150, 420), (420, 599)]
    assert [s.reason for s in segs] == ["start", "mark", "mark"]
    for a, b in zip(segs[:-1], segs[1:]):
        assert a.stop == b.start


def test_marks_as_per_step_flags():
    d = smooth_demo(marks=())
    flags = np.zeros(d.n, dtype=np.uint8)
    flags[100:103] = 1  # a button held for three samples counts once
    flags[300] = 255
    segs = segment(d, marks=flags)
    assert [s.start for s in segs] == [0, 100, 300]


def test_gripper_events_without_marks():
    d = smooth_demo(marks=(), gripper_switch=2.5)
    segs = segment(d)
    assert len(segs) == 2
    assert segs[1].start == int(np.argmax(d.t > 2.5))
    assert segs[0].gripper == 0.0 and segs[1].gripper == 1.0
    assert segs[1].reason == "gripper"
    # Marks win over gripper events; --no-marks falls back to the gripper.
    d2 = smooth_demo(marks=(400,), gripper_switch=2.5)
    assert [s.start for s in segment(d2)] == [0, 400]
    assert [s.start for s in segment(d2, SegmentOptions(use_marks=False))] == [0, segs[1].start]


def test_gripper_ramp_and_noise():
    g = np.concatenate([np.zeros(50), np.linspace(0, 1, 10), np.ones(40)]) + 0.001 * np.sin(np.arange(100))
    ev = gripper_events(g)
    assert len(ev) == 1 and 54 <= ev[0] <= 56
    assert len(gripper_events(np.full(30, 0.4))) == 0


def test_pauses():
    t = np.arange(300) / 30.0
    x = np.concatenate([np.linspace(0, 0.3, 100), np.full(60, 0.3), np.linspace(0.3, 0.6, 140)])
    pos = np.stack([x, np.zeros(300), np.zeros(300)], 1)
    q = np.tile(Rotation.identity().as_quat(), (300, 1))
    d = make_demo(t, pos, q, np.zeros(300))
    assert segment(d).__len__() == 1
    segs = segment(d, SegmentOptions(pause_min_s=1.0))
    assert len(segs) == 2 and 120 <= segs[1].start <= 140 and segs[1].reason == "pause"
    assert len(pause_splits(t, pos, 3.0)) == 0


def test_too_short_segment_from_marks_is_an_error():
    d = smooth_demo(marks=(100, 104))
    with pytest.raises(FteError, match="from sample 100 to 104 has 5 samples"):
        segment(d)


def test_automatic_splits_too_close_are_dropped():
    g = np.zeros(600)
    g[300:303] = 1.0  # a 3-sample blip: the second event is too close to the first
    d = smooth_demo(marks=())
    d = make_demo(d.t, d.pos, d.quat_xyzw, g)
    segs = segment(d, SegmentOptions(min_samples=8))
    assert all(s.n >= 8 for s in segs)
