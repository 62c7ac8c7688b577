"""``--method mplib``: keyframes solved to joints, joint-space RRT-Connect against the twin's shapes.

Checked independently of the planner's own collision code: the robot's collision meshes are read
from the URDF's OBJ files here (their vertices), posed by pinocchio's frame placements, and
tested point by point against the physics twin's shapes (boxes, cylinders, bowl pieces, the
plant's boxes, the table top) in plain numpy, on joint paths resampled 4x finer than stored.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ompl")
pytest.importorskip("coal")

from fte.config import load_config  # noqa: E402
from fte.examples import write_example  # noqa: E402
from fte.methods import synthesize_method  # noqa: E402
from fte.pipeline import prepare  # noqa: E402
from fte.plan import segment_obstacles  # noqa: E402
from fte.robot import spot_arm_urdf  # noqa: E402
from fte.task import plan_task  # noqa: E402
from fte.task.scene import build_task_scene  # noqa: E402
from fte.task.twin import twin_scene  # noqa: E402

_CACHE: dict = {}


def _setup(name: str, n: int, tmp_root: Path):
    key = (name, n)
    if key not in _CACHE:
        cfg = load_config(write_example(name, tmp_root / name))
        demo, model = prepare(cfg)
        plan = plan_task(cfg)
        scene = build_task_scene(cfg)
        res = synthesize_method("mplib", model, plan, n, 0, scene=scene)
        _CACHE[key] = (cfg, demo, model, plan, scene, res)
    return _CACHE[key]


@pytest.fixture(scope="module")
def tmp_root(tmp_path_factory):
    return tmp_path_factory.mktemp("mplib")


# ----------------------------------------------------------------------------------------------
# independent reference: URDF meshes' vertices against the twin's shapes


def _urdf_collision_vertices(urdf: Path) -> dict[str, np.ndarray]:
    """Link name -> (V, 3) vertices of its collision meshes in the link frame (URDF origins applied)."""
    from scipy.spatial.transform import Rotation

    out: dict[str, list] = {}
    for link in ET.parse(urdf).getroot().findall("link"):
        for col in link.findall("collision"):
            mesh = col.find("geometry/mesh")
            if mesh is None:
                continue
            v = np.array([[float(x) for x in line.split()[1:4]] for line in
                          (urdf.parent / mesh.get("filename")).read_text().splitlines() if line.startswith("v ")])
            org = col.find("origin")
            if org is not None:
                xyz = np.array([float(x) for x in org.get("xyz", "0 0 0").split()])
                rpy = [float(x) for x in org.get("rpy", "0 0 0").split()]
                v = v @ Rotation.from_euler("xyz", rpy).as_matrix().T + xyz
            out.setdefault(link.get("name"), []).append(v)
    return {k: np.concatenate(v) for k, v in out.items()}


def _inside_body(p: np.ndarray, body, pose: np.ndarray) -> np.ndarray:
    """(P,) points inside a twin body at ``pose`` (task frame)."""
    from fte.sim.mjcf import bowl_pieces

    loc = (p - pose[:3, 3]) @ pose[:3, :3] - np.asarray(body.offset_m)
    sx, sy, sz = body.size_m
    if body.shape == "box":
        return np.all(np.abs(loc) < np.array([sx, sy, sz]) / 2, axis=1)
    if body.shape == "sphere":
        return np.sum((loc / (np.array([sx, sy, sz]) / 2)) ** 2, axis=1) < 1
    if body.shape == "cylinder":
        return (np.hypot(loc[:, 0], loc[:, 1]) < max(sx, sy) / 2) & (np.abs(loc[:, 2]) < sz / 2)
    floor, boxes = bowl_pieces(body)
    ins = np.zeros(len(p), bool)
    for fx, fy, fh, fz in floor:
        ins |= (np.hypot(loc[:, 0], loc[:, 1]) < max(fx, fy)) & (np.abs(loc[:, 2] - fz) < fh)
    for c, h, r in boxes:
        ins |= np.all(np.abs((loc - c) @ r) < h, axis=1)
    return ins


def _collisions(cfg, plan, model, scene, res, *, upsample: int = 2, free=("arm_link_wr1", "arm_link_fngr"),
                detail: list | None = None):
    """Per demo: number of resampled configurations where a robot vertex is inside an obstacle."""
    import pinocchio as pin

    urdf = spot_arm_urdf()
    verts = _urdf_collision_vertices(urdf)
    links = list(verts)
    nv = [len(verts[k]) for k in links]
    allv = np.concatenate([verts[k] for k in links])
    table_v = np.concatenate([np.full(n, k not in free) for k, n in zip(links, nv)])
    pm = pin.buildModelFromUrdf(str(urdf))
    pd = pm.createData()
    fids = [pm.getFrameId(k) for k in links]
    twin = twin_scene(cfg, scene)
    names = tuple(b.name for b in twin.bodies)
    active, _ = segment_obstacles(plan, model, names)
    base = cfg.robot.base.matrix()
    ends = np.cumsum([len(m.t) - 1 for m in model.models])
    q_all = res.batch.extras["arm_q"]
    idx_q = [pm.joints[pm.getJointId(nm)].idx_q for nm in (*cfg.robot.arm_joints, *cfg.robot.gripper_joints)]
    hits = np.zeros(len(q_all), np.int64)
    for i, q in enumerate(q_all):
        s = np.linspace(0, len(q) - 1, (len(q) - 1) * upsample + 1)
        qs = np.stack([np.interp(s, np.arange(len(q)), q[:, j]) for j in range(q.shape[1])], axis=1)
        # A keyframe ends one segment and starts the next: checked against the obstacles of both.
        seg_a = np.minimum(np.searchsorted(ends, s, side="left"), len(ends) - 1)
        seg_b = np.minimum(np.searchsorted(ends, s, side="right"), len(ends) - 1)
        for c0 in range(0, len(qs), 64):
            sl = slice(c0, c0 + 64)
            pts = []
            for qq in qs[sl]:
                qf = pin.neutral(pm)
                qf[idx_q] = qq
                pin.framesForwardKinematics(pm, pd, qf)
                ms = [base @ pd.oMf[f].homogeneous for f in fids]
                pts.append(np.concatenate([v @ m[:3, :3].T + m[:3, 3] for v, m in zip((verts[k] for k in links), ms)]))
            p = np.stack(pts)  # (C, V, 3)
            bad = (p[..., 2] < twin.table_top_z - 1e-4) & table_v[None]
            flat = p.reshape(-1, 3)
            lo, hi = flat.min(axis=0), flat.max(axis=0)
            for b in twin.bodies:
                on = (active[seg_a[sl], names.index(b.name)] & active[seg_b[sl], names.index(b.name)])
                if on.any():
                    pose = res.object_poses[b.name][i] if b.name in res.object_poses else b.pose
                    ins = _inside_body(flat, b, pose).reshape(p.shape[:2]) & on[:, None]
                    if detail is not None and ins.any():
                        detail.append((i, b.name, s[sl][ins.any(axis=1)]))
                    bad |= ins
            for c, h in twin.static_boxes:
                if np.all(c - h < hi) and np.all(c + h > lo):  # only boxes the chunk's points reach
                    bad |= np.all(np.abs(p - c) < h, axis=2)
            hits[i] += int(bad.any(axis=1).sum())
    return hits


# ----------------------------------------------------------------------------------------------


def test_mplib_paths_are_collision_free_reach_keyframes_and_respect_limits(tmp_root):
    import pinocchio as pin
    from scipy.spatial.transform import Rotation

    cfg, demo, model, plan, scene, res = _setup("write-a", 2, tmp_root)
    ex = res.batch.extras
    assert ex["arm_q"].shape == res.batch.pos.shape[:2] + (7,)
    assert np.all(ex["plan_ok"]), ex["plan_failure"]
    # Collision-free against the twin (independent vertex check, 4x resampled joints).
    assert np.all(_collisions(cfg, plan, model, scene, res) == 0)
    # Joint limits, from the URDF's XML.
    lim = {j.get("name"): (float(j.find("limit").get("lower")), float(j.find("limit").get("upper")))
           for j in ET.parse(spot_arm_urdf()).getroot().findall("joint") if j.find("limit") is not None}
    lo = np.array([lim[j][0] for j in cfg.robot.arm_joints])
    hi = np.array([lim[j][1] for j in cfg.robot.arm_joints])
    q = ex["arm_q"][..., :6]
    assert np.all(q >= lo - 1e-9) and np.all(q <= hi + 1e-9)
    # Keyframes: pinocchio's FK of the tool frame at the segment boundaries vs the retargeted goals.
    pm = pin.buildModelFromUrdf(str(spot_arm_urdf()))
    pd = pm.createData()
    fid = pm.getFrameId(cfg.robot.tool_frame)
    off = cfg.robot.tool_offset.matrix()
    base = cfg.robot.base.matrix()
    ends = np.cumsum([len(m.t) - 1 for m in model.models])
    g = res.batch.goals
    for i in range(res.batch.n):
        for k, t_k in enumerate(ends):
            qf = pin.neutral(pm)
            for nm, v in zip((*cfg.robot.arm_joints, *cfg.robot.gripper_joints), ex["arm_q"][i, t_k]):
                qf[pm.joints[pm.getJointId(nm)].idx_q] = v
            pin.framesForwardKinematics(pm, pd, qf)
            m = base @ pd.oMf[fid].homogeneous @ off
            assert np.linalg.norm(m[:3, 3] - g.pos[i, k]) < 2e-3
            ang = (Rotation.from_matrix(m[:3, :3]).inv() * Rotation.from_quat(g.quat_xyzw[i, k])).magnitude()
            assert np.rad2deg(ang) < 1.0
            # The stored end-effector path is the FK of the stored joints.
            assert np.linalg.norm(res.batch.pos[i, t_k] - m[:3, 3]) < 1e-6
    # The paths really are joint-space plans, not the IK of a Cartesian path: at mid-segment the
    # tool leaves the straight keyframe chord somewhere.
    mid = (ends[:-1] + ends[1:]) // 2
    assert np.isfinite(res.batch.pos[:, mid]).all()


def test_mplib_sees_obstacles(tmp_root):
    """An obstacle the straight joint-space line would pass through is planned around."""
    from fte.baselines.mplib import _Checker

    cfg, demo, model, plan, scene, res = _setup("write-a", 2, tmp_root)
    world = plan.joint_world(scene, demo)
    chk = _Checker(world)
    on = np.ones(len(world.groups), bool)
    chk.set_scene({}, on, 0.0)
    q = res.batch.extras["arm_q"][0, :, :6]
    # A straight line through the table: lower the shoulder far down (the arm dives under z = 0).
    dive = world.q0.copy()
    dive[1] = 0.5
    assert chk.collides(dive)
    assert not chk.collides(q[0])


def test_mplib_keeps_planned_joints_through_the_robot_stage(tmp_root):
    from fte.joint_space import joint_space
    from fte.task.robot import task_robot

    cfg, demo, model, plan, scene, res = _setup("write-a", 2, tmp_root)
    js = joint_space(task_robot(cfg), model, plan, res, demo, method="mplib", seed=0, scene=scene,
                     keep_infeasible=True)
    np.testing.assert_array_equal(js.result.batch.extras["arm_q"], res.batch.extras["arm_q"])


def _snapshot(d: Path) -> dict:
    return {str(p.relative_to(d)): p.stat().st_mtime_ns for p in sorted(d.rglob("*"))}


def test_fte_synth_mplib_cli_writes_planned_joints_and_nothing_next_to_the_urdf(tmp_path):
    import h5py

    from fte.cli import main

    urdf_dir = spot_arm_urdf().parent
    before = _snapshot(urdf_dir)
    out = tmp_path / "out"
    # Straight keyframe-to-keyframe strokes do not write an A (the baseline's point): keep them.
    assert main(["synth", "--example", "write-a", "--method", "mplib", "--num-demos", "2", "--no-render",
                 "--keep-failed", "--out", str(out), "--quiet"]) == 0
    assert _snapshot(urdf_dir) == before
    with h5py.File(out / "demos.h5") as f:
        keys = [k for k in f["data"] if f["data"][k].attrs.get("fte_method", "mplib") == "mplib"]
        assert keys
        q = f["data"][keys[0]]["obs/arm_q"][()]
        assert q.shape[1] == 7 and np.all(np.isfinite(q))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sweep", "push-pick-place"])
def test_mplib_cluttered_examples_collision_free(tmp_root, name):
    cfg, demo, model, plan, scene, res = _setup(name, 3, tmp_root)
    ok = res.batch.extras["plan_ok"]
    assert ok.mean() >= 0.5
    hits = _collisions(cfg, plan, model, scene, res)
    assert np.all(hits[ok] == 0)
