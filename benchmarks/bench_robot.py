"""The robot stage on the built-in examples, and what rendering the arm costs.

1. Per example, 256 demos (seed 0, the example's method: fte-oa with a scene) through
   :func:`fte.joint_space.joint_space` with the example's Spot Arm: IK success share of samples,
   the share of demos infeasible per reason at the first draw, redraws, demos left out, the arm's
   collision rate and minimum clearance (and the end effector's) before and after rejection. On
   push-pick-place and sweep also with the coupling on the tool point alone
   (``robot.avoid_with_hand: false``, the anchor of the hand's coupling) and without avoidance
   (``fte``), both with ``reject_arm_collisions: false`` so the rates are the first draw's.
2. What the hand costs: fte-oa synthesis of 256 demos with the hand in the coupling and with the
   tool point alone (the anchor), alternating in one process; medians and the ratio.
3. Render overhead: push-pick-place demo 0 rendered (both cameras, dataset rate, incremental CPU
   renderer, a fresh renderer per run) with the arm (one part per link, its own gripper) and
   without (the procedural gripper), alternating in the same process; median CPU-seconds per
   frame and the ratio (anchor: without the arm).

Run: ``python benchmarks/bench_robot.py [--demos 256] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def stage(name: str, demos: int, method: str | None = None, **robot):
    from fte.config import load_config
    from fte.examples import write_example
    from fte.joint_space import joint_space
    from fte.methods import synthesize_method
    from fte.pipeline import prepare, resolve_method
    from fte.robot import load_robot
    from fte.task import build_task_scene, plan_task

    cfg = load_config(write_example(name, tempfile.mkdtemp(), scene_assets=False))
    cfg = cfg.model_copy(update={"robot": replace(cfg.robot, **robot)})
    demo, model = prepare(cfg)
    plan = plan_task(cfg)
    scene = build_task_scene(cfg) if cfg.scene is not None else None
    method, _ = resolve_method(method, scene is not None, cfg.avoid.enabled)
    t0 = time.perf_counter()
    res = synthesize_method(method, model, plan, demos, 0, scene=scene)
    print(f"  {name}: synthesis ({method}, hand {'on' if plan.hand is not None else 'off'}) "
          f"{time.perf_counter() - t0:.2f} s")
    robot = load_robot(cfg.robot, cfg.base_dir)
    t0 = time.perf_counter()
    js = joint_space(robot, model, plan, res, demo, method=method, seed=0, scene=scene)
    return method, js.report, time.perf_counter() - t0


def show(name, method, r, wall):
    a, b = r["before_rejection"], r["after_rejection"]
    print(f"  {name:16s} ({method}, reject_arm_collisions {r['reject_arm_collisions']}): IK solved "
          f"{a['ik_success_samples']:.4%} of samples; infeasible at first draw: "
          + ", ".join(f"{k} {v:.1%}" for k, v in a["infeasible_share_by_reason"].items())
          + f"; rejected {a['rejected_share']:.1%}; {r['redraws']['total']} redraws, {r['dropped']['count']} left out; "
          f"accepted max err {b.get('accepted_max_pos_err_m', float('nan')) * 1e3:.4f} mm / "
          f"{b.get('accepted_max_rot_err_deg', float('nan')):.4f} deg; max speed {a['max_joint_speed_ratio']:.2f}x limit; "
          f"{wall:.1f} s")
    if "arm_collision_rate" in a:
        print(f"  {'':16s} arm collisions {a['arm_collision_rate']:.1%} before / {b['arm_collision_rate']:.1%} after "
              f"(min clearance {a['arm_min_clearance']:.3f} / {b['arm_min_clearance']:.3f}; links {a['arm_collision_links']}); "
              f"end effector {a['ee_collision_rate']:.1%} / {b['ee_collision_rate']:.1%} "
              f"(min clearance {a['ee_min_clearance']:.3f} / {b['ee_min_clearance']:.3f})")


def hand_cost(repeats: int, demos: int):
    from fte.config import load_config
    from fte.examples import write_example
    from fte.methods import synthesize_method
    from fte.pipeline import prepare
    from fte.task import build_task_scene, plan_task

    print(f"Hand coupling cost, fte-oa, {demos} demos (medians of {repeats} alternating runs):")
    for name in ("write-a", "push-pick-place", "sweep"):
        cfg = load_config(write_example(name, tempfile.mkdtemp(), scene_assets=False))
        _, model = prepare(cfg)
        plan = plan_task(cfg)
        scene = build_task_scene(cfg)
        plans = {"hand": plan, "tool point": replace(plan, hand=None)}
        synthesize_method("fte-oa", model, plan, 8, 0, scene=scene)  # compile
        ts = {k: [] for k in plans}
        for _ in range(repeats):
            for k, p in plans.items():
                t0 = time.perf_counter()
                synthesize_method("fte-oa", model, p, demos, 0, scene=scene)
                ts[k].append(time.perf_counter() - t0)
        med = {k: statistics.median(v) for k, v in ts.items()}
        print(f"  {name:16s} hand {med['hand']:.3f} s, tool point {med['tool point']:.3f} s, "
              f"ratio {med['hand'] / med['tool point']:.2f}x")


def render_overhead(repeats: int):
    from test_render_incremental import _episode

    from fte.joint_space import start_configuration
    from fte.pipeline import prepare
    from fte.robot import solve_ik
    from fte.task.render import demo_renderer
    from fte.task.robot import task_robot

    cfg, scene, (pr, qr, gr, traj), kw = _episode("push-pick-place")
    robot = task_robot(cfg)
    demo, _ = prepare(cfg)
    q0, _ = start_configuration(robot, demo)
    q = solve_ik(robot, pr, qr, q0, gr).q[0]
    warm = slice(0, 2)
    mk = {"without the arm": lambda: demo_renderer(cfg, scene, "cpu"),
          "with the arm": lambda: demo_renderer(cfg, scene, "cpu", robot=robot)}
    for nm, f in mk.items():
        f().render_episode(pr[warm], qr[warm], gr[warm], {k: v[warm] for k, v in traj.items()},
                           joints=q[warm] if "with" == nm[:4] else None, **kw)
    times = {nm: [] for nm in mk}
    for _ in range(repeats):
        for nm, f in mk.items():
            r = f()
            t0 = time.process_time()
            r.render_episode(pr, qr, gr, traj, joints=q if nm == "with the arm" else None, **kw)
            times[nm].append((time.process_time() - t0) / len(pr))
    med = {nm: statistics.median(v) for nm, v in times.items()}
    body = demo_renderer(cfg, scene, "cpu", robot=robot).robot
    print(f"Render overhead, push-pick-place demo 0: {len(pr)} frames x {len(cfg.cameras)} cameras, "
          f"{body.surface.n:,d} arm Gaussians in {body.n_links} link parts")
    for nm, v in med.items():
        print(f"  {nm:16s} {v * 1e3:7.1f} CPU-ms per frame (all cameras; runs {', '.join(f'{x * 1e3:.1f}' for x in times[nm])})")
    print(f"  ratio            {med['with the arm'] / med['without the arm']:.3f}x (goal <= 1.30)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-render", action="store_true")
    a = ap.parse_args(argv)
    print(f"Robot stage, {a.demos} demos per example (Spot Arm, the examples' robot: section):")
    for name in ("write-a", "push-pick-place", "sweep"):
        show(name, *stage(name, a.demos))
    for name in ("push-pick-place", "sweep"):
        show(name + " tool pt", *stage(name, a.demos, reject_arm_collisions=False, avoid_with_hand=False))
        show(name + " no avoid", *stage(name, a.demos, method="fte", reject_arm_collisions=False))
    hand_cost(a.repeats, a.demos)
    if not a.no_render:
        render_overhead(a.repeats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
