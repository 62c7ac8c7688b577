"""Object semantics, task success and validity: every synthesized demo does its task.

References are independent of the code under test: brute-force distances to densely sampled
surfaces, point-sampling of box overlaps, hand-built object poses, and the written files.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from conftest import small_cameras
from fte.cli import main
from fte.errors import FteError
from fte.io.teleop_h5 import read_object_poses, read_teleop_h5
from fte.metrics.task import SuccessPredicate, physical_validity, predicate_results
from fte.motion.attach import ObjectMotion, object_motion
from fte.scene.shapes import ObjectShape, obb_overlap


def _surface_points(shape: ObjectShape, n: int = 60) -> np.ndarray:
    h = shape.half
    g = np.linspace(-1, 1, n)
    if shape.kind == "box":
        pts = []
        for ax in range(3):
            for s in (-1, 1):
                a, b = np.meshgrid(g, g)
                p = np.zeros(a.shape + (3,))
                o = [i for i in range(3) if i != ax]
                p[..., ax] = s * h[ax]
                p[..., o[0]] = a * h[o[0]]
                p[..., o[1]] = b * h[o[1]]
                pts.append(p.reshape(-1, 3))
        return np.concatenate(pts)
    th = np.linspace(0, 2 * np.pi, 4 * n, endpoint=False)
    r = shape.radius
    side = np.stack(np.broadcast_arrays(r * np.cos(th)[:, None], r * np.sin(th)[:, None], g[None] * h[2]), -1)
    rr, tt = np.meshgrid(np.linspace(0, r, n), th)
    caps = [np.stack([rr * np.cos(tt), rr * np.sin(tt), np.full(rr.shape, s * h[2])], -1) for s in (-1, 1)]
    return np.concatenate([side.reshape(-1, 3)] + [c.reshape(-1, 3) for c in caps])


@pytest.mark.parametrize("shape", [ObjectShape("box", (0.05, 0.08, 0.03)), ObjectShape("cylinder", (0.06, 0.06, 0.1))])
def test_signed_distance_matches_brute_force(shape):
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.1, 0.1, (400, 3))
    surf = _surface_points(shape)
    ref = np.linalg.norm(p[:, None] - surf[None], axis=2).min(axis=1)
    h = shape.half
    inside = np.all(np.abs(p) <= h, 1) if shape.kind == "box" else (
        (np.linalg.norm(p[:, :2], axis=1) <= shape.radius) & (np.abs(p[:, 2]) <= h[2]))
    ref = np.where(inside, -ref, ref)
    np.testing.assert_allclose(shape.signed_distance(p), ref, atol=2.5e-3)


def test_obb_overlap_agrees_with_point_sampling():
    rng = np.random.default_rng(1)
    ha, hb = np.array([0.03, 0.02, 0.01]), np.array([0.02, 0.02, 0.02])
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 9)] * 3), -1).reshape(-1, 3)
    agree = 0
    for _ in range(200):
        a, b = np.eye(4), np.eye(4)
        a[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        b[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        b[:3, 3] = rng.uniform(-0.06, 0.06, 3)
        d = obb_overlap(a, ha, b, hb)
        # points of A inside B: overlap if any
        pa = (grid * ha) @ a[:3, :3].T + a[:3, 3]
        loc = (pa - b[:3, 3]) @ b[:3, :3]
        hit = np.all(np.abs(loc) <= hb, 1).any()
        if hit:
            assert d > 0
        agree += (d > 0) == hit
    assert agree >= 180  # sampling misses thin overlaps; the SAT test does not
    # axis-aligned: the closed form
    a, b = np.eye(4), np.eye(4)
    b[:3, 3] = [0.04, 0.0, 0.0]
    assert obb_overlap(a, ha, b, hb) == pytest.approx(0.01)


def _poses(path_xyz):
    p = np.tile(np.eye(4), (1, len(path_xyz), 1, 1))
    p[0, :, :3, 3] = path_xyz
    return p


def test_predicates_on_hand_built_poses():
    shapes = {"box": ObjectShape("box", (0.05, 0.05, 0.05)), "bowl": ObjectShape("bowl", (0.14, 0.14, 0.06)),
              "table": ObjectShape("box", (1.0, 1.0, 0.04))}
    t_n = 5
    bowl = _poses(np.tile([0.3, 0.0, 0.03], (t_n, 1)))
    table = _poses(np.tile([0.0, 0.0, -0.02], (t_n, 1)))
    floor = 0.004 + 0.025
    cases = {
        "in bowl": np.array([[0, 0, 0.025], [0, 0, 0.2], [0.3, 0, 0.2], [0.3, 0, 0.1], [0.3, 0.01, floor]]),
        "beside bowl": np.array([[0, 0, 0.025], [0, 0, 0.2], [0.3, 0.2, 0.2], [0.3, 0.2, 0.1], [0.3, 0.12, 0.025]]),
    }
    preds = [SuccessPredicate(kind="inside", object="box", target="bowl"),
             SuccessPredicate(kind="lifted", object="box", height_m=0.1, when="any"),
             SuccessPredicate(kind="moved", object="box", min_m=0.25),
             SuccessPredicate(kind="on", object="box", target="table"),
             SuccessPredicate(kind="returned", object="box", tol_m=0.02)]
    got = {}
    for k, path in cases.items():
        r = predicate_results(preds, {"box": _poses(path), "bowl": bowl, "table": table}, shapes, np.array([0, t_n - 1]))
        got[k] = {p: bool(v[0]) for p, v in r.items()}
    assert got["in bowl"] == {"inside:box:bowl": True, "lifted:box": True, "moved:box": True, "on:box:table": False,
                              "returned:box": False}
    assert got["beside bowl"] == {"inside:box:bowl": False, "lifted:box": True, "moved:box": True,
                                  "on:box:table": True, "returned:box": False}


def test_validity_flags_a_box_under_the_table_and_a_box_too_wide_for_the_fingers():
    shapes = {"box": ObjectShape("box", (0.05, 0.05, 0.05)), "table": ObjectShape("box", (1.0, 1.0, 0.04))}
    t_n = 4
    table = np.repeat(_poses(np.tile([0.0, 0.0, -0.02], (t_n, 1))), 2, 0)
    box = np.repeat(_poses(np.tile([0.1, 0.0, 0.025], (t_n, 1))), 2, 0)
    box[1, 2, 2, 3] = -0.1  # demo 1 sinks 12.5 cm into the table
    m = ObjectMotion(poses={"box": box, "table": table}, carried={}, grasp_index={"box": np.array([1, -1])},
                     grasp_width_m={"box": np.array([0.07, np.nan])}, open_before_grasp={"box": np.array([0.5, np.nan])},
                     pushed={})
    ok, why = physical_validity(m, shapes, ("box",), open_m=0.08, closed_m=0.01)
    # demo 0: a 7 cm grasp with the jaw only half open (4.5 cm): not between the fingers
    assert list(ok) == [False, False]
    assert list(why["not_between_fingers"]) == [True, False] and list(why["below_support"]) == [False, True]


def test_a_closing_gripper_grasps_only_what_is_between_its_fingers():
    shapes = {"box": ObjectShape("box", (0.05, 0.05, 0.05)), "table": ObjectShape("box", (1.0, 1.0, 0.04))}
    t_n = 40
    z = np.concatenate([np.full(20, 0.03), np.linspace(0.03, 0.2, 20)])
    pos = np.zeros((2, t_n, 3))
    pos[:, :, 2] = z
    pos[1, :, 0] = 0.3  # demo 1 closes 30 cm away from the box
    quat = np.tile(Rotation.from_euler("x", 180, degrees=True).as_quat(), (2, t_n, 1))
    grip = np.zeros((2, t_n))
    grip[:, 15:] = 1.0
    box, table = np.eye(4), np.eye(4)
    box[2, 3], table[2, 3] = 0.025, -0.02
    m = object_motion(pos, quat, grip, np.arange(t_n) * 0.1, np.array([0, 19, 39]), {"box": box, "table": table},
                      shapes, ("box",))
    b = m.poses["box"]
    assert m.grasp_index["box"].tolist() == [15, -1]
    assert b[0, -1, 2, 3] == pytest.approx(0.2 - 0.005)  # lifted with the hand (5 mm below the tool point)
    np.testing.assert_allclose(b[1], np.repeat(box[None], t_n, 0))  # left where it was
    assert m.grasp_width_m["box"][0] == pytest.approx(0.05)


@pytest.fixture(scope="module")
def ppp_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("ppp")
    out = root / "out"
    assert main(["synth", "--example", "push-pick-place", "--out", str(out), "--num-demos", "6", "--no-render",
                 "--no-plots", "--no-report", "--quiet"]) == 0
    return out


def test_the_box_is_pushed_grasped_carried_and_placed_in_every_demo(ppp_run):
    """Today's bug: the box was attached to the closed jaw from frame 0, 38 cm from the hand, and sank
    25 cm under the table. From the written file (its object poses are the physics twin's): the box
    rests on the table until the gripper closes on it, is never more than 5 cm from the hand while it
    moves with it, never below the table top, and ends on the bowl's floor, inside it."""
    with h5py.File(ppp_run / "demos.h5", "r") as f:
        keys = [k for k in f["data"] if k.startswith("demo_")]
        assert len(keys) == 6
        assert f["data"].attrs["fte_object_motion"] == "physics twin"
        for k in keys:
            g = f["data"][k]
            # In fte's frames (task frame, the tool point, 1 = closed): the file is in the Spot's
            # (body, hand, open fraction) and records how (tests/test_spot_conventions.py).
            objs = read_object_poses(ppp_run / "demos.h5", k)
            box, bowl = objs["box"], objs["bowl"]
            d_ = read_teleop_h5(ppp_run / "demos.h5", k)
            p, grip = d_.pos, d_.gripper
            assert box.shape == (len(p), 7)
            assert g.attrs["fte_task_success"] and g.attrs["fte_valid"]
            assert box[:, 2].min() >= 0.025 - 1e-3  # never below the table top (z = 0)
            # moving: over 2 mm in a sample (0.1 s); the twin's contacts settle it by less (measured:
            # at most 1.1 mm, in the bowl after the release)
            moving = np.linalg.norm(np.diff(box[:, :3], axis=0), axis=1) > 2e-3
            near = np.linalg.norm(box[1:, :3] - p[1:], axis=1)
            falling = (np.diff(box[:, 2]) < 0) & (grip[1:] < 0.5)
            # moved only by the hand touching it: 4.5 cm from the jaw tip while pushed (half the box plus
            # the jaw), under 1 cm while held; otherwise only falling after the release
            assert near[moving & ~falling].max() < 0.05
            first_close = int(np.argmax(grip > 0.5))
            assert not moving[:first_close].any() or first_close == 0
            # pushed out of the clutter (about 10 cm) before the grasp, then lifted
            assert box[:, 2].max() > 0.12
            d = np.linalg.norm(box[-1, :2] - bowl[-1, :2])
            # on the floor (4 mm thick, 3 cm below the bowl's centre) to 2 mm: resting in the twin,
            # against the wall or slightly tilted (measured 0.6-1.7 mm above it)
            assert d < 0.07 - 0.004 and abs(box[-1, 2] - (bowl[-1, 2] - 0.03 + 0.004 + 0.025)) < 2e-3
    m = json.loads((ppp_run / "metrics.json").read_text())
    tc = m["task_check"]
    assert tc["after_redraws"]["ok"] == 1.0 and tc["predicates"] == ["moved:box:@push", "lifted:box:@lift",
                                                                      "inside:box:bowl"]
    assert m["summary"]["task_success"]["mean"] == 1.0 and m["summary"]["valid"]["mean"] == 1.0
    # the physics twin (mujoco is in the test extra) replays the written demos to the same outcome
    tw = tc["twin"]
    assert tw["ran"] and tw["task_success"] == 1.0 and tw["agreement_with_kinematic"] == 1.0
    assert tw["final_gap_m"]["max"] < 0.02 and m["summary"]["twin_success"]["mean"] == 1.0


def _write(tmp_path, name, edit):
    assert main(["example", "write", name, str(tmp_path / "task")]) == 0
    cfg = yaml.safe_load((tmp_path / "task" / "task.yaml").read_text())
    edit(cfg)
    (tmp_path / "task" / "task.yaml").write_text(yaml.safe_dump(cfg))
    return tmp_path / "task" / "task.yaml"


def test_attaching_an_object_the_tool_is_nowhere_near_is_an_error(tmp_path, capsys):
    def edit(cfg):
        cfg["segments"][0]["attach"] = ["box"]

    task = _write(tmp_path, "push-pick-place", edit)
    assert main(["synth", str(task), "--out", str(tmp_path / "out"), "--num-demos", "2", "--no-render", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "segments[0] ('approach').attach" in err and "'box'" in err and "cm from the expert's tool" in err
    assert not (tmp_path / "out" / "demos.h5").exists()


def test_an_edited_bowl_pose_is_caught_before_any_work(tmp_path, capsys):
    def edit(cfg):
        cfg["objects"]["bowl"]["pose"]["pos"][1] += 0.12  # the expert placed the box where the bowl was

    task = _write(tmp_path, "push-pick-place", edit)
    assert main(["synth", str(task), "--out", str(tmp_path / "out"), "--num-demos", "2", "--no-render", "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "the expert itself fails its task (inside:box:bowl" in err


def test_failed_demos_are_redrawn_from_their_own_stream(tmp_path):
    """A tight writing bound fails some write-a demos: each is replaced by the first later attempt of
    its own generator stream that passes, the same demo whatever else is in the batch."""
    from fte.config import load_config
    from fte.examples import write_example
    from fte.methods import synthesize_method
    from fte.outcomes import task_outcome, task_stage
    from fte.pipeline import prepare
    from fte.task import plan_task

    cfg = load_config(write_example("write-a", tmp_path, scene_assets=False))
    cfg = cfg.model_copy(update={"success": [SuccessPredicate(kind="writing_error", max=0.03)]})
    _, model = prepare(cfg)
    plan = plan_task(cfg)
    res = synthesize_method("fte", model, plan, 12, 0)
    first = task_outcome(plan, model, res)
    assert 0 < first.success.sum() < 12
    ts = task_stage(plan, model, res, method="fte", seed=0)
    assert ts.outcome.ok.all() and ts.report["first_draw"]["task_success"] == first.success.mean()
    for i in np.flatnonzero(ts.attempts > 0)[:3]:
        idx = int(ts.result.perturbations.index[i])
        r = int(ts.attempts[i])
        alone = synthesize_method("fte", model, plan, seed=0, index=np.array([idx]), attempt=r)
        np.testing.assert_array_equal(alone.batch.pos[0], ts.result.batch.pos[i])
    kept = task_stage(plan, model, res, method="fte", seed=0, keep_failed=True)
    assert (kept.outcome.success == first.success).all() and kept.report["redraws"]["total"] == 0


def test_the_images_show_the_stored_object_poses(tmp_path):
    """Render a push-pick-place demo, then at sampled frames render the box alone at its stored pose
    through the same (perturbed) scene camera: where the box alone is opaque, the full frame has the
    colours of the box and the bowl rendered at their stored poses (the bowl's wall hides part of the
    box in it), and the mask sits where the stored centre projects."""
    from fte.config import load_config
    from fte.gaussians import GaussianScene
    from fte.scene.render import render_cpu
    from fte.scene.render.demos import camera_perturbations
    from fte.scene.transform import Sim3, transform_scene
    from fte.task import build_task_scene
    from fte.task.render import demo_renderer

    def edit(cfg):
        small_cameras(cfg, 128, 96)
        cfg["output"]["formats"] = []  # images then stay in demos.h5

    task = _write(tmp_path, "push-pick-place", edit)
    out = tmp_path / "out"
    assert main(["synth", str(task), "--out", str(out), "--num-demos", "1", "--render", "--no-plots", "--no-report",
                 "--quiet"]) == 0
    cfg = load_config(task)
    rnd = demo_renderer(cfg, build_task_scene(cfg), "cpu")
    cam = rnd.rig.cameras[0]
    assert not rnd.rig.wrist[0] and rnd.rig.jitter[0] is None
    with h5py.File(out / "demos.h5", "r") as f:
        g = f["data/demo_0"]
        key = json.loads(f["data"].attrs["fte_camera_keys"])[0]
        frames = g[f"obs/{key}"][()]
        if f["data"].attrs["fte_channel_order"] == "bgr":  # the Spot's order (the example's output)
            frames = frames[..., ::-1]
        seed, idx = int(g.attrs["fte_seed"]), int(g.attrs["fte_index"])
    # in the task frame, as the renderer's scene (the file stores the Spot's body frame)
    stored = read_object_poses(out / "demos.h5", "demo_0")
    box = stored["box"]
    pos = read_teleop_h5(out / "demos.h5", "demo_0").pos
    vm = rnd.viewmats(np.eye(4), camera_perturbations(rnd.rig, seed, idx))[0]

    def placed(nm, k):
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(stored[nm][k, 3:]).as_matrix()
        m[:3, 3] = stored[nm][k, :3]
        return transform_scene(rnd.movable[nm].gaussians, Sim3(1.0, m[:3, :3], m[:3, 3]))

    def render(s):
        return render_cpu(s.means, s.quats_wxyz, s.scales, s.opacities, s.sh, vm, cam.K, cam.width, cam.height,
                          background=np.zeros(3, np.float32), sh_degree=s.sh_degree)

    checked = 0
    for k in np.linspace(0, len(box) - 1, 12).astype(int):
        if np.linalg.norm(pos[k] - box[k, :3]) < 0.1:
            continue  # the hand is at the box: it may hide it
        alone = render(placed("box", k))
        mask = np.asarray(alone.alpha) > 0.95
        assert mask.sum() > 15, f"frame {k}: the box is not in view"
        full = frames[k][mask].astype(float)
        # the box with the bowl at their stored poses: in the bowl, its wall hides part of the box
        both = render(GaussianScene.concat([placed("box", k), placed("bowl", k)]))
        ref = np.clip(np.asarray(both.rgb)[mask] * 255, 0, 255)
        assert np.median(np.abs(full - ref).max(axis=1)) < 25, f"frame {k}: the box is not drawn where it is stored"
        pc = vm[:3, :3] @ box[k, :3] + vm[:3, 3]
        uv = (cam.K @ pc)[:2] / pc[2]
        vv, uu = np.nonzero(mask)
        assert np.hypot(uu.mean() - uv[0], vv.mean() - uv[1]) < 4.0
        checked += 1
    assert checked >= 4


def test_eval_reports_task_success_for_any_demos_file(ppp_run, tmp_path):
    """fte eval --task: from the stored poses of fte's file, and recomputed from the paths of a file
    without them (the expert as recorded, and the expert whose gripper never closes)."""
    from dataclasses import replace as dc_replace

    from fte.io.loaders import load_demo
    from fte.io.teleop_h5 import write_teleop_h5
    from fte.pipeline import run_eval

    ex = ppp_run / "example"
    r = run_eval(ppp_run / "demos.h5", ex / "expert.h5", cfg=ex / "task.yaml", quiet=True)
    assert r["task_check"]["object_poses"] == "stored (obs/objects)" and r["task_check"]["task_success"] == 1.0
    e = load_demo(ex / "expert.h5")
    never = dc_replace(e, gripper=np.zeros_like(e.gripper))
    write_teleop_h5(tmp_path / "two.h5", [e, never])
    r = run_eval(tmp_path / "two.h5", ex / "expert.h5", cfg=ex / "task.yaml", quiet=True)
    assert r["task_check"]["object_poses"] == "recomputed from the demos' paths"
    assert [d["task_success"] for d in r["per_demo"]] == [True, False]
    assert r["task_check"]["predicate_shares"] == {"moved:box:@push": 1.0, "lifted:box:@lift": 0.5,
                                                   "inside:box:bowl": 0.5}


def test_gripper_hold_switches_the_coupling_off_while_the_gripper_moves():
    from fte.motion.avoid import gripper_hold

    t = np.linspace(0.0, 2.0, 21)
    g = np.clip((t - 0.9) / 0.2, 0, 1)  # closes between 0.9 and 1.1 s
    w = gripper_hold(t, t, g, 0.3)
    assert np.all(w[(t > 0.85) & (t < 1.15)] == 0.0)
    assert np.all(w[(t < 0.55) | (t > 1.45)] == 1.0)  # more than 0.3 s from any change
    assert np.all(np.diff(w[t <= 1.0]) <= 0) and np.all(np.diff(w[t >= 1.0]) >= 0)
    np.testing.assert_array_equal(gripper_hold(t, t, np.zeros_like(t), 0.3), np.ones_like(t))


def test_sweep_with_the_hand_coupling_does_its_task_at_the_first_draw(tmp_path):
    """The hand's channel pushed the tool 9 cm into the table (away from leaves above the hand) and
    moved the hand while the gripper closed on the sponge: a quarter of the sweep demos carried the
    sponge under the table or wiped beside the spill. Now: never below the table, all on task."""
    from fte.config import load_config
    from fte.examples import write_example
    from fte.methods import synthesize_method
    from fte.outcomes import task_outcome
    from fte.pipeline import prepare
    from fte.task import build_task_scene, plan_task

    cfg = load_config(write_example("sweep", tmp_path, scene_assets=False))
    _, model = prepare(cfg)
    plan, scene = plan_task(cfg), build_task_scene(cfg)
    assert plan.hand is not None
    res = synthesize_method("fte-oa", model, plan, 32, 0, scene=scene)
    o = task_outcome(plan, model, res)
    assert res.batch.pos[..., 2].min() > model.demo.pos[:, 2].min() - 0.005  # the expert wipes at 1.8 cm
    assert o.ok.all(), o.summary()


def test_a_carried_object_pressed_onto_the_table_slides_up_in_the_grasp_up_to_its_limit():
    shapes = {"box": ObjectShape("box", (0.05, 0.05, 0.05)), "table": ObjectShape("box", (1.0, 1.0, 0.04))}
    t_n = 30
    pos = np.zeros((2, t_n, 3))
    pos[:, :, 2] = 0.03
    pos[0, 15:, 2] = 0.027  # pressed 3 mm into the table while held
    pos[1, 15:, 2] = 0.01   # 2 cm
    quat = np.tile(Rotation.from_euler("x", 180, degrees=True).as_quat(), (2, t_n, 1))
    grip = np.ones((2, t_n))
    box, table = np.eye(4), np.eye(4)
    box[2, 3], table[2, 3] = 0.025, -0.02
    m = object_motion(pos, quat, grip, np.arange(t_n) * 0.1, np.array([0, t_n - 1]), {"box": box, "table": table},
                      shapes, ("box",))
    z = m.poses["box"][:, -1, 2, 3]
    assert z[0] == pytest.approx(0.025) and z[1] == pytest.approx(0.005 + 0.005)  # slid 3 mm; 5 mm at most
    ok, why = physical_validity(m, shapes, ("box",), open_m=0.08, closed_m=0.01)
    assert list(why["below_support"]) == [False, True]


def test_without_mujoco_the_run_works_and_says_the_twin_was_skipped(tmp_path):
    """A fresh interpreter in which ``import mujoco`` fails, as without the sim extra."""
    import subprocess
    import sys

    out = tmp_path / "out"
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "from fte.cli import main\n"
            f"sys.exit(main(['synth', '--example', 'write-a', '--out', {str(out)!r}, '--num-demos', '2',"
            " '--no-plots', '--no-report']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "physics twin skipped: mujoco is not installed (pip install 'follow-the-expert[sim]')" in r.stderr + r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["task_check"]["twin"] == {"ran": False, "skipped": "mujoco is not installed (pip install "
                                       "'follow-the-expert[sim]'): kinematic checks only"}
    assert m["summary"]["task_success"]["mean"] == 1.0 and "twin_success" not in m["summary"]


def test_a_demos_object_motion_does_not_depend_on_its_batch(tmp_path):
    """A shard writes the bytes the whole run writes: demo i's objects are the same alone or in a batch."""
    from fte.config import load_config
    from fte.examples import write_example
    from fte.methods import synthesize_method
    from fte.outcomes import task_outcome
    from fte.pipeline import prepare
    from fte.task import plan_task

    cfg = load_config(write_example("push-pick-place", tmp_path, scene_assets=False))
    _, model = prepare(cfg)
    plan = plan_task(cfg)
    full = task_outcome(plan, model, synthesize_method("fte", model, plan, 9, 0))
    part = task_outcome(plan, model, synthesize_method("fte", model, plan, 2, 0, start_index=7))
    for nm, p in full.motion.poses.items():
        np.testing.assert_array_equal(p[7:], part.motion.poses[nm])
