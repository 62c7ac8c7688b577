"""The robot in the task and the pipeline: the robot: section, joint paths in every file, feasibility
flags and deterministic redraws, bad input, joint-space eval, alignment to the robot via the CLI."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml
from _metric_reference import dtw_mean_cost, resample_pos
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation

from conftest import small_cameras
from fte.cli import main
from fte.config import load_config
from fte.errors import FteError
from fte.motion.perturb import demo_rng, sample_perturbations

pytest.importorskip("pinocchio")

SPOT = ["arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1", "arm_f1x"]
#: A joint speed limit the write-a demos exceed about half the time (their fastest joint moves at
#: about 1.0-1.3 rad/s), so that runs reject and redraw.
TIGHT = 1.1


def _task(tmp_path, **robot):
    assert main(["example", "write", "write-a", str(tmp_path / "task")]) == 0
    p = tmp_path / "task" / "task.yaml"
    cfg = yaml.safe_load(p.read_text())
    cfg["robot"].update(robot)
    p.write_text(yaml.safe_dump(cfg))
    return p


# ----------------------------------------------------------------------------------------------
# redraw streams


def test_attempts_are_blocks_of_the_demo_stream():
    from fte.config import config_from_dict
    from fte.examples import get_example
    from fte.task import perturb_spec

    spec = perturb_spec(config_from_dict(get_example("push-pick-place").config()))
    k = 6
    base = sample_perturbations(spec, k, 10, seed=4)
    same = sample_perturbations(spec, k, 10, seed=4, attempt=0)
    np.testing.assert_array_equal(base.objects, same.objects)
    assert base.attempt is None and "attempt" not in base.record(3)
    # attempt r of demo i: the (r+1)-th block drawn from demo i's own generator, one demo at a time
    width = (2 + len(spec.options.objects) + k) * 6 + 1
    att = np.array([0, 3, 1, 0, 2, 5, 0, 0, 1, 2])
    pb = sample_perturbations(spec, k, 10, seed=4, attempt=att)
    for i in (1, 5):
        rng = demo_rng(4, i)
        for _ in range(att[i] + 1):
            u = rng.random(width)
        one = sample_perturbations(spec, k, 1, seed=4, index=[i], attempt=att[i])
        np.testing.assert_array_equal(one.objects[0], pb.objects[i])
        np.testing.assert_array_equal(one.time_scale, pb.time_scale[i:i + 1])
        # the time scale is the last uniform of the block: truncated Gaussian by inverse CDF
        from fte.options import truncnorm_from_uniform

        ts = spec.options.time_scale
        assert pb.time_scale[i] == pytest.approx(1 + truncnorm_from_uniform(u[-1], ts.sigma, ts.bound))
    assert pb.record(1)["attempt"] == 3
    np.testing.assert_array_equal(pb.objects[att == 0], base.objects[att == 0])
    assert not np.allclose(pb.objects[1], base.objects[1])


# ----------------------------------------------------------------------------------------------
# the stage


@pytest.fixture(scope="module")
def prepared(tmp_path_factory):
    from fte.pipeline import prepare
    from fte.task import plan_task
    from fte.task.robot import task_robot

    p = _task(tmp_path_factory.mktemp("stage"), velocity_limits=[TIGHT] * 6, max_redraws=3)
    cfg = load_config(p)
    demo, model = prepare(cfg)
    return cfg, demo, model, plan_task(cfg), task_robot(cfg)


def _speed_ratio(q, t, limit):
    """Largest |dq/dt| over the limit per demo (plain numpy, independent of fte.robot)."""
    return np.array([(np.abs(np.diff(qi, axis=0)) / np.diff(ti)[:, None]).max() / limit for qi, ti in zip(q, t)])


def test_redraws_are_deterministic_and_leave_feasible_demos(prepared):
    from fte.joint_space import joint_space
    from fte.methods import synthesize_method

    cfg, demo, model, plan, robot = prepared
    res6 = synthesize_method("fte", model, plan, 6, 0)
    js6 = joint_space(robot, model, plan, res6, demo, method="fte", seed=0)
    r = js6.report
    assert r["before_rejection"]["infeasible_share_by_reason"]["velocity"] > 0  # the tight limit bites
    assert r["redraws"]["total"] > 0
    b = js6.result.batch
    assert b.extras["arm_q"].shape == b.pos.shape[:2] + (7,) and js6.joint_names == tuple(SPOT)
    # every written demo is feasible by an independent check of its joints' speeds
    assert (_speed_ratio(b.extras["arm_q"][..., :6], b.t, TIGHT) <= 1 + 1e-9).all()
    # the gripper column is the gripper map of the gripper value
    np.testing.assert_allclose(b.extras["arm_q"][..., 6], -0.8 + 0.8 * np.clip(b.gripper, 0, 1))
    # demo i is the same whatever the batch: the first 3 of 6 are the 3 of a run of 3
    res3 = synthesize_method("fte", model, plan, 3, 0)
    js3 = joint_space(robot, model, plan, res3, demo, method="fte", seed=0)
    i6 = list(js6.result.perturbations.index)
    for j, i in enumerate(js3.result.perturbations.index):
        if i in i6:
            np.testing.assert_array_equal(js3.result.batch.pos[j], b.pos[i6.index(i)])
            np.testing.assert_array_equal(js3.result.batch.extras["arm_q"][j], b.extras["arm_q"][i6.index(i)])
    # a redrawn demo is exactly its attempt synthesized on its own
    k = int(np.flatnonzero(js6.attempts > 0)[0])
    i, a = int(js6.result.perturbations.index[k]), int(js6.attempts[k])
    alone = synthesize_method("fte", model, plan, seed=0, index=[i], attempt=a)
    np.testing.assert_array_equal(alone.batch.pos[0], b.pos[k])
    assert js6.demo_attrs(k) == {"fte_feasible": True, "fte_infeasible_reasons": [], "fte_attempt": a}


def test_keep_infeasible_writes_every_demo_flagged(tmp_path):
    p = _task(tmp_path, velocity_limits=[TIGHT] * 6)
    out = tmp_path / "out"
    assert main(["synth", str(p), "--out", str(out), "--num-demos", "4", "--no-render", "--no-plots", "--quiet",
                 "--keep-infeasible"]) == 0
    m = json.loads((out / "metrics.json").read_text())["robot"]
    assert m["redraws"]["total"] == 0 and not m["reject_infeasible"]
    with h5py.File(out / "demos.h5", "r") as f:
        assert [n.decode() for n in f["arm_joint_names"][()]] == SPOT
        keys = sorted(f["data"].keys())
        assert len(keys) == 4
        flags, ratios = [], []
        for k in keys:
            g = f["data"][k]
            flags.append(bool(g.attrs["fte_feasible"]))
            reasons = json.loads(g.attrs["fte_infeasible_reasons"])
            assert (not flags[-1]) == ("velocity" in reasons)
            ratios.append(_speed_ratio(g["obs/arm_q"][()][None, :, :6].astype(np.float64),
                                       g["obs/t"][()][None, :, 0], TIGHT)[0])
    ratios = np.array(ratios)
    assert not all(flags) and any(flags)
    # float32 joints in the file: the flag agrees with the file's own speeds away from the limit
    assert (ratios[np.array(flags)] < 1 + 1e-3).all() and (ratios[~np.array(flags)] > 1 - 1e-3).all()


def test_expert_arm_q_starts_the_ik():
    from fte.demo import make_demo
    from fte.joint_space import check_expert, start_configuration
    from fte.robot import load_robot, spot_arm_options, tool_poses

    r = load_robot(spot_arm_options())
    t = np.linspace(0, 2, 41)
    q = r.rest_q + 0.3 * np.sin(np.pi * t / 2)[:, None] * np.array([0.5, 0.4, -0.3, 0.6, 0.5, -0.4])
    T = tool_poses(r, q)
    joints = np.concatenate([q, np.full((len(t), 1), -1.57)], 1)
    d = make_demo(t, T[:, :3, 3], Rotation.from_matrix(T[:, :3, :3]).as_quat(), np.zeros(len(t)),
                  joints=joints, joint_names=SPOT, source="known.h5")
    q0, src = start_configuration(r, d)
    assert src == "expert arm_q"
    np.testing.assert_allclose(q0, q[0])
    ik = check_expert(r, d, q0)
    np.testing.assert_allclose(ik.q[0], q, atol=1e-6)  # the expert comes back to its recorded joints


# ----------------------------------------------------------------------------------------------
# bad input: one FteError naming the file and the item, nothing written


def _bad_urdf(tmp_path, text):
    import shutil

    from fte.robot import spot_arm_urdf

    d = tmp_path / "arm"
    shutil.copytree(spot_arm_urdf().parent, d)
    (d / "spot_arm.urdf").write_text(text(spot_arm_urdf().read_text()))
    return str(d / "spot_arm.urdf")


@pytest.mark.parametrize("case", ["unparsable", "mesh", "tool_frame", "joint", "base", "arm_q"])
def test_bad_robot_input_is_one_error_and_nothing_written(tmp_path, capsys, case):
    robot = {}
    if case == "unparsable":
        robot = {"urdf": _bad_urdf(tmp_path, lambda s: s.replace("</robot>", ""))}
        want = ["spot_arm.urdf", "not a parsable URDF"]
    elif case == "mesh":
        robot = {"urdf": _bad_urdf(tmp_path, lambda s: s.replace("arm_link_el0.obj", "nope.obj", 1))}
        want = ["spot_arm.urdf", "nope.obj", "not found"]
    elif case == "tool_frame":
        robot = {"tool_frame": "arm_tool_nowhere"}
        want = ["spot_arm.urdf", "robot.tool_frame", "arm_tool_nowhere"]
    elif case == "joint":
        robot = {"arm_joints": ["arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr9"]}
        want = ["spot_arm.urdf", "robot.arm_joints", "arm_wr9"]
    elif case == "base":
        robot = {"base": {"pos": [3.0, 3.0, 0.0]}}
        want = ["expert.h5", "cannot reach the expert's own path", "robot.base"]
    p = _task(tmp_path, **robot)
    if case == "arm_q":
        from fte.io.loaders import load_demo
        from fte.io.teleop_h5 import write_teleop_h5

        d = load_demo(p.parent / "expert.h5")
        from dataclasses import replace

        write_teleop_h5(p.parent / "expert.h5", [replace(d, joints=np.zeros((d.n, 4)))], keys=["demo_0"])
        want = ["expert.h5", "arm_q", "4 columns"]
    out = tmp_path / "out"
    rc = main(["synth", str(p), "--out", str(out), "--num-demos", "2", "--no-render", "--no-plots", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 1 and err.count("fte: error:") == 1, err
    for w in want:
        assert w in err, (w, err)
    assert not out.exists() or not [x for x in out.iterdir()], list(out.iterdir())


# ----------------------------------------------------------------------------------------------
# eval in joint space, alignment to the robot


def test_eval_reports_joint_space_metrics(tmp_path):
    from fte.io.loaders import load_demo
    from fte.io.teleop_h5 import write_teleop_h5
    from fte.robot import load_robot, spot_arm_options, tool_poses

    p = _task(tmp_path)
    out = tmp_path / "out"
    assert main(["synth", str(p), "--out", str(out), "--num-demos", "3", "--no-render", "--no-plots", "--quiet"]) == 0
    # an expert with joints: its IK from the synthesized demos' robot (any joint path will do)
    r = load_robot(spot_arm_options())
    d = load_demo(p.parent / "expert.h5")
    qe = r.rest_q + 0.2 * np.sin(np.linspace(0, 3, d.n))[:, None]
    T = tool_poses(r, qe)
    from dataclasses import replace

    ex = replace(d, joints=np.concatenate([qe, np.zeros((d.n, 1))], 1), joint_names=tuple(SPOT))
    write_teleop_h5(tmp_path / "expert_q.h5", [ex], keys=["demo_0"])
    assert T.shape[0] == d.n
    assert main(["eval", str(out / "demos.h5"), "--expert", str(tmp_path / "expert_q.h5"), "--out",
                 str(tmp_path / "m.json"), "--quiet"]) == 0
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["units"]["dtw_joints_rad"] == "rad"
    with h5py.File(out / "demos.h5", "r") as f:
        for row, k in zip(m["per_demo"], sorted(f["data"].keys(), key=lambda k: int(k.split("_")[1]))):
            q = f["data"][k]["obs/arm_q"][()].astype(np.float64)
            tt = f["data"][k]["obs/t"][()][:, 0]
            e32 = ex.joints.astype(np.float32).astype(np.float64)
            ref = dtw_mean_cost(cdist(resample_pos(e32, 200), resample_pos(q, 200)))
            assert row["dtw_joints_rad"] == pytest.approx(ref, rel=1e-6)
            assert row["max_joint_speed_rad_s"] == pytest.approx((np.abs(np.diff(q, axis=0)) / np.diff(tt)[:, None]).max(),
                                                                 rel=1e-6)


def test_align_to_the_robot_through_the_cli(tmp_path):
    from fte.io.splat import write_ply
    from fte.robot import posed_robot_gaussians, robot_surface
    from fte.scene.align import load_transform
    from fte.scene.transform import Sim3, transform_scene
    from fte.task.robot import task_robot

    p = _task(tmp_path)
    robot = task_robot(load_config(p))
    q = np.array([0.3, -1.0, 1.6, 0.4, 0.7, 1.0])
    # a capture's Gaussians lie on the surface: the discs without their inset
    splat = posed_robot_gaussians(robot, q, 0.0,
                                  surface=robot_surface(robot, spacing_m=0.006, seed=5, inset_ratio=0.0))
    true = Sim3(0.8, Rotation.from_rotvec([0.2, -0.3, 0.7]).as_matrix(), np.array([0.3, -0.9, 0.2]))
    write_ply(tmp_path / "scan.ply", transform_scene(splat, true.inverse()))
    out = tmp_path / "scan.align.json"
    assert main(["align", str(tmp_path / "scan.ply"), "--robot", str(p), "--q", *map(str, q), "--scale",
                 "--out", str(out)]) == 0
    est = load_transform(out)
    assert est.scale == pytest.approx(0.8, rel=5e-3)
    assert np.rad2deg(Rotation.from_matrix(est.rotation @ true.rotation.T).magnitude()) < 0.5
    np.testing.assert_allclose(est.translation, true.translation, atol=3e-3)
    with pytest.raises(FteError, match="expected 6 values"):
        from fte.task.robot import robot_target

        robot_target(task=p, q=[0.0, 1.0])


# ----------------------------------------------------------------------------------------------
# the arm in the images


def test_robot_body_links_are_the_posed_surface():
    from fte.robot import (
        RobotBody,
        load_robot,
        posed_robot_gaussians,
        robot_surface,
        spot_arm_options,
    )

    r = load_robot(spot_arm_options())
    body = RobotBody(r, robot_surface(r, spacing_m=0.01))
    q, g = np.array([0.4, -0.9, 1.5, 0.3, -0.6, 0.8]), 0.3
    ref = posed_robot_gaussians(r, q, g, surface=body.surface)
    P = body.poses(q, g)
    for fast in (True, False):
        parts = [(body.gaussians if fast else body.gaussians_reference)(k, P[k]) for k in range(body.n_links)]
        for f in ("means", "scales", "opacities", "sh"):
            np.testing.assert_allclose(np.concatenate([getattr(p, f) for p in parts]), getattr(ref, f)[body.order],
                                       atol=2e-6)
        qa = np.concatenate([p.quats_wxyz for p in parts]).astype(np.float64)
        qb = ref.quats_wxyz[body.order].astype(np.float64)
        np.testing.assert_allclose(np.abs((qa * qb).sum(1)), 1.0, atol=1e-5)  # same rotation (sign free)


def test_renderer_draws_the_arm_from_the_joints_incrementally_as_in_full(tmp_path):
    from fte.pipeline import prepare
    from fte.robot import solve_ik
    from fte.task import build_task_scene
    from fte.task.render import demo_renderer
    from fte.task.robot import task_robot

    p = _task(tmp_path)
    cfg = yaml.safe_load(p.read_text())
    small_cameras(cfg, 64, 48)
    p.write_text(yaml.safe_dump(cfg))
    cfg = load_config(p)
    demo, _ = prepare(cfg)
    scene = build_task_scene(cfg)
    robot = task_robot(cfg)
    k = np.linspace(0, demo.n - 1, 4).astype(int)
    pos, quat, grip = demo.pos[k], demo.quat_xyzw[k], demo.gripper[k]
    q = solve_ik(robot, pos, quat, None, grip).q[0]
    inc = demo_renderer(cfg, scene, "cpu", robot=robot).render_episode(pos, quat, grip, {}, joints=q)
    full = demo_renderer(cfg, scene, "cpu", robot=robot, incremental=False).render_episode(pos, quat, grip, {},
                                                                                          joints=q)
    bare = demo_renderer(cfg, scene, "cpu").render_episode(pos, quat, grip, {}, joints=q)  # link cameras need q
    for c in inc:
        np.testing.assert_array_equal(inc[c], full[c])
    front = cfg.cameras[0].name
    assert np.abs(inc[front].astype(int) - bare[front]).sum(-1).astype(bool).mean() > 0.02  # the arm shows
    with pytest.raises(FteError, match="needs its joints"):
        demo_renderer(cfg, scene, "cpu", robot=robot).render_episode(pos, quat, grip, {})
