"""metrics.json describes what is stored: for a rendered run (demos resampled at render.rate_hz)
``fte eval`` of its demos.h5 gives metrics.json's summary; and ``fte segment --task`` reads the
task's demo."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from conftest import small_cameras
from fte.cli import main


@pytest.fixture(scope="module")
def rendered_small(tmp_path_factory):
    root = tmp_path_factory.mktemp("stored")
    assert main(["example", "write", "write-a", str(root / "task")]) == 0
    cfg = yaml.safe_load((root / "task" / "task.yaml").read_text())
    small_cameras(cfg, 32, 24, on_links=False)  # the cameras on the robot's links need the robot
    cfg["render"]["rate_hz"] = 5.0
    cfg.pop("robot", None)  # the procedural gripper: fast; the robot stage does not change what is compared
    (root / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    out = root / "out"
    assert main(["synth", str(root / "task" / "task.yaml"), "--out", str(out), "--num-demos", "2", "--render",
                 "--no-plots", "--quiet"]) == 0
    return root, out


def test_eval_of_a_rendered_run_gives_its_metrics_json(rendered_small, tmp_path):
    root, out = rendered_small
    mj = json.loads((out / "metrics.json").read_text())
    assert main(["eval", str(out / "demos.h5"), "--expert", str(root / "task" / "expert.h5"),
                 "--task", str(root / "task" / "task.yaml"), "--out", str(tmp_path / "ev.json"), "--quiet"]) == 0
    ev = json.loads((tmp_path / "ev.json").read_text())
    geometry = ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m", "goal_err_ori_rad", "writing_error", "collided",
                "min_clearance")
    common = [k for k in geometry if k in mj["summary"]]
    assert {"dtw_pos_m", "goal_err_pos_m", "writing_error", "collided"} <= set(common)
    for k in common:
        assert k in ev["summary"], k
        for stat in ("mean", "max"):
            # demos.h5 stores float32 (the paper's schema): 3e-8 m at these positions.
            np.testing.assert_allclose(ev["summary"][k][stat], mj["summary"][k][stat], rtol=1e-6, atol=1e-7,
                                       err_msg=f"{k} {stat}")
    # The full-rate path's numbers are kept beside them, labelled; there the goals are met
    # exactly (the segment ends at its goal), while the stored 5 Hz samples at the boundaries
    # are up to half a period away from them.
    assert "5 Hz" in mj["metrics_samples"]
    full = mj["full_rate"]["summary"]
    assert full["goal_err_pos_m"]["max"] < 1e-5
    assert mj["summary"]["goal_err_pos_m"]["max"] > 10 * full["goal_err_pos_m"]["max"]


def test_segment_reads_the_tasks_demo_key(tmp_path, capsys):
    from fte.demo import make_demo
    from fte.io.loaders import load_demo
    from fte.io.teleop_h5 import write_teleop_h5

    assert main(["example", "write", "write-a", str(tmp_path / "task")]) == 0
    expert = load_demo(tmp_path / "task" / "expert.h5")
    n = 50
    t = np.arange(n) / 10.0
    other = make_demo(t, np.stack([0.4 + 0.01 * t, 0.1 * t, np.full(n, 0.2)], 1), np.tile([1.0, 0, 0, 0], (n, 1)),
                      np.zeros(n), marks=[20], source="other")
    write_teleop_h5(tmp_path / "two.h5", [other, expert], keys=["demo_0", "demo_1"])
    cfg = yaml.safe_load((tmp_path / "task" / "task.yaml").read_text())
    cfg["expert"], cfg["demo_key"] = "../two.h5", "demo_1"
    (tmp_path / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    assert main(["segment", str(tmp_path / "two.h5"), "--task", str(tmp_path / "task" / "task.yaml")]) == 0
    out = capsys.readouterr().out
    assert f"{expert.n} samples" in out and "7 segments" in out and "stroke 2" in out
    # --demo-key still picks another one
    assert main(["segment", str(tmp_path / "two.h5"), "--task", str(tmp_path / "task" / "task.yaml"),
                 "--demo-key", "demo_0"]) == 0
    assert "50 samples" in capsys.readouterr().out
