"""Batched DMP rollout vs the movement_primitives package looping over goals.

Same trajectory (3D, 1000 steps), same number of weights (50 per dimension), 256 goals. Ours
fits once and rolls all goals out in one closed-form kernel; the anchor
(``movement_primitives.dmp.DMP``, its fastest ``rk4-cython`` or ``euler-cython`` step if the
compiled extension is present) configures and integrates one goal at a time.

Run: ``python benchmarks/bench_dmp.py [--goals 256] [--steps 1000]``
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import median_time, print_row  # noqa: E402

from fte.motion.dmp import fit_dmp, forcing_transform, rollout  # noqa: E402


def trajectory(steps: int):
    t = np.linspace(0.0, 5.0, steps)
    y = np.stack([0.2 * np.sin(2 * np.pi * t / 5 * 1.5), 0.1 * np.cos(2 * np.pi * t / 5), 0.05 * t], 1)
    return t, y


def _unwrap_loop(r):
    # The former Python loop of fte.rotations.unwrap_rotvec: the anchor of the pose-fit row.
    r = np.array(r, dtype=np.float64, copy=True)
    for k in range(1, len(r)):
        n = np.linalg.norm(r[k])
        if n < 1e-12:
            continue
        axis = r[k] / n
        cands = [r[k] + j * 2.0 * np.pi * axis for j in (-2, -1, 0, 1, 2)]
        dists = [np.linalg.norm(c - r[k - 1]) for c in cands]
        r[k] = cands[int(np.argmin(dists))]
    return r


def pose_fit(steps: int = 1000) -> list[dict]:
    """``fte.fit`` of one pose segment of ``steps`` samples whose orientation turns (0.5 rad)."""
    from scipy.spatial.transform import Rotation

    import fte.rotations as rot
    from fte.demo import Segment, make_demo
    from fte.motion.skill import fit

    t, y = trajectory(steps)
    rv = np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.7 * t), 0.1 * t], 1)
    demo = make_demo(t, y, (Rotation.from_quat([1.0, 0, 0, 0]) * Rotation.from_rotvec(rv)).as_quat(), np.zeros(steps))
    seg = [Segment(0, 0, steps - 1, 0.0)]
    ours = median_time(lambda: fit(demo, seg), repeat=21)
    compiled = rot.quat_log_chart

    def former_log_chart(q0, q, unwrap=True):
        # The former path: scipy rotations and the Python unwrap loop.
        if np.asarray(q).ndim != 2:
            return compiled(q0, q, unwrap)
        r = (Rotation.from_quat(q0).inv() * Rotation.from_quat(q)).as_rotvec()
        return _unwrap_loop(r) if unwrap else r

    try:
        rot.quat_log_chart = former_log_chart
        import fte.motion.skill as skill_mod

        skill_mod.quat_log_chart = former_log_chart  # imported by name there
        loop = median_time(lambda: fit(demo, seg), repeat=7)
    finally:
        rot.quat_log_chart = compiled
        skill_mod.quat_log_chart = compiled
    print(f"pose fit: {steps} samples, position + orientation chart, 50 weights per dim")
    return [print_row("pose fit (compiled chart)", ours, loop, "same fit, scipy chart + Python unwrap")]


def run(goals: int = 256, steps: int = 1000, anchor_goals: int | None = None) -> list[dict]:
    t, y = trajectory(steps)
    rng = np.random.default_rng(0)
    g = y[-1] + rng.normal(0, 0.05, (goals, 3))
    y0 = np.repeat(y[:1], goals, 0)
    rows = []
    print(f"DMP: {steps} steps, 3 dims, 50 weights per dim, {goals} goals")
    fit_s = median_time(lambda: fit_dmp(t, y, n_basis=50), repeat=21)
    d = fit_dmp(t, y, n_basis=50)

    def ours():
        s = forcing_transform(d.y0, d.g, y0, g)
        rollout(d, y0, g, None, s)

    roll_s = median_time(ours, repeat=21)
    try:
        from movement_primitives.dmp import DMP
    except ImportError as e:  # pragma: no cover
        print(f"  movement_primitives unavailable ({e}); pip install 'follow-the-expert[bench]'")
        print(f"  fte fit {fit_s * 1e3:.2f} ms, rollout of {goals} goals {roll_s * 1e3:.2f} ms")
        return rows
    dt = float(t[1] - t[0])
    mp = DMP(n_dims=3, execution_time=float(t[-1]), dt=dt, n_weights_per_dim=50, int_dt=dt)
    mp_fit = median_time(lambda: mp.imitate(t, y), repeat=5)
    mp.imitate(t, y)
    step_fn = "rk4-cython"
    try:
        mp.configure(start_y=y[0], goal_y=g[0])
        mp.open_loop(step_function=step_fn)
    except Exception:  # the compiled step is optional in movement_primitives
        step_fn = "rk4"
    n_anchor = goals if anchor_goals is None else min(anchor_goals, goals)

    def anchor():
        for i in range(n_anchor):
            mp.configure(start_y=y[0], goal_y=g[i])
            mp.open_loop(step_function=step_fn)

    a_s = median_time(anchor, repeat=3, warmup=0) * goals / n_anchor
    one = median_time(lambda: (mp.configure(start_y=y[0], goal_y=g[0]), mp.open_loop(step_function=step_fn)), repeat=5)
    rows.append(print_row("fit (1 trajectory)", fit_s, mp_fit, "movement_primitives"))
    rows.extend(pose_fit(steps))
    rows.append(print_row(f"rollout of {goals} goals ({step_fn})", roll_s, a_s, "movement_primitives loop"))
    print(f"  (movement_primitives: {one * 1e3:.1f} ms per {steps}-step rollout"
          + ("" if n_anchor == goals else f"; looped over {n_anchor} goals and scaled to {goals}") + ")")
    # Same answer? The anchor integrates the same ODE with its own forcing fit; compare paths.
    mp.configure(start_y=y[0], goal_y=y[-1])
    _, ymp = mp.open_loop(step_function=step_fn)
    print(f"  reproduction RMSE vs the demo: fte {np.sqrt(np.mean(np.sum((d.reproduce() - y) ** 2, 1))) * 1e3:.4f} mm, "
          f"movement_primitives {np.sqrt(np.mean(np.sum((ymp[:steps] - y) ** 2, 1))) * 1e3:.4f} mm")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--goals", type=int, default=256)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--anchor-goals", type=int, default=None, help="loop the anchor over fewer goals and scale")
    a = ap.parse_args()
    run(a.goals, a.steps, a.anchor_goals)
