"""The ``fte`` command end to end on the built-in examples (small N)."""

from __future__ import annotations

import argparse
import json

import _metric_reference as R  # tests/_metric_reference.py
import h5py
import numpy as np
import pytest

from fte.cli import main
from fte.io.actions import poses_from_actions
from fte.rotations import geodesic_angle


def test_example_list(capsys):
    assert main(["example", "list"]) == 0
    out = capsys.readouterr().out
    for name in ("sweep", "push-pick-place", "write-a"):
        assert name in out


def test_example_write(tmp_path):
    assert main(["example", "write", "sweep", str(tmp_path / "ex")]) == 0
    assert (tmp_path / "ex" / "task.yaml").is_file() and (tmp_path / "ex" / "expert.h5").is_file()
    assert main(["example", "write", "nope", str(tmp_path / "x")]) == 1


@pytest.fixture(scope="module")
def synth_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "write-a"
    assert main(["synth", "--example", "write-a", "--out", str(out), "--num-demos", "12", "--seed", "4", "--quiet"]) == 0
    return out


def test_synth_writes_the_teleop_schema(synth_run):
    with h5py.File(synth_run / "demos.h5", "r") as f:
        keys = sorted(f["data"].keys())
        assert len(keys) == 12 and "demo_0" in keys and "demo_11" in keys
        g = f["data/demo_3"]
        t_n = g["obs/eef_pos"].shape[0]
        assert g["obs/eef_pos"].shape == (t_n, 3)
        assert g["obs/eef_quat"].shape == (t_n, 4)
        assert g["obs/gripper"].shape == (t_n, 1)
        assert g["obs/t"].shape == (t_n, 1)
        assert g["actions"].shape == (t_n, 10)
        assert g.attrs["fte_seed"] == 4 and g.attrs["fte_index"] == 3
        assert "board" in json.loads(g.attrs["fte_perturbation"])["objects"]
        pos, quat, act = g["obs/eef_pos"][:], g["obs/eef_quat"][:], g["actions"][:]
    # The actions integrate back to the stored poses.
    p2, q2 = poses_from_actions(pos[0], quat[0], act)
    assert np.abs(p2 - pos).max() < 1e-5
    assert geodesic_angle(q2, quat).max() < 1e-4


def test_synth_metrics_and_plots(synth_run):
    m = json.loads((synth_run / "metrics.json").read_text())
    assert m["num_demos"] == 12 and len(m["per_demo"]) == 12
    for k in ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m", "writing_error"):
        assert set(m["summary"][k]) >= {"mean", "std"}
    assert m["summary"]["writing_error"]["mean"] < 0.078
    assert m["summary"]["goal_err_pos_m"]["max"] < 1e-3
    assert m["synthesis_wall_time_s"] > 0
    for p in ("overlay_3d.png", "overlay_top.png", "dtw_hist.png", "letters.png"):
        assert (synth_run / "plots" / p).stat().st_size > 1000


def test_eval_matches_synth(synth_run, tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["eval", str(synth_run / "demos.h5"), "--expert", str(synth_run / "example" / "expert.h5"),
               "--task", str(synth_run / "example" / "task.yaml"), "--out", str(out), "--quiet"])
    assert rc == 0
    ev = json.loads(out.read_text())
    sy = json.loads((synth_run / "metrics.json").read_text())
    for k in ("dtw_pos_m", "dtw_ori_rad", "goal_err_pos_m", "writing_error"):
        a = [r[k] for r in ev["per_demo"]]
        b = [r[k] for r in sy["per_demo"]]
        # demos.h5 stores float32 poses: metrics agree to float32 precision.
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6 if k != "writing_error" else 0.02)


def test_synth_metrics_match_a_plain_numpy_reference(synth_run):
    # metrics.json's per-demo DTW and goal errors, recomputed from the arrays in demos.h5 by the
    # plain-numpy reference (not fte's metric code); demos.h5 holds float32 poses.
    sy = json.loads((synth_run / "metrics.json").read_text())["per_demo"]
    (expert,) = R.read_demos(synth_run / "example" / "expert.h5")
    demos = R.read_demos(synth_run / "demos.h5")
    assert len(demos) == len(sy) == 12
    want = {
        "dtw_pos_m": [R.dtw_position(expert["pos"], d["pos"]) for d in demos],
        "dtw_ori_rad": [R.dtw_orientation(expert["quat"], d["quat"]) for d in demos],
        "goal_err_pos_m": [R.goal_error(d["pos"], d["attrs"]["fte_goals_pos"], d["attrs"]["fte_segment_bounds"])
                           for d in demos],
    }
    for k, v in want.items():
        np.testing.assert_allclose([r[k] for r in sy], v, rtol=1e-4, atol=1e-6, err_msg=k)


