"""``fte bench``: every method on the same perturbation samples, one table, the paper's comparison.

For a task, each of :data:`fte.methods.METHODS` synthesizes the same demos (same seed: same
perturbations and goals for demo ``i``), writes them to ``DIR/<method>/demos.h5`` (so ``fte eval``
can check any number), and is measured with the same metrics: DTW of position and orientation to
the expert, goal error, collision rate and minimum clearance (tasks with a scene), writing error
(tasks with a writing plane), and synthesis time per demo. ``DIR/bench.json`` holds all of it,
``DIR/bench.md`` a markdown table, ``DIR/plots/`` a bar chart per metric and an overlay of the
paths of every method. As in the paper, the obstacle coupling of fte-oa acts on the tool point
(with a robot, ``fte synth`` also steers its hand clear; the baselines have no hand).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from .config import TaskConfig, load_config
from .errors import FteError
from .evaluate import metrics_report
from .io.atomic import atomic_path
from .methods import METHODS, synthesize_method
from .outcomes import task_outcome
from .pipeline import batch_metrics, prepare
from .progress import Reporter
from .task.outputs import OutputPlan, write_outputs
from .task.plan import plan_task

__all__ = ["run_bench", "bench_table"]

_ROWS = [
    ("dtw_pos_m", "DTW position [mm]", 1e3, True),
    ("dtw_ori_rad", "DTW orientation [deg]", float(np.degrees(1.0)), True),
    ("goal_err_pos_m", "goal error (worst segment) [mm]", 1e3, True),
    ("writing_error", "writing error", 1.0, True),
    ("collided", "collision rate [%]", 100.0, False),
    ("task_success", "task success, no redraws [%]", 100.0, False),
    ("valid", "physically valid, no redraws [%]", 100.0, False),
    ("min_clearance", "min clearance (rho_th - rho)", 1.0, False),
]


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"


def bench_table(results: dict) -> str:
    """The markdown table of a bench result (``bench.json`` content)."""
    methods = list(results["methods"])
    lines = ["| metric | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for key, label, scale, with_std in _ROWS:
        if not all(key in results["methods"][m]["summary"] for m in methods):
            continue
        cells = []
        for m in methods:
            s = results["methods"][m]["summary"][key]
            if key in ("collided", "task_success", "valid"):
                cells.append(_fmt(s["mean"] * scale))
            elif key == "min_clearance":
                cells.append(_fmt(s["min"] * scale))
            else:
                cells.append(f"{_fmt(s['mean'] * scale)} ± {_fmt(s['std'] * scale)}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| time per demo [ms] | " + " | ".join(_fmt(results["methods"][m]["time_per_demo_s"] * 1e3)
                                                     for m in methods) + " |")
    if "speedup" in results:
        # results["speedup"][m] is m's time per demo over the reference's: a time ratio, so it is
        # labelled as one (0.46x under fte means fte takes 0.46 of fte-oa's time, i.e. is faster).
        ref = results.get("speedup_reference", "fte-oa")
        lines.append(f"| time per demo relative to {ref} (lower is faster) | " + " | ".join(
            _fmt(results["speedup"].get(m, 1.0)) + "×" for m in methods) + " |")
    return "\n".join(lines) + "\n"


def run_bench(
    cfg: TaskConfig | str | Path,
    out_dir: str | Path,
    *,
    num_demos: int | None = None,
    seed: int | None = None,
    methods: tuple[str, ...] = METHODS,
    planner_obstacles: bool = False,
    quiet: bool = False,
    plots: bool = True,
    record_dir: str | Path | None = None,
) -> dict:
    """Run every method on one task and write bench.json, bench.md and plots into ``out_dir``.

    ``record_dir``: the folder bench.json names for the demo files (default ``out_dir``; the
    command writes into a staging folder and publishes it there).

    Returns
    -------
    dict: the bench.json content.
    """
    rep = Reporter(quiet)
    if not isinstance(cfg, TaskConfig):
        cfg = load_config(cfg)
    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise FteError(f"methods: unknown {bad}; expected some of {list(METHODS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    n = cfg.synth.num_demos if num_demos is None else int(num_demos)
    seed = cfg.synth.seed if seed is None else int(seed)
    with rep.stage(f"loading and fitting {cfg.expert_path.name}"):
        demo, model = prepare(cfg)
    scene = None
    if cfg.scene is not None:
        from .task.scene import build_task_scene

        with rep.stage("building the scene"):
            scene = build_task_scene(cfg)
    # mplib plans the robot's joints: only for a task with a robot.
    run_methods = [m for m in methods if not (m == "fte-oa" and scene is None) and not (m == "mplib" and cfg.robot is None)]
    results: dict = {"task": cfg.name, "num_demos": n, "seed": seed, "expert": str(cfg.expert_path),
                     "planner_obstacles": planner_obstacles, "methods": {}}
    # The paper's comparison: every method's obstacle model is the tool point (fte synth's fte-oa
    # also keeps a robot's hand clear, see fte.robot.hand_body; the baselines have no hand).
    plan = replace(plan_task(cfg), hand=None)
    batches = {}
    t_all = time.perf_counter()
    for m in run_methods:
        # Warm-up on two demos: numba compilation or cache loading, OMPL set-up, is not synthesis.
        synthesize_method(m, model, plan, min(2, n), seed, scene=scene, planner_obstacles=planner_obstacles)
        bar = rep.bar(n, f"{m}")
        res = synthesize_method(m, model, plan, n, seed, scene=scene, planner_obstacles=planner_obstacles,
                                progress=lambda done, total: bar.update(done - bar.n))
        bar.close()
        per = batch_metrics(cfg, demo, res)
        if plan.task_check.enabled:  # as drawn: how often each method's data does the task
            o = task_outcome(plan, model, res)
            per["task_success"], per["valid"] = o.success, o.valid
        names = ()
        if "arm_q" in res.batch.extras:  # mplib: its planned joints, named
            names = tuple(cfg.robot.arm_joints) + tuple(cfg.robot.gripper_joints)
        write_outputs(cfg, demo, model, res, OutputPlan(out_dir=out / m, method=m, joint_names=names), scene=scene)
        rep_m = metrics_report(per)
        entry = {"summary": rep_m["summary"], "time_per_demo_s": res.wall_time_s / n,
                 "synthesis_wall_time_s": res.wall_time_s, "demos_h5": str(Path(record_dir or out) / m / "demos.h5")}
        ex = res.batch.extras
        if "collided" in per:
            entry["collision_rate"] = float(np.mean(per["collided"]))
        if "plan_failures" in ex:
            entry["plan_failures"] = int(np.sum(ex["plan_failures"]))
        if "opt_cost_final" in ex:
            entry["opt_cost_decreased_share"] = float(np.mean(ex["opt_cost_final"] <= ex["opt_cost_initial"]))
        results["methods"][m] = entry
        batches[m] = res
        rep.info(f"{m}: {entry['time_per_demo_s'] * 1e3:.2f} ms per demo, DTW position "
                 f"{entry['summary']['dtw_pos_m']['mean'] * 1e3:.2f} mm"
                 + (f", collisions {entry['collision_rate']:.1%}" if "collision_rate" in entry else ""))
    ref = "fte-oa" if "fte-oa" in results["methods"] else "fte"
    if ref in results["methods"]:
        t_ref = results["methods"][ref]["time_per_demo_s"]
        results["speedup_reference"] = ref
        results["speedup"] = {m: v["time_per_demo_s"] / t_ref for m, v in results["methods"].items()}
    results["total_wall_time_s"] = time.perf_counter() - t_all
    table = bench_table(results)
    with atomic_path(out / "bench.json") as tmp:
        Path(tmp).write_text(json.dumps(results, indent=1))
    with atomic_path(out / "bench.md") as tmp:
        Path(tmp).write_text(f"# fte bench: {cfg.name}, {n} demos per method, seed {seed}\n\n{table}\n"
                             f"Time ratios: each method's time per demo divided by {ref}'s (below 1: faster "
                             f"than {ref}; above 1: slower).\n")
    if plots:
        from .plots import plot_bench_bars, plot_bench_overlays

        obstacles = None if scene is None else scene.obstacle_points(max_points=10000)
        plot_bench_bars(out / "plots" / "bench_metrics.png", results)
        plot_bench_overlays(out / "plots" / "bench_paths.png", demo.pos, {m: r.batch for m, r in batches.items()},
                            model.bounds - model.bounds[0], obstacles=obstacles, title=f"{cfg.name}: synthesized paths")
    return results
