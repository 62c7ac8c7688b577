"""``fte bench`` and ``fte synth --method``: every method on the same samples, metrics that match ``fte eval``."""

from __future__ import annotations

import json

import _metric_reference as R  # tests/_metric_reference.py
import numpy as np
import pytest

from fte.cli import main
from fte.pipeline import run_eval


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "write-a"
    assert main(["bench", "--example", "write-a", "--out", str(out), "--num-demos", "6", "--quiet"]) == 0
    return out


def test_bench_writes_every_method(bench_run):
    res = json.loads((bench_run / "bench.json").read_text())
    assert set(res["methods"]) == {"fte", "fte-oa", "trajopt", "planner", "mplib"}
    for m, e in res["methods"].items():
        for k in ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m", "writing_error", "collided", "min_clearance"):
            assert k in e["summary"], (m, k)
        assert e["time_per_demo_s"] > 0
        assert e["summary"]["goal_err_pos_m"]["max"] < 5e-3  # every method reaches every goal
    assert res["methods"]["trajopt"]["opt_cost_decreased_share"] == 1.0
    assert res["methods"]["planner"]["plan_failures"] == 0
    assert res["methods"]["mplib"]["plan_failures"] == 0
    assert res["speedup_reference"] == "fte-oa"
    table = (bench_run / "bench.md").read_text()
    assert "| writing error |" in table and "| time per demo [ms] |" in table
    assert (bench_run / "plots" / "bench_metrics.png").stat().st_size > 1000
    assert (bench_run / "plots" / "bench_paths.png").stat().st_size > 1000


def test_same_samples_for_every_method(bench_run):
    import h5py

    goals = {}
    for m in ("fte", "trajopt", "planner", "mplib"):
        with h5py.File(bench_run / m / "demos.h5", "r") as f:
            goals[m] = np.stack([f[f"data/demo_{i}"].attrs["fte_goals_pos"] for i in range(6)])
    np.testing.assert_array_equal(goals["fte"], goals["trajopt"])
    np.testing.assert_array_equal(goals["fte"], goals["planner"])
    np.testing.assert_array_equal(goals["fte"], goals["mplib"])


@pytest.mark.parametrize("method", ["fte-oa", "trajopt", "planner", "mplib"])
def test_bench_metrics_match_fte_eval(bench_run, method):
    res = json.loads((bench_run / "bench.json").read_text())["methods"][method]["summary"]
    ev = run_eval(bench_run / method / "demos.h5", bench_run / "example" / "expert.h5",
                  cfg=bench_run / "example" / "task.yaml", quiet=True)["summary"]
    for k in ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m"):
        assert ev[k]["mean"] == pytest.approx(res[k]["mean"], rel=1e-3, abs=1e-6), k
    assert ev["writing_error"]["mean"] == pytest.approx(res["writing_error"]["mean"], abs=0.01)


@pytest.mark.parametrize("method", ["fte-oa", "trajopt", "planner"])
def test_bench_metrics_match_a_plain_numpy_reference(bench_run, method):
    # The DTW and goal-error summaries of bench.json, recomputed from the arrays in demos.h5 by
    # the plain-numpy reference (not fte's metric code); demos.h5 holds float32 poses.
    res = json.loads((bench_run / "bench.json").read_text())["methods"][method]["summary"]
    (expert,) = R.read_demos(bench_run / "example" / "expert.h5")
    demos = R.read_demos(bench_run / method / "demos.h5")
    want = {
        "dtw_pos_m": [R.dtw_position(expert["pos"], d["pos"]) for d in demos],
        "dtw_ori_rad": [R.dtw_orientation(expert["quat"], d["quat"]) for d in demos],
        "goal_err_pos_m": [R.goal_error(d["pos"], d["attrs"]["fte_goals_pos"], d["attrs"]["fte_segment_bounds"])
                           for d in demos],
    }
    for k, v in want.items():
        for stat, f in (("mean", np.mean), ("min", np.min), ("max", np.max)):
            assert res[k][stat] == pytest.approx(f(v), rel=1e-4, abs=1e-6), (k, stat)


def test_synth_with_a_baseline_method(tmp_path):
    out = tmp_path / "p"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--num-demos", "4", "--method", "planner",
                 "--planner-obstacles", "--no-render", "--no-plots", "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "planner" and m["num_demos"] == 4 and "collision_rate" in m
    assert main(["synth", "--example", "write-a", "--out", str(tmp_path / "x"), "--method", "trajopt",
                 "--compare-oa", "--quiet"]) == 1