def test_segment_command(synth_run, tmp_path, capsys):
    png = tmp_path / "seg.png"
    assert main(["segment", str(synth_run / "example" / "expert.h5"), "--task", str(synth_run / "example" / "task.yaml"),
                 "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert "7 segments" in out and "stroke 2" in out
    assert png.stat().st_size > 1000


def test_errors_are_one_line_and_nonzero(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "missing.yaml"), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("fte: error:") and "missing.yaml" in err and "\n" not in err
    assert main(["synth", "--out", str(tmp_path / "o")]) == 1
    assert not (tmp_path / "o" / "demos.h5").exists()


def test_align_command(tmp_path, capsys):
    # A scene written in a scaled, turned, shifted frame is recovered from points in the robot frame.
    from scipy.spatial.transform import Rotation

    from fte.io.splat import write_ply
    from fte.scene.align import load_transform
    from fte.scene.procedural import box_gaussians
    from fte.scene.transform import Sim3, transform_scene

    robot = box_gaussians((0.4, 0.3, 0.1), spacing=0.01, seed=1)
    robot = type(robot).concat([robot, transform_scene(box_gaussians((0.1, 0.1, 0.2), spacing=0.01, seed=2),
                                                       Sim3(1.0, np.eye(3), (0.1, 0.05, 0.15)))])
    true = Sim3(1.7, Rotation.from_euler("xyz", [10, -5, 25], degrees=True).as_matrix(), (0.3, -0.2, 0.1))
    write_ply(tmp_path / "scan.ply", transform_scene(robot, true.inverse()))
    np.save(tmp_path / "target.npy", robot.means.astype(np.float64))
    out = tmp_path / "T.json"
    assert main(["align", str(tmp_path / "scan.ply"), "--target", str(tmp_path / "target.npy"), "--scale",
                 "--out", str(out)]) == 0
    t = load_transform(out)
    assert t.scale == pytest.approx(1.7, rel=1e-3)
    np.testing.assert_allclose(t.rotation, true.rotation, atol=2e-3)
    np.testing.assert_allclose(t.translation, true.translation, atol=2e-3)
    assert "wrote" in capsys.readouterr().out


def test_every_option_and_positional_has_help():
    from fte.cli import EXAMPLE_NAMES, build_parser
    from fte.examples import list_examples

    assert tuple(sorted(EXAMPLE_NAMES)) == tuple(sorted(e.name for e in list_examples()))
    parser = build_parser()
    missing = []

    def walk(p, name):
        for act in p._actions:
            if act.help is None and not isinstance(act, argparse._SubParsersAction):
                missing.append(f"{name} {'/'.join(act.option_strings) or act.dest}")
            if isinstance(act, argparse._SubParsersAction):
                for sub_name, sub in act.choices.items():
                    walk(sub, f"{name} {sub_name}")

    walk(parser, "fte")
    assert not missing, missing
    ex_help = next(a.help for a in parser.fte_commands["synth"]._actions if "--example" in a.option_strings)
    assert all(n in ex_help for n in EXAMPLE_NAMES)


def test_option_mistakes_exit_1_with_the_commands_usage(capsys):
    with pytest.raises(SystemExit) as e:
        main(["synth", "--exmaple", "write-a", "--out", "x"])
    err = capsys.readouterr().err
    assert e.value.code == 1
    assert err.startswith("usage: fte synth") and "did you mean --example?" in err
    with pytest.raises(SystemExit) as e:
        main(["bench", "--example", "write-a"])  # --out missing
    err = capsys.readouterr().err
    assert e.value.code == 1 and err.startswith("usage: fte bench") and "--out" in err.splitlines()[-1]


def test_eval_reports_collisions_of_a_scene_task(tmp_path, capsys):
    # fte eval with --task builds the task scene and measures collided/min_clearance as synthesis
    # does: on the demos fte synth wrote (full rate: no dataset), the two agree.
    import yaml

    from fte.examples import write_example

    task = write_example("push-pick-place", tmp_path / "ex", scene_assets=False)
    cfg = yaml.safe_load(task.read_text())
    cfg["output"]["formats"] = []
    cfg["robot"]["reject_arm_collisions"] = False  # keep the colliding demos this test measures
    task.write_text(yaml.safe_dump(cfg, sort_keys=False))
    out = tmp_path / "out"
    assert main(["synth", str(task), "--out", str(out), "--num-demos", "24", "--no-avoid", "--no-render",
                 "--no-plots", "--no-report", "--quiet"]) == 0
    synth = json.loads((out / "metrics.json").read_text())
    assert main(["eval", str(out / "demos.h5"), "--expert", str(task.parent / "expert.h5"), "--task", str(task),
                 "--out", str(tmp_path / "m.json"), "--quiet"]) == 0
    ev = json.loads((tmp_path / "m.json").read_text())
    assert "min_clearance" in ev["summary"] and "collision_rate" in ev
    a = np.array([r["min_clearance"] for r in synth["per_demo"]])
    b = np.array([r["min_clearance"] for r in ev["per_demo"]])
    np.testing.assert_allclose(b, a, atol=2e-3)  # float32 storage of the positions
    assert any(r["collided"] for r in synth["per_demo"])  # the test sees collisions
    assert [r["collided"] for r in ev["per_demo"]] == [r["collided"] for r in synth["per_demo"]]
