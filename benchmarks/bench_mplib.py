"""fte's ``--method mplib`` planner against MPLib 0.2.1 itself, on the same joint-space problems.

MPLib cannot live in fte's environment (it pins ``numpy<2`` and crashes under numpy 2), so it runs
in its own virtual environment, in a subprocess; the problems go there and the results come back
as ``.npz`` files. Make the environment once::

    python -m venv /tmp/mplib-venv && /tmp/mplib-venv/bin/pip install mplib==0.2.1 'numpy<2'

and run::

    python benchmarks/bench_mplib.py /tmp/mplib-venv/bin/python --example sweep --num-demos 4

Problems: every (demo, segment) of ``--num-demos`` demos of the example: the start and goal joint
configurations are the keyframes fte's planner solved by IK, the obstacles the segment's active
twin shapes and the plant's boxes (the table top is left out for both planners: MPLib has no
per-link exclusion for the surface the jaw touches). fte plans them with its coal shapes; MPLib
sees the same shapes as a point cloud on their surfaces (1 cm spacing, an octree of
``--resolution``), the way a planner fed by a camera sees a scene. Both use MPLib's defaults
(RRT-Connect, range 0.1, 1 s, simplification, TOPP-RA with unit limits).

Printed: success rate, median joint-space path length (euclidean, rad; ours along the simplified
polyline, MPLib's along its TOPP-RA samples) and median planning time, and the ratios. MPLib's
generated SRDF is written next to a *copy* of the URDF in a temporary folder; the shipped URDF's
folder is checked unchanged.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

WORKER = textwrap.dedent('''
    import sys, time, numpy as np, mplib
    d = np.load(sys.argv[1], allow_pickle=False)
    planner = mplib.Planner(urdf=str(d["urdf"]), move_group=str(d["move_group"]))
    out_ok, out_len, out_t = [], [], []
    off = d["pt_offsets"]
    for p in range(len(d["starts"])):
        pts = d["points"][off[p]:off[p + 1]]
        if len(pts):
            planner.update_point_cloud(pts, resolution=float(d["resolution"]))
        else:
            planner.remove_point_cloud()
        t0 = time.perf_counter()
        r = planner.plan_qpos([d["goals"][p]], d["starts"][p], time_step=0.1, rrt_range=0.1, planning_time=1.0)
        out_t.append(time.perf_counter() - t0)
        ok = r["status"] == "Success"
        out_ok.append(ok)
        q = r["position"] if ok else np.zeros((1, 6))
        out_len.append(float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) if ok else np.nan)
    np.savez(sys.argv[2], ok=np.array(out_ok), length=np.array(out_len), time=np.array(out_t))
''')


def _surface_points(world, chk, spacing: float) -> np.ndarray:
    """Points on the active obstacle shapes of the checker's current scene, base frame (P, 3)."""
    import coal

    pts = []
    objs = world.geom.geometryObjects
    for j in range(len(world.geom_group)):
        geo = objs[world.n_robot + j].geometry
        gi = world.geom_group[j]
        if not chk.act[:, j].any() or isinstance(geo, coal.Halfspace):
            continue
        m = objs[world.n_robot + j].placement.homogeneous
        if isinstance(geo, coal.Box):
            h = np.asarray(geo.halfSide)
            axes = [np.linspace(-h[a], h[a], max(2, int(np.ceil(2 * h[a] / spacing)) + 1)) for a in range(3)]
            g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
            g = g[np.any(np.isclose(np.abs(g), h), axis=1)]
        elif isinstance(geo, coal.Cylinder):
            r, hl = geo.radius, geo.halfLength
            phi = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * r / spacing)), endpoint=False)
            z = np.linspace(-hl, hl, max(2, int(2 * hl / spacing) + 1))
            side = np.stack([np.repeat(r * np.cos(phi)[None], len(z), 0), np.repeat(r * np.sin(phi)[None], len(z), 0),
                             np.repeat(z[:, None], len(phi), 1)], -1).reshape(-1, 3)
            rr = np.linspace(0, r, max(2, int(r / spacing) + 1))
            disc = np.stack([np.outer(rr, np.cos(phi)).ravel(), np.outer(rr, np.sin(phi)).ravel()], -1)
            caps = np.concatenate([np.column_stack([disc, np.full(len(disc), s * hl)]) for s in (-1, 1)])
            g = np.concatenate([side, caps])
        elif isinstance(geo, coal.Ellipsoid):
            rad = np.asarray(geo.radii)
            u = np.random.default_rng(0).normal(size=(int(4 * np.pi * rad.max() ** 2 / spacing ** 2) + 50, 3))
            g = u / np.linalg.norm(u, axis=1, keepdims=True) * rad
        else:
            continue
        del gi
        pts.append(g @ m[:3, :3].T + m[:3, 3])
    return np.concatenate(pts) if pts else np.zeros((0, 3))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mplib_python", help="python of a virtual environment with mplib==0.2.1 and numpy<2")
    ap.add_argument("--example", default="sweep")
    ap.add_argument("--num-demos", type=int, default=4)
    ap.add_argument("--resolution", type=float, default=0.01, help="MPLib's point-cloud octree resolution, m")
    ap.add_argument("--random-problems", type=int, default=0,
                    help="also this many random problems in demo 0's scene (every object an obstacle): "
                         "collision-free start and goal configurations whose straight line collides")
    a = ap.parse_args(argv)

    from fte.baselines.mplib import MplibOptions, _Checker, _plan_demo, build_joint_world
    from fte.joint_space import start_configuration
    from fte.baselines.planner import _ompl
    from fte.config import load_config
    from fte.examples import write_example
    from fte.methods import synthesize_method
    from fte.pipeline import prepare
    from fte.plan import segment_obstacles
    from fte.robot import spot_arm_urdf
    from fte.task import plan_task
    from fte.task.robot import task_robot
    from fte.task.scene import build_task_scene
    from fte.task.twin import twin_scene

    tmp = Path(tempfile.mkdtemp(prefix="bench-mplib-"))
    cfg = load_config(write_example(a.example, tmp / "example"))
    demo, model = prepare(cfg)
    plan = plan_task(cfg)
    scene = build_task_scene(cfg)
    res = synthesize_method("mplib", model, plan, a.num_demos, 0, scene=scene)
    qk = res.batch.extras["keyframe_q"]  # (N, K+1, 6)
    robot = task_robot(cfg)
    links = tuple(f.name for f in robot.model.frames)
    opts = MplibOptions(table_free_links=links, seed=0)  # no table for either planner
    world = build_joint_world(robot, twin_scene(cfg, scene), start_configuration(robot, demo)[0], opts)
    bodies = world.body_names
    active = segment_obstacles(plan, model, bodies)[0]
    k_n = model.n_segments
    grip = np.array([float(np.min(m.gripper)) for m in model.models])
    chk = _Checker(world)
    ob, og, ou = _ompl()
    ou.setLogLevel(ou.LOG_NONE)
    starts, goals, points, offsets = [], [], [], [0]
    ours_ok, ours_len, ours_t = [], [], []
    for i in range(a.num_demos):
        poses = {nm: v[i] for nm, v in res.object_poses.items()}
        for k in range(k_n):
            act = np.ones(len(world.groups), bool)
            for j, nm in enumerate(bodies):
                act[world.groups.index(nm)] = active[k, j]
            act_k = np.repeat(act[None], k_n, axis=0)
            t0 = time.perf_counter()
            paths, why = _plan_demo(ob, og, ou, world, chk, qk[i, k:k + 2], np.ones(2, bool), i * 100 + k, poses,
                                    act_k[:1], grip[k:k + 1], opts)
            ours_t.append(time.perf_counter() - t0)
            ours_ok.append(why[0] == 0)
            p = paths[0]
            ours_len.append(float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if why[0] == 0 else np.nan)
            chk.set_scene(poses, act, grip[k])
            pts = _surface_points(world, chk, 0.01)
            g = robot.gripper_joint_value(grip[k])
            starts.append(np.append(qk[i, k], g))
            goals.append(np.append(qk[i, k + 1], g))
            points.append(pts)
            offsets.append(offsets[-1] + len(pts))
    rng = np.random.default_rng(1)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    poses = {nm: v[0] for nm, v in res.object_poses.items()}
    act = np.ones(len(world.groups), bool)
    chk.set_scene(poses, act, 0.0)
    pts = _surface_points(world, chk, 0.01)
    made = 0
    while made < a.random_problems:
        # Near the task's configurations (random configurations of the whole range are mostly
        # far from the scene): the keyframes, perturbed by up to 1 rad per joint.
        base = qk.reshape(-1, robot.n)[rng.integers(qk.shape[0] * qk.shape[1], size=2)]
        s, g = np.clip(base + rng.uniform(-1, 1, (2, robot.n)), lo, hi)
        if chk.collides(s) or chk.collides(g) or chk.motion_ok(s, g, opts.check_resolution_rad):
            continue
        t0 = time.perf_counter()
        paths, why = _plan_demo(ob, og, ou, world, chk, np.stack([s, g]), np.ones(2, bool), 10_000 + made, poses,
                                act[None], np.zeros(1), opts)
        ours_t.append(time.perf_counter() - t0)
        ours_ok.append(why[0] == 0)
        ours_len.append(float(np.linalg.norm(np.diff(paths[0], axis=0), axis=1).sum()) if why[0] == 0 else np.nan)
        gj = robot.gripper_joint_value(0.0)
        starts.append(np.append(s, gj))
        goals.append(np.append(g, gj))
        points.append(pts)
        offsets.append(offsets[-1] + len(pts))
        made += 1
    # MPLib on a copy of the robot (its SRDF is generated next to the URDF it is given).
    urdf_dir = spot_arm_urdf().parent
    before = {str(p.relative_to(urdf_dir)): p.stat().st_mtime_ns for p in urdf_dir.rglob("*")}
    copy = tmp / "robot"
    shutil.copytree(urdf_dir, copy)
    np.savez(tmp / "problems.npz", urdf=str(copy / spot_arm_urdf().name), move_group="arm_link_wr1",
             starts=np.array(starts), goals=np.array(goals), points=np.concatenate(points),
             pt_offsets=np.array(offsets), resolution=a.resolution)
    (tmp / "worker.py").write_text(WORKER)
    t0 = time.perf_counter()
    r = subprocess.run([a.mplib_python, str(tmp / "worker.py"), str(tmp / "problems.npz"), str(tmp / "out.npz")],
                       capture_output=True, text=True)
    if r.returncode != 0:
        print(r.stdout[-2000:], r.stderr[-4000:], file=sys.stderr)
        return 1
    print(f"MPLib worker: {time.perf_counter() - t0:.1f} s in all (SRDF generation included)")
    m = np.load(tmp / "out.npz")
    after = {str(p.relative_to(urdf_dir)): p.stat().st_mtime_ns for p in urdf_dir.rglob("*")}
    assert after == before, "a file changed next to the shipped URDF"
    srdf = sorted(p.name for p in copy.glob("*.srdf"))
    ours_ok, ours_len, ours_t = np.array(ours_ok), np.array(ours_len), np.array(ours_t)
    straight = np.array([np.linalg.norm(g[:6] - s[:6]) for s, g in zip(starts, goals)])
    print(f"{a.example}: {len(ours_ok)} problems ({a.num_demos} demos x {k_n} segments, "
          f"{a.random_problems} random ones); MPLib's SRDF went to the copy ({srdf}); the shipped URDF folder "
          "is unchanged")
    n_key = a.num_demos * k_n
    sets = [("keyframe problems", slice(0, n_key))]
    if a.random_problems:
        sets.append(("random problems (straight line collides)", slice(n_key, None)))
    for label, sl in sets:
        ok_f, ok_m = ours_ok[sl], m["ok"][sl]
        both = ok_f & ok_m
        lf, lm, st = ours_len[sl][both], m["length"][sl][both], straight[sl][both]
        print(f"\n{label}: {len(ok_f)}")
        print("| | fte mplib (OMPL + coal) | MPLib 0.2.1 | ratio fte / MPLib |")
        print("|---|---|---|---|")
        print(f"| success | {ok_f.mean():.1%} | {ok_m.mean():.1%} | {ok_f.mean() / max(ok_m.mean(), 1e-9):.2f} |")
        if both.any():
            print(f"| joint path length, median over problems both solved (rad) | {np.median(lf):.3f} | "
                  f"{np.median(lm):.3f} | {np.median(lf) / np.median(lm):.2f} |")
        to, tm = np.median(ours_t[sl]), np.median(m["time"][sl])
        print(f"| planning time, median (s) | {to:.3f} | {tm:.3f} | {to / tm:.2f} |")
        if both.any():
            r = lf / lm
            print(f"per-problem length ratio: median {np.median(r):.3f}, range {r.min():.3f} .. {r.max():.3f}; "
                  f"paths > 1 % longer than the straight line: fte {np.mean(lf > 1.01 * st):.0%}, "
                  f"MPLib {np.mean(lm > 1.01 * st):.0%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
