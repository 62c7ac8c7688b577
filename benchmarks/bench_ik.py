"""IK along synthesized demos for the Spot Arm: success on the built-in examples, and time against a
plain Python loop calling pinocchio per sample.

1. Every built-in example: 256 demos synthesized (seed 0, no avoidance), IK of every sample from the
   Spot Arm's rest pose (the examples' experts carry no ``arm_q``) at the synthesis rate; the share
   of samples solved within 1 mm / 0.5 deg, the feasibility reasons, the worst tool error of the
   accepted demos.
2. Timing: push-pick-place, 256 demos resampled to 10 Hz (the dataset rate). Ours:
   :func:`fte.robot.solve_ik` (one numba kernel, parallel over demos). Anchor: the obvious user
   loop, per demo and per sample, damped least squares with ``pinocchio.framesForwardKinematics``,
   ``computeFrameJacobian``, ``log3`` and ``numpy.linalg.solve``, warm-started from the previous
   sample and stopped at the same tolerances (ours iterates further, to 1e-3 x tolerance); looped
   over ``--anchor-demos`` demos and scaled to 256.

Run: ``python benchmarks/bench_ik.py [--demos 256] [--anchor-demos 8]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from _common import median_time, print_row  # noqa: E402
from fte.methods import synthesize  # noqa: E402

from fte.config import config_from_dict  # noqa: E402
from fte.task import plan_task  # noqa: E402
from fte.examples import get_example  # noqa: E402
from fte.metrics import resample_positions, resample_quats  # noqa: E402
from fte.motion.segment import segment  # noqa: E402
from fte.motion.skill import fit  # noqa: E402
from fte.robot import check_feasibility, load_robot, solve_ik, spot_arm_options  # noqa: E402
from fte.robot.ik import targets_in_base  # noqa: E402


def synth(name: str, demos: int):
    ex = get_example(name)
    cfg = config_from_dict(ex.config())
    d = ex.expert()
    m = fit(d, segment(d))
    return d, synthesize(m, plan_task(cfg), demos, 0, avoid=False).batch


def at_rate(batch, rate_hz: float):
    """Each demo resampled uniformly in time to the median demo's sample count at ``rate_hz``."""
    dur = batch.t[:, -1] - batch.t[:, 0]
    n = int(round(float(np.median(dur)) * rate_hz)) + 1
    pos = np.stack([resample_positions(p, n, t) for p, t in zip(batch.pos, batch.t)])
    quat = np.stack([resample_quats(q, n, t) for q, t in zip(batch.quat_xyzw, batch.t)])
    t = np.stack([np.linspace(a[0], a[-1], n) for a in batch.t])
    grip = np.stack([np.interp(tt, a, g) for tt, a, g in zip(t, batch.t, batch.gripper)])
    return t, pos, quat, grip


def pinocchio_loop(robot, pos, quat, q0, max_iter=40, damping=1e-2, wr=0.2):
    """The obvious Python IK: per demo, per sample, DLS with pinocchio calls; warm start."""
    import pinocchio as pin

    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(robot.options.tool_frame)
    off = pin.SE3(robot.options.tool_offset.matrix())
    tgt = targets_in_base(robot, pos, quat)
    W = np.diag([1, 1, 1, wr * wr, wr * wr, wr * wr])
    out = np.empty(pos.shape[:2] + (robot.n,))
    for i in range(pos.shape[0]):
        qf = robot.full_q(q0)
        for k in range(pos.shape[1]):
            T = tgt[i, k]
            for _ in range(max_iter):
                pin.framesForwardKinematics(model, data, qf)
                M = data.oMf[fid] * off
                ep = T[:, 3] - M.translation
                er = pin.log3(T[:, :3] @ M.rotation.T)
                if np.linalg.norm(ep) <= robot.tol_pos_m and np.linalg.norm(er) <= robot.tol_rot_rad:
                    break
                J = pin.computeFrameJacobian(model, data, qf, fid, pin.LOCAL_WORLD_ALIGNED)[:, robot.arm_qidx]
                # the tool offset is a pure rotation for the Spot Arm, so the frame Jacobian is the tool's
                e = np.r_[ep, er]
                dq = np.linalg.solve(J.T @ W @ J + damping * np.eye(robot.n), J.T @ W @ e)
                qf[robot.arm_qidx] = np.clip(qf[robot.arm_qidx] + dq, robot.lower, robot.upper)
            out[i, k] = qf[robot.arm_qidx]
    return out


def run(demos: int = 256, anchor_demos: int = 8) -> list[dict]:
    robot = load_robot(spot_arm_options())
    print(f"Spot Arm base (task frame) {robot.options.base.pos}, rest q {robot.options.rest_q}")
    print(f"IK success on the built-in examples ({demos} demos each, synthesis rate, from the rest pose):")
    batches = {}
    for name in ("write-a", "push-pick-place", "sweep"):
        d, b = synth(name, demos)
        batches[name] = (d, b)
        ik = solve_ik(robot, b.pos, b.quat_xyzw, None, b.gripper)
        f = check_feasibility(robot, ik, b.t)
        acc = f.feasible
        worst_p = f.max_pos_err_m[acc].max() * 1e3 if acc.any() else float("nan")
        worst_r = np.rad2deg(f.max_rot_err_rad[acc].max()) if acc.any() else float("nan")
        sh = f.rejection_shares()
        print(f"  {name:16s} T={b.pos.shape[1]:4d}  samples solved {ik.success_rate:.4%}  demos feasible "
              f"{acc.mean():.1%}  rejected: " + ", ".join(f"{k} {v:.1%}" for k, v in sh.items())
              + f"  accepted max err {worst_p:.3f} mm / {worst_r:.3f} deg  max speed {f.max_speed_ratio.max():.2f}x limit"
              f"  max step {np.abs(np.diff(ik.q, axis=1)).max():.3f} rad")

    _, b = batches["push-pick-place"]
    t, pos, quat, grip = at_rate(b, 10.0)
    print(f"IK timing: push-pick-place, {demos} demos x {pos.shape[1]} samples at 10 Hz")
    solve_ik(robot, pos[:2], quat[:2], None, grip[:2])  # compile
    ours = median_time(lambda: solve_ik(robot, pos, quat, None, grip), repeat=7)
    ik = solve_ik(robot, pos, quat, None, grip)
    print(f"  ours: {ik.success_rate:.4%} samples solved, {ik.iterations.mean():.2f} LM iterations per sample")
    k = min(anchor_demos, demos)
    t0 = time.perf_counter()
    qa = pinocchio_loop(robot, pos[:k], quat[:k], robot.rest_q)
    anchor = (time.perf_counter() - t0) * demos / k
    print(f"  pinocchio loop over {k} demos, scaled to {demos}; its q agrees with ours to "
          f"{np.abs(qa - ik.q[:k]).max():.2e} rad")
    rows = [print_row(f"IK {demos} demos x {pos.shape[1]} samples", ours, anchor, "pin-loop")]
    print(f"  time per demo: ours {ours / demos * 1e3:.3f} ms, pinocchio loop {anchor / demos * 1e3:.2f} ms")
    return rows


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=int, default=256)
    ap.add_argument("--anchor-demos", type=int, default=8)
    a = ap.parse_args()
    run(a.demos, a.anchor_demos)
