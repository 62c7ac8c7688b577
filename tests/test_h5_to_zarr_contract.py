"""demos.h5 and dataset.zarr of one run say the same thing, in the terms of the authors' converter.

The paper authors' Diffusion Policy fork builds its zarr from a teleop HDF5 with ``h5_to_zarr.py``
(``MnAkash/diffusion_policy``). What it reads and how it combines it is re-stated here in our own
words (no code of theirs), with scipy as the quaternion reference:

* demos ``data/demo_<i>`` taken in the integer order of ``<i>``; per demo ``actions`` (T, 10),
  ``obs/arm_q`` (T, 7), ``obs/eef_pos`` (T, 3), ``obs/eef_quat`` (T, 4) as (x, y, z, w) (its
  default ``QUAT_WXYZ = False``), ``obs/gripper`` (T, 1), all with the same T;
* ``data/action`` = the actions; ``data/lowdim_joint_states`` = arm_q; ``data/lowdim_ee_states``
  = [eef_pos, R[:, 0], R[:, 1], gripper] with R of the unit quaternion, in float32;
  ``meta/episode_ends`` = the cumulative T (int64).

A run of the built-in push-pick-place example without images (fast) must satisfy this exactly (up
to float32 rounding of the rot6d); the images and the converter itself run in
``benchmarks/bench_spot_fork.py``, which executes their script on a checkout of their fork.
"""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.cli import main


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("h5zarr") / "out"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--num-demos", "3", "--no-render",
                 "--no-plots", "--no-report", "--quiet"]) == 0
    return out


def _converted(h5_path):
    """The zarr arrays the authors' converter derives from a demos.h5 (re-stated, see above)."""
    cols = {"action": [], "lowdim_joint_states": [], "lowdim_ee_states": []}
    ends, total = [], 0
    with h5py.File(h5_path, "r") as f:
        demos = sorted(f["data"], key=lambda k: int(k.split("_")[-1]))
        for d in demos:
            g = f[f"data/{d}"]
            act, o = g["actions"][()], g["obs"]
            n = act.shape[0]
            shapes = {"actions": act.shape, "arm_q": o["arm_q"].shape, "eef_pos": o["eef_pos"].shape,
                      "eef_quat": o["eef_quat"].shape, "gripper": o["gripper"].shape}
            assert shapes == {"actions": (n, 10), "arm_q": (n, 7), "eef_pos": (n, 3), "eef_quat": (n, 4),
                              "gripper": (n, 1)}, (d, shapes)
            r = Rotation.from_quat(o["eef_quat"][()].astype(np.float64)).as_matrix()  # scipy: (x, y, z, w)
            ee = np.concatenate([o["eef_pos"][()], r[:, :, 0], r[:, :, 1], o["gripper"][()]], axis=1)
            cols["action"].append(act.astype(np.float32))
            cols["lowdim_joint_states"].append(o["arm_q"][()].astype(np.float32))
            cols["lowdim_ee_states"].append(ee)
            total += n
            ends.append(total)
    return {k: np.concatenate(v) for k, v in cols.items()}, np.asarray(ends, dtype=np.int64), len(demos)


def test_the_converter_of_demos_h5_gives_fte_s_zarr(run):
    import zarr

    want, ends, n_demos = _converted(run / "demos.h5")
    z = zarr.open_group(str(run / "dataset.zarr"), mode="r")
    assert n_demos == 3
    got_ends = z["meta/episode_ends"][:]
    assert got_ends.dtype == np.int64
    np.testing.assert_array_equal(got_ends, ends)
    for k in ("action", "lowdim_joint_states"):
        a = z[f"data/{k}"][:]
        assert a.dtype == np.float32 and a.shape == want[k].shape, k
        np.testing.assert_array_equal(a, want[k], err_msg=k)
    ee = z["data/lowdim_ee_states"][:]
    assert ee.dtype == np.float32 and ee.shape == want["lowdim_ee_states"].shape
    # positions and gripper are copied; rot6d is recomputed from the quaternion (float32 rounding)
    np.testing.assert_array_equal(ee[:, :3], want["lowdim_ee_states"][:, :3].astype(np.float32))
    np.testing.assert_array_equal(ee[:, 9], want["lowdim_ee_states"][:, 9].astype(np.float32))
    assert np.abs(ee[:, 3:9] - want["lowdim_ee_states"][:, 3:9]).max() < 1e-6
    # the gripper varies (a constant column would hide a swapped or inverted field)
    assert np.ptp(ee[:, 9]) > 0.1
