"""Perturbation sampling: bounds, per-demo independence, frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.config import config_from_dict
from fte.motion.perturb import delta_transform, sample_perturbations
from fte.options import truncnorm_from_uniform as _truncnorm
from fte.task import perturb_spec


def _cfg(perturb, segments=None):
    return config_from_dict({
        "expert": "x.h5",
        "objects": {"box": {"pose": {"pos": [0.5, 0.1, 0.0], "quat_xyzw": list(Rotation.from_euler("z", 90, degrees=True).as_quat())}},
                    "bowl": {"pose": {"pos": [0.3, -0.2, 0.0]}}},
        "segments": segments or [{}, {}],
        "perturb": perturb,
    })


def test_truncated_gaussian_bounds_and_spread():
    rng = np.random.default_rng(0)
    u = rng.random(200000)
    x = _truncnorm(u, 0.02, 0.03)
    assert np.abs(x).max() <= 0.03
    # The std of N(0, s) truncated at 1.5 s is 0.7370 s (closed form).
    assert x.std() == pytest.approx(0.7370 * 0.02, rel=0.01)
    wide = _truncnorm(u, 0.02, 1.0)
    assert wide.std() == pytest.approx(0.02, rel=0.01)
    assert np.all(_truncnorm(u[:10], 0.0, 0.1) == 0)


def test_samples_respect_config_and_bounds():
    cfg = _cfg({"objects": {"box": {"trans_sigma_m": [0.02, 0.01, 0], "trans_bound_m": [0.03, 0.01, 0],
                                    "rot_sigma_deg": [0, 0, 10], "rot_bound_deg": [0, 0, 15]}},
                "time_scale": {"sigma": 0.1, "bound": 0.2}})
    pb = sample_perturbations(perturb_spec(cfg), 2, 500, seed=3)
    o = pb.objects[:, 0]
    assert np.abs(o[:, 0]).max() <= 0.03 and np.abs(o[:, 1]).max() <= 0.01 and np.all(o[:, 2] == 0)
    assert np.abs(np.degrees(o[:, 5])).max() <= 15 and np.all(o[:, 3:5] == 0)
    assert np.abs(pb.time_scale - 1).max() <= 0.2 and pb.time_scale.std() > 0.05
    assert np.all(pb.goal_noise == 0) and np.all(pb.task == 0)
    rec = pb.record(7)
    assert rec["index"] == 7 and set(rec["objects"]) == {"box"}


def test_demo_i_does_not_depend_on_n_or_other_options():
    base = {"objects": {"box": {"trans_sigma_m": 0.02}}}
    a = sample_perturbations(perturb_spec(_cfg(base)), 2, 40, seed=1)
    b = sample_perturbations(perturb_spec(_cfg(base)), 2, 10, seed=1, start_index=30)
    np.testing.assert_array_equal(a.objects[30:], b.objects)
    more = {**base, "time_scale": {"sigma": 0.1}, "task": {"trans_sigma_m": 0.01}}
    c = sample_perturbations(perturb_spec(_cfg(more)), 2, 40, seed=1)
    np.testing.assert_array_equal(a.objects, c.objects)


def test_delta_transform_world_and_local():
    ref = np.eye(4)
    ref[:3, :3] = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    ref[:3, 3] = [0.5, 0.1, 0.0]
    raw = np.array([[0.01, 0.0, 0.0, 0.0, 0.0, np.pi / 2]])
    dw = delta_transform(raw, ref, "world")[0]
    # World frame: the origin moves by +x world, and turns about world z through its own origin.
    np.testing.assert_allclose((dw @ ref)[:3, 3], [0.51, 0.1, 0.0], atol=1e-12)
    dl = delta_transform(raw, ref, "local")[0]
    # Local frame: +x of the object, which points along world +y.
    np.testing.assert_allclose((dl @ ref)[:3, 3], [0.5, 0.11, 0.0], atol=1e-12)
    np.testing.assert_allclose((dl @ ref)[:3, :3], ref[:3, :3] @ Rotation.from_euler("z", 90, degrees=True).as_matrix(),
                               atol=1e-12)
