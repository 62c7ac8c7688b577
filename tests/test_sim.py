"""The physics twin (fte.sim) against physics it must reproduce: rest heights, a bowl that holds, a grasp
that carries, a push that moves by the push, a path beside a box that does not, an obstacle that blocks;
and the built-in examples' experts doing their tasks in it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.sim import PROCEDURAL_GRIPPER, SPOT_GRIPPER, Twin, TwinBody, TwinGripper, TwinScene, replay, replay_batch

SRC = Path(__file__).resolve().parents[1] / "src"
DOWN = (1.0, 0.0, 0.0, 0.0)  # tool z along world -z (xyzw)
FAR = (0.0, 0.0, 1.0)        # the gripper out of the way


def pose(x, y, z, rot=None) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    if rot is not None:
        m[:3, :3] = rot.as_matrix()
    return m


def path(waypoints, rate=50.0):
    """Minimum-jerk moves through ``(pos, gripper, duration)`` waypoints, the tool pointing down."""
    t, p, g = [0.0], [np.asarray(waypoints[0][0], float)], [float(waypoints[0][1])]
    for q, gq, dur in waypoints[1:]:
        n = max(1, int(round(dur * rate)))
        a, ga = p[-1], g[-1]
        for k in range(1, n + 1):
            s = k / n
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            t.append(t[-1] + 1 / rate)
            p.append(a + s * (np.asarray(q, float) - a))
            g.append(ga + s * (gq - ga))
    t, p, g = np.array(t), np.array(p), np.array(g)
    return t, p, np.tile(DOWN, (len(t), 1)), g


@pytest.fixture(scope="module", autouse=True)
def _mujoco():
    pytest.importorskip("mujoco")


def settle(scene, poses, seconds=1.0):
    tw = Twin(scene)
    tw.reset(poses, FAR, DOWN, 0.0)
    for _ in range(int(seconds / 0.05)):
        tw.step(FAR, DOWN, 0.0, 0.05)
    return tw


# -- resting and dropping -------------------------------------------------------------------------

def test_a_released_box_comes_to_rest_on_the_table_not_in_it():
    size = np.array([0.05, 0.04, 0.03])
    tilted = Rotation.from_euler("xy", [25, 10], degrees=True)
    scene = TwinScene(bodies=(TwinBody("box", "box", tuple(size), pose(0.5, 0.0, 0.2, tilted), True),))
    tw = settle(scene, None, 1.5)
    m = tw.object_poses()["box"]
    # It fell 0.2 m and lies on a face: one of its axes vertical, its centre at the half extent
    # along it (a box standing on an edge or a corner would be higher).
    assert np.abs(m[2, :3]).max() > 1 - 1e-3
    support = np.abs(m[2, :3]) @ size / 2
    assert abs(m[2, 3] - support) < 1e-3, (m[2, 3], support)
    assert m[2, 3] > support - 3e-4        # not sunk into the table
    # Released upright, it stays on its bottom face.
    tw2 = settle(TwinScene(bodies=(TwinBody("box", "box", tuple(size), pose(0.5, 0.0, 0.1), True),)), None, 1.0)
    assert abs(tw2.object_poses()["box"][2, 3] - size[2] / 2) < 1e-3
    before = m[:3, 3].copy()
    for _ in range(10):
        tw.step(FAR, DOWN, 0.0, 0.05)
    np.testing.assert_allclose(tw.object_poses()["box"][:3, 3], before, atol=2e-4)  # at rest
    assert tw.penetration()["box"] < 1e-3


def test_a_box_dropped_over_the_bowl_lands_on_its_floor_within_its_rim():
    d, H, w = 0.14, 0.06, 0.004
    bowl = TwinBody("bowl", "bowl", (d, d, H), pose(0.4, -0.2, H / 2), True, mass_kg=0.2, wall_m=w)
    box = TwinBody("box", "box", (0.03, 0.03, 0.03), pose(0.41, -0.19, 0.15, Rotation.from_euler("z", 30, degrees=True)),
                   True, mass_kg=0.05)
    tw = settle(TwinScene(bodies=(bowl, box)), None, 1.5)
    p = tw.object_poses()
    rel = np.linalg.inv(p["bowl"]) @ p["box"]
    # The bowl's floor (inner surface) is w above its foot: the box rests there, inside the foot.
    assert abs(rel[2, 3] - (-H / 2 + w + 0.015)) < 1e-3, rel[2, 3]
    assert np.hypot(rel[0, 3], rel[1, 3]) < d / 2 - 0.015
    assert abs(p["bowl"][2, 3] - H / 2) < 1e-3  # the bowl still stands on the table
    # Dropped outside the rim it lands on the table, beside the bowl.
    box2 = TwinBody("box", "box", (0.03, 0.03, 0.03), pose(0.4, -0.2 + d / 2 + 0.04, 0.15), True)
    tw = settle(TwinScene(bodies=(bowl, box2)), None, 1.0)
    assert abs(tw.object_poses()["box"][2, 3] - 0.015) < 1e-3


def test_an_elliptic_bowl_and_other_shapes_rest_at_their_half_heights():
    bodies = (TwinBody("cyl", "cylinder", (0.06, 0.06, 0.08), pose(0.3, 0.2, 0.1), True),
              TwinBody("ell", "cylinder", (0.08, 0.05, 0.04), pose(0.5, 0.2, 0.1), True),
              TwinBody("ball", "sphere", (0.04, 0.04, 0.04), pose(0.7, 0.2, 0.1), True),
              TwinBody("oval", "bowl", (0.16, 0.10, 0.05), pose(0.4, -0.2, 0.1), True))
    tw = settle(TwinScene(bodies=bodies), None, 1.5)
    p = tw.object_poses()
    for b in bodies:
        assert abs(p[b.name][2, 3] - b.size_m[2] / 2) < 1e-3, (b.name, p[b.name][2, 3])


# -- the gripper ----------------------------------------------------------------------------------

@pytest.mark.parametrize("gripper", [PROCEDURAL_GRIPPER, SPOT_GRIPPER], ids=["procedural", "spot"])
def test_a_grasp_carries_the_box_and_the_release_drops_it(gripper):
    h = 0.05
    scene = TwinScene(bodies=(TwinBody("box", "box", (h, h, h), pose(0.5, 0.0, h / 2), True),), gripper=gripper)
    wps = [((0.5, 0.0, 0.15), 0, 0), ((0.5, 0.0, 0.03), 0, 1.0), ((0.5, 0.0, 0.03), 1, 0.6),  # approach, close
           ((0.5, 0.0, 0.13), 1, 1.0), ((0.3, 0.1, 0.13), 1, 1.5),                              # lift 10 cm, carry
           ((0.3, 0.1, 0.13), 0, 0.5), ((0.3, 0.1, 0.25), 0, 0.8)]                              # open, retreat
    t, p, q, g = path(wps)
    r = replay(scene, t, p, q, g)
    box = r.object_poses["box"][:, :3, 3]
    i_closed = np.searchsorted(t, 1.6)
    i_lifted, i_carried, i_open = np.searchsorted(t, 2.6), np.searchsorted(t, 4.1), np.searchsorted(t, 4.6)
    # Squeezed, not passed through: the fingers stop at the box's width.
    assert abs(r.opening_m[i_closed] - h) < 2e-3, r.opening_m[i_closed]
    assert r.grasped["box"][i_closed:i_carried].all()
    # Carried rigidly: the box keeps its offset from the tool point (5 mm below it) within 2 mm.
    off = box[i_closed:i_carried] - p[i_closed:i_carried]
    np.testing.assert_allclose(off, np.broadcast_to(off[0], off.shape), atol=2e-3)
    assert box[i_lifted, 2] > h / 2 + 0.095 and np.linalg.norm(box[i_carried, :2] - (0.3, 0.1)) < 3e-3
    # Released: it falls and rests on the table below where it was let go, untouched.
    assert np.linalg.norm(box[-1, :2] - (0.3, 0.1)) < 5e-3 and abs(box[-1, 2] - h / 2) < 1e-3, box[-1]
    assert not r.finger_contact["box"][i_open + 10:].any()
    assert r.max_penetration_m < 3e-3 and r.max_tracking_error_m < 1e-3
    # Against a kinematic record that leaves the box where it was: the gap is its travel.
    still = np.broadcast_to(pose(0.5, 0.0, h / 2), (len(t), 4, 4))
    d, ang = r.gap({"box": still})["box"]
    np.testing.assert_allclose(d, np.linalg.norm(box - (0.5, 0.0, h / 2), axis=1), atol=1e-12)
    assert ang.max() < 0.1


def test_a_push_moves_the_box_by_the_push_and_a_pass_beside_it_leaves_it():
    h, gap, push = 0.05, 0.01, 0.10
    g = PROCEDURAL_GRIPPER
    box = TwinBody("box", "box", (h, h, h), pose(0.6, 0.0, h / 2), True)
    scene = TwinScene(bodies=(box,), gripper=g)
    # Closed fingers (1.8 cm across in x) come down `gap` beyond the box's +x face and push along -x.
    x0 = 0.6 + h / 2 + gap + g.finger_size_m[0] / 2
    wps = [((x0, 0.0, 0.15), 1, 0), ((x0, 0.0, 0.02), 1, 1.0), ((x0 - push, 0.0, 0.02), 1, 2.0),
           ((x0 - push, 0.0, 0.15), 1, 0.8)]
    r = replay(scene, *path(wps))
    moved = 0.6 - r.object_poses["box"][-1, 0, 3]
    # Kinematics: the finger's face travels `push`, the first `gap` of it in the air.
    assert abs(moved - (push - gap)) < 3e-3, moved
    assert abs(r.object_poses["box"][-1, 1, 3]) < 3e-3 and abs(r.object_poses["box"][-1, 2, 3] - h / 2) < 1e-3
    assert r.finger_contact["box"].any()
    # The same push 3 cm beside the box (the fingers' nearest point 3 cm from its side) leaves it.
    y = h / 2 + 0.03 + g.palm_size_m[1] / 2
    wps = [((x0, y, 0.15), 1, 0), ((x0, y, 0.02), 1, 1.0), ((x0 - push, y, 0.02), 1, 2.0), ((x0 - push, y, 0.15), 1, 0.8)]
    r = replay(scene, *path(wps))
    np.testing.assert_allclose(r.object_poses["box"][-1, :3, 3], (0.6, 0.0, h / 2), atol=2e-4)
    assert not r.finger_contact["box"].any()


@pytest.mark.parametrize("as_body", [True, False], ids=["static-body", "static-box"])
def test_a_static_obstacle_stops_a_pushed_box(as_body):
    h = 0.05
    g = PROCEDURAL_GRIPPER
    wall_x = 0.6 - h / 2 - 0.06   # the obstacle's face, 6 cm beyond the box's -x face
    box = TwinBody("box", "box", (h, h, h), pose(0.6, 0.0, h / 2), True)
    wall_c, wall_h = np.array([wall_x - 0.02, 0.0, 0.05]), np.array([0.02, 0.1, 0.05])
    if as_body:
        scene = TwinScene(bodies=(box, TwinBody("wall", "box", tuple(2 * wall_h), pose(*wall_c), False)), gripper=g)
    else:
        scene = TwinScene(bodies=(box,), static_boxes=((wall_c, wall_h),), gripper=g)
    # The pusher starts 5 mm from the box and ends where it would have pushed the box 9 cm, 5 mm
    # into the wall: a kinematic pusher does not yield, so it squeezes the box against the wall.
    x0 = 0.6 + h / 2 + 0.005 + g.finger_size_m[0] / 2
    x1 = wall_x + h + g.finger_size_m[0] / 2 - 0.005
    # It backs off before lifting (lifted while squeezing, its friction would tip the box up).
    wps = [((x0, 0.0, 0.15), 1, 0), ((x0, 0.0, 0.02), 1, 1.0), ((x1, 0.0, 0.02), 1, 2.0), ((x1 + 0.02, 0.0, 0.02), 1, 0.5),
           ((x1 + 0.02, 0.0, 0.15), 1, 0.8)]
    r = replay(scene, *path(wps))
    face = r.object_poses["box"][:, 0, 3] - h / 2
    # Stopped at the wall's face, not through it (a few mm of squeeze at most) ...
    assert (face > wall_x - 4e-3).all(), face.min() - wall_x
    assert abs(face[-1] - wall_x) < 4e-3
    # ... where the same push without the wall carries it on to the pusher's end.
    free = replay(TwinScene(bodies=(box,), gripper=g), *path(wps))
    assert abs(free.object_poses["box"][-1, 0, 3] - h / 2 - (wall_x - 0.005)) < 2e-3
    if as_body:
        np.testing.assert_allclose(r.object_poses["wall"][-1], pose(*wall_c))  # static


def test_step_and_the_batched_replay_agree_and_batches_are_independent():
    h = 0.05
    scene = TwinScene(bodies=(TwinBody("box", "box", (h, h, h), pose(0.5, 0.0, h / 2), True),), gripper=SPOT_GRIPPER)
    wps = [((0.5, 0.0, 0.15), 0, 0), ((0.5, 0.0, 0.03), 0, 1.0), ((0.5, 0.0, 0.03), 1, 0.6), ((0.5, 0.0, 0.13), 1, 1.0),
           ((0.35, 0.1, 0.13), 1, 1.0), ((0.35, 0.1, 0.13), 0, 0.4)]
    t, p, q, g = path(wps)
    tw = Twin(scene)
    tw.reset(None, p[0], q[0], g[0])
    for k in range(1, len(t)):
        tw.step(p[k], q[k], g[k], t[k] - t[k - 1])
    r = replay(scene, t, p, q, g)
    np.testing.assert_allclose(tw.object_poses()["box"][:3, 3], r.object_poses["box"][-1, :3, 3], atol=3e-3)
    np.testing.assert_allclose(tw.ee_pose()[:3, 3], p[-1], atol=1e-3)
    # A batch of the same demo with the box elsewhere in one: each demo is its own world.
    poses = np.stack([pose(0.5, 0.0, h / 2), pose(0.5, 0.3, h / 2)])
    rs = replay_batch(scene, t, np.stack([p, p]), np.stack([q, q]), np.stack([g, g]), {"box": poses}, threads=2)
    np.testing.assert_allclose(rs[0].object_poses["box"][-1], r.object_poses["box"][-1], atol=1e-9)
    np.testing.assert_allclose(rs[1].object_poses["box"][-1], poses[1], atol=1e-4)  # never touched
    assert not rs[1].finger_contact["box"].any()


def test_bad_input_is_an_fte_error():
    box = TwinBody("box", "box", (0.05, 0.05, 0.05), np.eye(4), True)
    with pytest.raises(FteError, match="shape"):
        TwinBody("b", "cone", (0.1, 0.1, 0.1), np.eye(4), True)
    with pytest.raises(FteError, match="size_m"):
        TwinBody("b", "box", (0.1, -0.1, 0.1), np.eye(4), True)
    with pytest.raises(FteError, match="pose"):
        TwinBody("b", "box", (0.1, 0.1, 0.1), np.diag([2.0, 1, 1, 1]), True)
    with pytest.raises(FteError, match="unique"):
        TwinScene(bodies=(box, box))
    with pytest.raises(FteError, match="closed_m"):
        TwinGripper(open_m=0.05, closed_m=0.06)
    scene = TwinScene(bodies=(box,))
    with pytest.raises(FteError, match="object_poses"):
        Twin(scene).reset({"box": np.eye(3)})
    tw = Twin(scene)
    tw.reset({"box": pose(0.2, 0.1, 0.025), "spill": np.eye(4)})  # a pose of an object with no body: ignored
    np.testing.assert_allclose(tw.object_poses()["box"], pose(0.2, 0.1, 0.025), atol=1e-12)
    with pytest.raises(FteError, match=r"\(N, T, 3\)"):
        replay_batch(scene, np.arange(3.0), np.zeros((3, 3)), np.zeros((3, 4)), np.zeros(3))
    with pytest.raises(FteError, match="increase"):
        replay(scene, [0.0, 0.0], np.zeros((2, 3)), np.tile(DOWN, (2, 1)), np.zeros(2))


def test_importing_fte_sim_needs_no_mujoco_and_building_a_twin_says_how_to_install_it():
    code = ("import sys\nsys.modules['mujoco'] = None\nimport numpy as np\nimport fte.sim as s\n"
            "sc = s.TwinScene(bodies=(s.TwinBody('b', 'box', (0.1, 0.1, 0.1), np.eye(4), True),))\n"
            "print(s.mujoco_available())\n"
            "try:\n    s.Twin(sc)\nexcept Exception as e:\n    print(type(e).__name__, e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PYTHONPATH": str(SRC), "PATH": "/usr/bin:/bin"}).stdout
    assert out.splitlines()[0] == "False"
    assert out.splitlines()[1].startswith("FteError") and "pip install 'follow-the-expert[sim]'" in out


# -- the task layer: a task config's twin ----------------------------------------------------------

def _example(name):
    from fte.config import config_from_dict
    from fte.examples import _plain, get_example

    ex = get_example(name)
    return config_from_dict(_plain(ex.config())), ex.expert()


def test_twin_scene_of_the_examples():
    from fte.task.twin import twin_scene

    cfg, _ = _example("push-pick-place")
    ts = twin_scene(cfg)
    kinds = {b.name: (b.shape, b.movable) for b in ts.bodies}
    assert kinds == {"box": ("box", True), "bowl": ("bowl", True), "clutter_a": ("box", False),
                     "clutter_b": ("cylinder", False), "clutter_c": ("box", False)}
    assert ts.table_top_z == pytest.approx(0.0) and ts.static_boxes == ()
    np.testing.assert_allclose(ts.body("bowl").pose[:3, 3], cfg.objects["bowl"].pose.pos)
    assert ts.gripper.open_m == pytest.approx(0.0827) and ts.gripper.closed_m == 0.0 and ts.gripper.pen is None
    cfg, _ = _example("sweep")
    assert {b.name for b in twin_scene(cfg).bodies} == {"sponge", "cup"}  # the spill is a decal
    cfg, _ = _example("write-a")
    assert twin_scene(cfg).gripper.pen is not None
    # Without a robot: the procedural gripper's openings.
    d = _plain_config("write-a")
    del d["robot"]
    d["cameras"] = [c for c in d["cameras"] if c.get("mount") != "link"]  # those need the robot
    from fte.config import config_from_dict

    g = twin_scene(config_from_dict(d)).gripper
    assert (g.open_m, g.closed_m) == (0.08, 0.012) and g.finger_size_m == PROCEDURAL_GRIPPER.finger_size_m


def _plain_config(name):
    from fte.examples import _plain, get_example

    return _plain(get_example(name).config())


def test_occupied_boxes_cover_dense_cells_and_ignore_floaters():
    from fte.task.twin import occupied_boxes

    rng = np.random.default_rng(0)
    a = rng.uniform((0.0, 0.0, 0.0), (0.1, 0.05, 0.2), (4000, 3))      # a pot-like block
    b = rng.uniform((0.3, 0.3, 0.1), (0.34, 0.36, 0.12), (500, 3))     # a leaf cluster
    floaters = rng.uniform((-1, -1, -1), (2, 2, 2), (5, 3))
    boxes = occupied_boxes(np.concatenate([a, b, floaters]), cell_m=0.02)
    lo = np.array([c - h for c, h in boxes])
    hi = np.array([c + h for c, h in boxes])
    inside = lambda p: ((p[:, None] >= lo[None] - 1e-12) & (p[:, None] <= hi[None] + 1e-12)).all(-1).any(-1)  # noqa: E731
    assert inside(a).mean() > 0.99 and inside(b).mean() > 0.99
    assert not inside(floaters).any()
    # Tight: no box reaches beyond its cluster's bounds (the grid would add up to a cell).
    in_a = (lo >= -1e-9).all(1) & (hi <= [0.1 + 1e-9, 0.05 + 1e-9, 0.2 + 1e-9]).all(1)
    in_b = (lo >= [0.3 - 1e-9, 0.3 - 1e-9, 0.1 - 1e-9]).all(1) & (hi <= [0.34 + 1e-9, 0.36 + 1e-9, 0.12 + 1e-9]).all(1)
    assert (in_a | in_b).all()
    assert len(boxes) < 60


def test_spot_jaw_gap_matches_its_collision_meshes():
    from fte.task.twin import spot_jaw_gap_m

    mesh = SRC / "fte" / "robots" / "spot_arm" / "meshes" / "collision"

    def verts(name):
        return np.array([[float(v) for v in ln.split()[1:4]] for ln in (mesh / name).read_text().splitlines()
                         if ln.startswith("v ")])

    upper = np.concatenate([verts(f) for f in ("left_finger.obj", "right_finger.obj", "left_tooth.obj", "right_tooth.obj")])
    top = verts("front_jaw.obj")[:, 2].max()      # the fixed jaw's gripping face, z in arm_link_wr1
    hinge = np.array([0.11745, 0.0, 0.01482])     # arm_f1x's origin in arm_link_wr1 (URDF)
    for a in (-0.8, -0.5, -0.3):
        w = Rotation.from_rotvec([0.0, a, 0.0]).apply(upper) + hinge
        tip = w[w[:, 0] > 0.2]                      # the last 3.5 cm of the jaw
        assert spot_jaw_gap_m(a) == pytest.approx(tip[:, 2].min() - top, abs=1.5e-3), a


# -- the built-in examples' experts do their tasks in the twin --------------------------------------

def _expert_replay(name, scene=None):
    from fte.task.twin import twin_scene

    cfg, demo = _example(name)
    ts = twin_scene(cfg, scene)
    return cfg, demo, ts, replay(ts, demo.t, demo.pos, demo.quat_xyzw, demo.gripper)


def test_push_pick_place_expert_pushes_grasps_lifts_and_places_the_box_in_the_bowl():
    cfg, demo, ts, r = _expert_replay("push-pick-place")
    box, bowl = r.object_poses["box"], r.object_poses["bowl"]
    b0 = np.asarray(cfg.objects["box"].pose.pos)
    marks = list(demo.marks)   # contact, end of push, grasp, end of lift, release
    pushed = b0[0] - box[marks[1], 0, 3]
    assert 0.085 < pushed < 0.105, pushed                         # about the expert's 10 cm push
    assert abs(box[marks[1], 1, 3] - b0[1]) < 5e-3 and abs(box[marks[1], 2, 3] - 0.025) < 1e-3
    assert r.grasped["box"][marks[2] + 10:marks[4]].all()          # held from the grasp to the release
    assert box[marks[3], 2, 3] > 0.14                               # lifted with the tool to 16 cm
    # The release lands it in the bowl: within the rim, on the floor (3 cm box half height above it).
    rel = np.linalg.inv(bowl[-1]) @ box[-1]
    assert np.hypot(rel[0, 3], rel[1, 3]) < 0.07 - 0.025
    assert abs(rel[2, 3] - (-0.03 + 0.004 + 0.025)) < 3e-3
    assert (box[:, 2, 3] > 0.025 - 1e-3).all()                      # never below the table top
    np.testing.assert_allclose(bowl[-1, :3, 3], bowl[0, :3, 3], atol=3e-3)
    assert r.initial_penetration_m < 1e-4 and r.max_penetration_m < 5e-3


def test_sweep_expert_carries_the_sponge_onto_the_spill_and_back():
    cfg, demo, ts, r = _expert_replay("sweep")
    sp = r.object_poses["sponge"][:, :3, 3]
    spill = np.asarray(cfg.objects["spill"].pose.pos)
    half = np.asarray(cfg.objects["spill"].size_m[:2]) / 2
    m = list(demo.marks)   # grasp, on the spill, end of wipe, release
    wipe = sp[m[1]:m[2]]
    # On the spill throughout the wipe (its centre over the spill, its bottom on the table) ...
    assert (np.abs(wipe[:, :2] - spill[:2]) < half + 0.01).all()
    assert (np.abs(wipe[:, 2] - 0.015) < 1.5e-3).all()
    assert np.ptp(wipe[:, 0]) > 0.08                          # wiped across it
    assert r.grasped["sponge"][m[0] + 15:m[3]].all()
    # ... and back where it was, at rest on the table.
    np.testing.assert_allclose(sp[-1], cfg.objects["sponge"].pose.pos, atol=3e-3)


def test_write_a_expert_writes_without_moving_the_board():
    cfg, demo, ts, r = _expert_replay("write-a")
    board = r.object_poses["board"]
    assert np.abs(board[:, :3, 3] - board[0, :3, 3]).max() < 5e-4
    assert np.abs(board[:, :3, :3] - board[0, :3, :3]).max() < 1e-3
    # The pen touches the board along the strokes (the expert's contact segments) and not between them.
    m = list(demo.marks)
    for a, b in ((m[0], m[1]), (m[2], m[3]), (m[4], m[5])):
        assert r.pen_contact["board"][a + 3:b - 3].mean() > 0.95
    assert not r.pen_contact["board"][m[1] + 10:m[2] - 10].any()


@pytest.mark.slow
def test_push_pick_place_expert_with_the_plant_in_the_scene():
    from fte.task import build_task_scene

    cfg, _ = _example("push-pick-place")
    cfg, demo, ts, r = _expert_replay("push-pick-place", build_task_scene(cfg))
    assert len(ts.static_boxes) > 20                     # the plant, as boxes
    rel = np.linalg.inv(r.object_poses["bowl"][-1]) @ r.object_poses["box"][-1]
    assert np.hypot(rel[0, 3], rel[1, 3]) < 0.045 and r.initial_penetration_m < 1e-4
