"""Obstacle-aware synthesis of 256 demos in a 1M-Gaussian scene vs movement_primitives' obstacle coupling.

The scene is the push-pick-place example (table, box, bowl, clutter, the real houseplant capture)
plus a scan-like background (walls, floor, shelves of ~1 cm Gaussians) that brings it to 1M
Gaussians. Ours: build the obstacle field once, then synthesize 256 demos with the density
coupling (all six segments, batched). Anchor: ``movement_primitives.dmp.DMP`` with its
``CouplingTermObstacleAvoidance3D`` (a point obstacle at the plant, the best such a library can
use), one demo and one segment at a time, over the same goals; it is looped over a subset and
scaled to 256.

Run: ``python benchmarks/bench_avoid.py [--demos 256] [--anchor-demos 8]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import median_time, print_row  # noqa: E402

from fte.config import config_from_dict  # noqa: E402
from fte.examples import get_example  # noqa: E402
from fte.gaussians import GaussianScene  # noqa: E402
from fte.methods import synthesize  # noqa: E402
from fte.motion.segment import segment  # noqa: E402
from fte.motion.skill import fit  # noqa: E402
from fte.scene.layers import TaskScene, task_density_field  # noqa: E402
from fte.scene.objects import ObjectScene  # noqa: E402
from fte.task import plan_task  # noqa: E402


def room(n: int, seed: int = 0) -> GaussianScene:
    """Scan-like clutter around the workspace: walls, floor, shelves, ~1 cm flat Gaussians."""
    rng = np.random.default_rng(seed)
    parts = []
    k = n // 4
    parts.append(np.stack([rng.uniform(-0.5, 1.5, k), rng.uniform(-1.0, 1.0, k), np.full(k, -0.72)], 1))  # floor
    parts.append(np.stack([np.full(k, 1.3), rng.uniform(-1.0, 1.0, k), rng.uniform(-0.72, 1.2, k)], 1))  # wall
    parts.append(np.stack([rng.uniform(-0.5, 1.5, k), np.full(k, 1.0), rng.uniform(-0.72, 1.2, k)], 1))  # side wall
    rest = n - 3 * k
    parts.append(np.stack([rng.uniform(1.0, 1.28, rest), rng.uniform(-0.9, 0.9, rest),
                           rng.choice([0.2, 0.5, 0.8], rest) + rng.normal(0, 0.01, rest)], 1))  # shelves
    means = np.concatenate(parts).astype(np.float32)
    m = len(means)
    q = rng.normal(size=(m, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    scales = np.exp(rng.normal(np.log(0.006), 0.4, (m, 3))).astype(np.float32)
    scales[:, 2] *= 0.15
    return GaussianScene(means=means, quats_wxyz=q.astype(np.float32), scales=scales,
                         opacities=rng.uniform(0.3, 1.0, m).astype(np.float32),
                         sh=rng.normal(0, 0.3, (m, 1, 3)).astype(np.float32),
                         labels=np.zeros(m, np.int32), label_names=("room",))


def run(demos: int = 256, anchor_demos: int = 8, total: int = 1_000_000) -> list[dict]:
    ex = get_example("push-pick-place")
    cfg = config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    from fte.task.example_scene import build_example_scene

    base = build_example_scene(cfg)
    extra = room(total - base.n)
    bg = GaussianScene.concat([base.background, extra])
    obj = ObjectScene(bg, base.objects)
    print(f"obstacle-aware synthesis: {demos} demos, {m.n_segments} segments, scene of {obj.n:,} Gaussians")
    t0 = time.perf_counter()
    field = task_density_field(obj, ("table",), ee_radius_m=cfg.avoid.ee_radius_m, voxel_m=cfg.avoid.obstacle_voxel_m)
    build_s = time.perf_counter() - t0
    print(f"  obstacle field build (once per scene): {build_s:.2f} s; layers "
          + ", ".join(f"{nm} {field.layer(nm).n}" for nm in field.names))
    scene = TaskScene(obj, field, ("table",))
    synthesize(m, plan_task(cfg), 8, 0, scene=scene, avoid=True)  # compile
    ours = median_time(lambda: synthesize(m, plan_task(cfg), demos, 0, scene=scene, avoid=True), repeat=5)
    plain = median_time(lambda: synthesize(m, plan_task(cfg), demos, 0), repeat=5)
    res = synthesize(m, plan_task(cfg), demos, 0, scene=scene, avoid=True)
    off = synthesize(m, plan_task(cfg), demos, 0, scene=scene, avoid=False)
    print(f"  collision rate: avoidance on {res.batch.extras['collided'].mean():.1%}, "
          f"off {off.batch.extras['collided'].mean():.1%}; without a scene {plain * 1e3:.0f} ms")
    rows = []
    try:
        from movement_primitives.dmp import DMP, CouplingTermObstacleAvoidance3D
    except ImportError as e:  # pragma: no cover
        print(f"  movement_primitives unavailable ({e}); pip install 'follow-the-expert[bench]'")
        print(f"  fte: {ours:.3f} s for {demos} demos")
        return rows
    plant = cfg.objects["plant"].pose.pos
    ct = CouplingTermObstacleAvoidance3D(np.array([plant[0], plant[1], 0.2]))
    goals = res.batch.goals
    mps = []
    for sm in m.models:
        dt = float(np.median(np.diff(sm.t)))
        mp = DMP(n_dims=3, execution_time=float(sm.t[-1]), dt=dt, n_weights_per_dim=50, int_dt=dt)
        mp.imitate(sm.t, m.demo.pos[sm.segment.start:sm.segment.stop + 1])
        mps.append(mp)
    n_a = min(anchor_demos, demos)

    def anchor():
        for i in range(n_a):
            y = goals.start_pos[i]
            for k, mp in enumerate(mps):
                mp.configure(start_y=y, goal_y=goals.pos[i, k])
                _, yy = mp.open_loop(coupling_term=ct)
                y = yy[-1]

    a_s = median_time(anchor, repeat=3, warmup=0) * demos / n_a
    rows.append(print_row(f"{demos} demos with obstacle coupling", ours, a_s, "movement_primitives loop"))
    print(f"  (anchor looped over {n_a} demos and scaled; it sees one point obstacle, fte the whole scene)")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, default=256)
    ap.add_argument("--anchor-demos", type=int, default=8)
    ap.add_argument("--gaussians", type=int, default=1_000_000)
    a = ap.parse_args()
    run(a.demos, a.anchor_demos, a.gaussians)
