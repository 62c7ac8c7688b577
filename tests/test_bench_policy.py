"""benchmarks/bench_policy.py and benchmarks/robomimic_worker.py, the parts that run without torch:
the statistics the policy table is built from, and the worker's absolute-target -> delta-action
conversion against the actions fte's writers store."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import bench_policy  # noqa: E402
import robomimic_worker  # noqa: E402


def _rows(metric: np.ndarray, seeds=(0, 1, 2)) -> list:
    """results.json-like rows: metric (seeds, instances) as each episode's writing error,
    success when it is under 0.15."""
    rows = []
    for s, per in zip(seeds, metric):
        eps = [{"instance_index": i, "writing_error": float(v), "success": bool(v < 0.15)} for i, v in enumerate(per)]
        k = sum(e["success"] for e in eps)
        rows.append({"train_seed": s, "episodes": eps[::-1],  # order must not matter
                     "summary": {"successes": k, "episodes": len(eps)}})
    return rows


def test_paired_difference_of_a_constant_shift_is_that_shift_at_both_levels():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0.2, 0.9, (3, 50))
    shifted = ref + 0.05
    shifted[:, 0] += np.array([-0.01, 0.0, 0.01])  # a spread over the seeds, mean unchanged
    p = bench_policy.paired(_rows(shifted), _rows(ref), "writing_error")
    assert p["mean_diff"] == pytest.approx(0.05)
    lo, hi = p["ci95"]
    assert 0.049 < lo <= 0.05 <= hi < 0.051  # per instance nearly constant
    slo, shi = p["seed_ci95"]
    assert slo < 0.05 < shi  # the seed-level interval is about the same difference, wider
    same = bench_policy.paired(_rows(ref), _rows(ref), "writing_error")
    assert same["mean_diff"] == 0 and same["ci95"] == [0, 0]
    assert same["seed_ci95"][0] == pytest.approx(-same["seed_ci95"][1]) and same["seed_ci95"][1] > 0


def test_welch_interval_is_the_textbook_formula():
    x, y = np.array([0.578, 0.545, 0.628]), np.array([0.547, 0.504, 0.560])
    vx, vy = x.var(ddof=1) / 3, y.var(ddof=1) / 3
    dof = (vx + vy) ** 2 / (vx ** 2 / 2 + vy ** 2 / 2)
    from scipy.stats import t

    h = t.ppf(0.975, dof) * np.sqrt(vx + vy)
    d = x.mean() - y.mean()
    assert bench_policy.welch_ci(x, y) == pytest.approx((d - h, d + h), rel=1e-9)
    assert all(np.isnan(bench_policy.welch_ci([1.0], [2.0, 3.0])))


def test_summary_pools_the_seeds_and_bootstraps_the_instances():
    m = np.array([[0.1, 0.5, 0.1, 0.9], [0.1, 0.1, 0.5, 0.9]])
    s = bench_policy.summarize(_rows(m, seeds=(0, 1)))
    assert [x["successes"] for x in s["success_per_seed"]] == [2, 2]
    assert s["success_pooled"]["successes"] == 4 and s["success_pooled"]["episodes"] == 8
    assert s["writing_error"]["mean"] == pytest.approx(m.mean())
    assert s["writing_error"]["per_seed"] == pytest.approx(m.mean(axis=1).tolist())
    lo, hi = s["writing_error"]["ci95"]
    inst = m.mean(axis=0)
    assert inst.min() <= lo <= m.mean() <= hi <= inst.max()


@pytest.fixture(scope="module")
def write_a_zarr(tmp_path_factory):
    from fte.env import make_env
    from fte.pipeline import run_synth

    out = tmp_path_factory.mktemp("bp") / "run"
    run_synth(make_env("write-a", render=False).unwrapped.cfg, out, num_demos=2, seed=3, render=False, formats=("dp-zarr",),
              plots=False, quiet=True)
    import zarr

    return zarr.open_group(str(out / "dataset.zarr"), mode="r")


def test_absolute_targets_become_the_stored_delta_actions(write_a_zarr):
    # The worker trains on absolute targets (each stored action's resulting ee state) and sends
    # the environment deltas: the conversion must give back what fte's writers stored.
    z = write_a_zarr
    ee = np.asarray(z["data/lowdim_ee_states"][:], np.float64)
    act = np.asarray(z["data/action"][:], np.float64)
    ends = z["meta/episode_ends"][:]
    a0, a1 = 0, int(ends[0])
    worst = 0.0
    for t in range(a0, a1 - 8, 7):
        d = robomimic_worker._deltas(ee[t], ee[t + 1:t + 9], "columns")
        worst = max(worst, np.abs(d - act[t:t + 8]).max())
    assert worst < 1e-5, worst
    # and a wrong rot6d layout is caught by the same comparison (the test can fail)
    d = robomimic_worker._deltas(ee[a0 + 40], ee[a0 + 41:a0 + 49], "rows")
    assert np.abs(d - act[a0 + 40:a0 + 48])[:, 3:9].max() > 1e-3


def _image_args(tmp_path, cameras=("front",), size=(24, 32)):
    import argparse

    return argparse.Namespace(work=tmp_path, cameras=list(cameras), image_size=list(size), obs="image")


def test_image_rig_keeps_the_example_but_its_cameras(tmp_path):
    from fte.config import load_config
    from fte.env.instances import load_task

    ex = load_task("push-pick-place")
    cfg = load_config(bench_policy.image_task(_image_args(tmp_path, ("front", "hand"), (96, 128)), "push-pick-place"))
    assert [c.name for c in cfg.cameras] == ["front", "hand"]
    assert all((c.width, c.height, c.sensor) == (128, 96, None) for c in cfg.cameras)
    hand = {c.name: c for c in ex.cameras}["hand"]  # intrinsics of its 640x480 sensor
    fx, fy, cx, cy = cfg.cameras[1].intrinsics
    assert (fx, fy, cx, cy) == pytest.approx([hand.intrinsics[0] / 5, hand.intrinsics[1] / 5, 64.0, 48.0])
    assert cfg.objects.keys() == ex.objects.keys() and cfg.perturb == ex.perturb and cfg.synth == ex.synth
    assert cfg.render.enabled and list(cfg.output.formats) == ["dp-zarr"]
    # the example's own size keeps that camera as it is (sensor-size render and shrink)
    own = load_config(bench_policy.image_task(_image_args(tmp_path / "own", ("hand",), (240, 320)), "push-pick-place"))
    assert own.cameras[0] == hand
    with pytest.raises(SystemExit, match="no camera"):
        bench_policy.image_task(_image_args(tmp_path / "bad", ("wrist",)), "push-pick-place")


def test_image_dataset_converts_to_one_current_frame_per_camera(tmp_path):
    import h5py
    import zarr

    from fte.config import load_config
    from fte.pipeline import run_synth

    cfg = load_config(bench_policy.image_task(_image_args(tmp_path), "push-pick-place"))
    run_synth(cfg, tmp_path / "run", num_demos=1, seed=3, render=True, formats=("dp-zarr",), plots=False, quiet=True)
    zp = str(tmp_path / "run" / "dataset.zarr")
    z = zarr.open_group(zp, mode="r")
    keys = ["lowdim_ee_states", "lowdim_joint_states", "rgb_"]
    sc = robomimic_worker.convert(zp, str(tmp_path / "rm.hdf5"), prefixes=tuple(keys))
    assert sc["base_keys"] == ["lowdim_ee_states", "lowdim_joint_states", "rgb_images_1", "step"]
    assert "rgb_images_1" in sc["obs_keys"] and "rgb_images_1_prev1" not in sc["obs_keys"]
    assert "lowdim_ee_states_prev1" in sc["obs_keys"] and "rgb_images_1" not in sc["obs_norm"]
    with h5py.File(tmp_path / "rm.hdf5", "r") as f:
        img = f["data/demo_0/obs/rgb_images_1"]
        assert img.dtype == np.uint8 and img.shape[1:] == (24, 32, 3)
        np.testing.assert_array_equal(img[:], z["data/rgb_images_1"][:len(img)])  # as stored, channel order too
        assert not any(k.startswith("lowdim_object_") for k in f["data/demo_0/obs"])  # the images must show them
        assert img[:].std() > 5  # a picture, not a blank


def test_failed_checks_count_each_failing_predicate_once_per_episode():
    eps = [{"predicates": {"moved": True, "lifted": False, "inside": False}},
           {"predicates": {"moved": True, "lifted": True, "inside": False}},
           {"predicates": {"moved": True, "lifted": True, "inside": True}}]
    d = bench_policy.failed_checks([{"episodes": eps}, {"episodes": eps[:1]}])
    assert d == {"lifted": 2, "inside": 3, None: 1}
    md = "\n".join(bench_policy.failed_checks_md("t", {"fte": [{"episodes": eps}]}, ["fte", "trajopt"]))
    assert "| fte | 3 | 2 | 1 | 0 |" in md  # columns: inside, lifted, moved (sorted; a check never failed too)


def test_data_made_from_an_older_example_are_refused(tmp_path):
    import argparse

    import yaml

    from fte.examples import write_example

    data = tmp_path / "work" / "push-pick-place" / "fte-oa" / "data"
    path = write_example("push-pick-place", data / "example", scene_assets=False)  # as fte synth --example keeps it
    assert bench_policy.stale_example_keys("push-pick-place", data) == []
    raw = yaml.safe_load(path.read_text())
    raw["retime"] = {"enabled": False}  # the example before its expert was retimed
    raw["cameras"] = raw["cameras"][:1]
    path.write_text(yaml.safe_dump(raw))
    assert bench_policy.stale_example_keys("push-pick-place", data) == ["cameras", "retime"]
    (data / "dataset.zarr" / "meta").mkdir(parents=True)
    a = argparse.Namespace(work=tmp_path / "work", obs="lowdim")
    with pytest.raises(SystemExit, match="differs in retime"):
        bench_policy.prepare_data(a, "push-pick-place", "fte-oa")
