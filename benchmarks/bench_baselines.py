"""Synthesis time per demo: FTE (batched) vs the planner and trajopt baselines, same samples.

All four methods of ``fte bench`` on the push-pick-place example (with its scene), timed the same
way (trajectory generation from the same goals; metrics excluded). Prints the per-demo times and
the ratios of each baseline over FTE and over FTE with obstacle avoidance.

Run: ``python benchmarks/bench_baselines.py [--demos 64] [--example push-pick-place]``
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import print_row  # noqa: E402

from fte.config import config_from_dict  # noqa: E402
from fte.examples import get_example  # noqa: E402
from fte.methods import synthesize_method  # noqa: E402
from fte.motion.segment import segment  # noqa: E402
from fte.motion.skill import fit  # noqa: E402
from fte.task import build_task_scene, plan_task  # noqa: E402


def run(demos: int = 64, example: str = "push-pick-place", repeat: int = 3) -> list[dict]:
    ex = get_example(example)
    cfg = config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    scene = build_task_scene(cfg)
    per = {}
    for meth in ("fte", "fte-oa", "planner", "trajopt"):
        synthesize_method(meth, m, plan_task(cfg), 4, 0, scene=scene)  # warm-up (numba, OMPL)
        ts = [synthesize_method(meth, m, plan_task(cfg), demos, 0, scene=scene).wall_time_s / demos for _ in range(repeat)]
        per[meth] = float(np.median(ts))
    print(f"synthesis time per demo, {example}, {demos} demos, median of {repeat}")
    rows = []
    for base in ("planner", "trajopt"):
        rows.append(print_row(f"per demo: fte vs {base}", per["fte"], per[base], base))
        rows.append(print_row(f"per demo: fte-oa vs {base}", per["fte-oa"], per[base], base))
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, default=64)
    ap.add_argument("--example", default="push-pick-place")
    a = ap.parse_args()
    run(a.demos, a.example)
