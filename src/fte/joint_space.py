"""The robot stage of synthesis: a joint path for every demo, its feasibility, the arm's collisions,
and deterministic redraws of the demos the robot cannot run.

For a :class:`~fte.methods.SynthResult` and a loaded :class:`~fte.robot.Robot`:

1. **Start configuration.** The expert's own ``arm_q`` at its first sample when its file has one
   (columns matched by name), else IK of the expert's first pose from the robot's ``rest_q``.
   The expert's whole path is solved first: if the robot cannot follow it, the base pose (or the
   tool frame) is wrong, and that is reported before anything else is done.
2. **IK** of every demo (:func:`fte.robot.solve_ik`, warm-started sample to sample from that
   start), **feasibility** (:func:`fte.robot.check_feasibility`: IK failure, joint limits, speed,
   acceleration) and, with a scene, **arm collisions** (:func:`fte.robot.arm_collisions`) against
   the same layers, per-segment exclusions and per-demo object poses as the end effector's
   collision metric (:func:`fte.plan.avoid_context`), but not the same inflation: the end
   effector's field is inflated by ``avoid.ee_radius_m`` because it is queried at the gripper's
   centre, the arm's points lie on its surface, so their field (:func:`arm_obstacle_field`, built
   once per run) is inflated only by ``robot.collision_margin_m``.
3. **Redraws.** With ``robot.reject_infeasible``, a demo that is infeasible (or, with
   ``robot.reject_arm_collisions``, whose arm collides) is synthesized again from the next block
   of its own generator stream (attempt ``r`` of demo ``i`` depends only on ``(seed, i, r)``,
   :func:`fte.motion.perturb.sample_perturbations`), up to ``robot.max_redraws`` times; demo
   ``i`` is therefore the same whatever the batch size. A demo still rejected after that is left
   out. Without rejection (``keep_infeasible``) every demo is kept, flagged.

The joints go into ``batch.extras["arm_q"]`` (N, T, n + G): the arm joints, then the gripper joints
set from the gripper value (the layout of the paper's Spot files, ``arm_sh0 .. arm_wr1, arm_f1x``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .errors import FteError
from .methods import SynthResult, synthesize_method
from .motion.skill import Goals, SynthBatch
from .plan import TaskPlan, avoid_context
from .robot import (
    REASONS,
    ArmCollisions,
    Feasibility,
    IKResult,
    Robot,
    check_feasibility,
    collision_points,
    ik_first_pose,
    q0_from_demo,
    solve_ik,
)
from .robot.ik import arm_q_of_demo

__all__ = ["JointCheck", "JointSpaceResult", "start_configuration", "check_expert", "check_batch", "planned_joints",
           "joint_space", "arm_obstacle_field", "arm_collisions_as_drawn", "ARM_COLLISION"]

#: The rejection reason of a demo whose arm collides (besides :data:`fte.robot.REASONS`).
ARM_COLLISION = "arm_collision"


@dataclass(frozen=True, eq=False)
class JointCheck:
    """The robot's view of ``N`` demos.

    Attributes
    ----------
    ik : IKResult
    feasibility : Feasibility
    arm : ArmCollisions or None
        None without a scene.
    rejected : (N,) bool
        Rejected under the run's policy (infeasible, or the arm collides when that rejects).
    """

    ik: IKResult
    feasibility: Feasibility
    arm: ArmCollisions | None
    rejected: np.ndarray

    def reasons(self, i: int) -> tuple[str, ...]:
        """Why demo ``i`` is infeasible (and whether its arm collides), in :data:`REASONS` order."""
        out = [r for r in REASONS if bool(getattr(self.feasibility, r)[i])]
        if self.arm is not None and bool(self.arm.collided[i]):
            out.append(ARM_COLLISION)
        return tuple(out)


@dataclass(frozen=True, eq=False)
class JointSpaceResult:
    """The demos after the robot stage.

    Attributes
    ----------
    result : SynthResult
        The demos that are written (redrawn ones in place, dropped ones left out), with
        ``batch.extras``: ``arm_q`` (N, T, n + G) rad, ``robot_feasible`` (N,) bool,
        ``joint_speed_ratio`` (N,) (largest joint speed over its limit) and, with a scene,
        ``arm_collided`` (N,) bool and ``arm_clearance`` (N,) (``rho_th - rho_max`` over the arm).
    joint_names : tuple of str
        Columns of ``arm_q``: the arm joints, then the gripper joints.
    check : JointCheck
        Of the written demos.
    attempts : (N,) int
        The attempt each written demo comes from (0: its first draw).
    report : dict
        metrics.json's ``robot`` section (see :func:`joint_space`).
    """

    result: SynthResult
    joint_names: tuple[str, ...]
    check: JointCheck
    attempts: np.ndarray
    report: dict

    def demo_attrs(self, i: int) -> dict:
        """demos.h5 attributes of written demo ``i``: ``fte_feasible``, ``fte_infeasible_reasons``,
        ``fte_attempt``."""
        return {"fte_feasible": not bool(self.check.rejected[i]),
                "fte_infeasible_reasons": list(self.check.reasons(i)),
                "fte_attempt": int(self.attempts[i])}


def start_configuration(robot: Robot, expert) -> tuple[np.ndarray, str]:
    """Where IK starts: the expert's recorded joints at its first sample, else IK of its first pose.

    Returns
    -------
    (n,) float64 arm joints, and ``"expert arm_q"`` or ``"ik of the expert's first pose"``.
    """
    q0 = q0_from_demo(robot, expert)
    if q0 is not None:
        return np.clip(q0, robot.lower, robot.upper), "expert arm_q"
    ik = ik_first_pose(robot, expert.pos[:1], expert.quat_xyzw[:1])
    return ik.q[0, 0], "ik of the expert's first pose"


def _where(robot: Robot) -> str:
    return f"{robot.urdf} (robot.base pos {tuple(round(x, 4) for x in robot.options.base.pos)})"


def check_expert(robot: Robot, expert, q0: np.ndarray) -> IKResult:
    """IK of the expert's own path; an error if the robot cannot follow it (a wrong base pose).

    Raises
    ------
    FteError
        Naming the expert's file and the first sample out of reach.
    """
    if expert.joints is not None:
        arm_q_of_demo(robot, expert)  # wrong width or names: an error naming the file
    ik = solve_ik(robot, expert.pos, expert.quat_xyzw, q0, expert.gripper)
    bad = ~ik.success[0]
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise FteError(
            f"{expert.source}: the robot {_where(robot)} cannot reach the expert's own path: IK fails at "
            f"{int(bad.sum())} of {len(bad)} samples, first at sample {k} (t = {expert.t[k] - expert.t[0]:.2f} s, "
            f"pos {np.round(expert.pos[k], 3).tolist()}, error {ik.pos_err_m[0, k] * 1e3:.1f} mm / "
            f"{np.rad2deg(ik.rot_err_rad[0, k]):.2f} deg); every demo would be out of reach: move robot.base "
            f"or check robot.tool_frame / tool_offset")
    return ik


def arm_obstacle_field(scene, plan: TaskPlan, margin_m: float):
    """The obstacle field of the arm's surface points: the scene's layers, inflated by ``margin_m``.

    Built like the end effector's (:func:`fte.scene.layers.task_density_field`, clusters of
    ``plan.avoid.obstacle_voxel_m``, the default opacity floor and cutoff) but with
    ``ee_radius_m=margin_m``: a surface point collides where it is within about the margin of an
    obstacle's splats, not within the gripper's radius. Same layer names, so the per-segment
    exclusions of :func:`fte.plan.segment_obstacles` apply unchanged.
    """
    from .scene.layers import TaskScene, task_density_field

    field = task_density_field(scene.objects, scene.fixtures, ee_radius_m=float(margin_m),
                               voxel_m=plan.avoid.obstacle_voxel_m)
    return TaskScene(objects=scene.objects, field=field, fixtures=scene.fixtures)


def check_batch(robot: Robot, points, res: SynthResult, q0: np.ndarray, plan: TaskPlan, model, scene=None, *,
                reject_arm_collisions: bool = False, arm_scene=None) -> JointCheck:
    """IK, feasibility and (with a scene) arm collisions of every demo of ``res``.

    ``arm_scene`` is the scene whose field the arm is checked against (:func:`arm_obstacle_field`;
    default: built here from ``scene`` with ``robot.options.collision_margin_m``).
    """
    b = res.batch
    ik = planned_joints(robot, b)
    if ik is None:
        ik = solve_ik(robot, b.pos, b.quat_xyzw, q0, b.gripper)
    feas = check_feasibility(robot, ik, b.t)
    arm = None
    rejected = ~feas.feasible
    if scene is not None and points is not None:
        from .robot import arm_collisions

        if arm_scene is None:
            arm_scene = arm_obstacle_field(scene, plan, robot.options.collision_margin_m)
        ctx = avoid_context(plan, model, arm_scene, res.object_poses, enabled=True)
        arm = arm_collisions(robot, points, ik.q, b.gripper, ctx, b.bounds)
        if reject_arm_collisions:
            rejected = rejected | arm.collided
    return JointCheck(ik=ik, feasibility=feas, arm=arm, rejected=rejected)


def planned_joints(robot: Robot, batch: SynthBatch) -> IKResult | None:
    """The joints a joint-space method planned (``--method mplib``), as an :class:`IKResult`, or
    None when the batch carries none (then IK solves them).

    A method that plans joints puts them in ``extras["arm_q"]`` (N, T, n + G) with
    ``extras["plan_ok"]`` (N,); the poses are their forward kinematics, so the tool errors are 0.
    A demo whose planning failed (``plan_ok`` False) counts as IK failure at every sample: the
    robot has no collision-free joint path for it, and the stage redraws it.
    """
    ex = batch.extras
    if "arm_q" not in ex or "plan_ok" not in ex:
        return None
    q = np.ascontiguousarray(np.asarray(ex["arm_q"], dtype=np.float64)[..., :robot.n])
    if q.shape != batch.pos.shape[:2] + (robot.n,):
        raise FteError(f"batch.extras['arm_q']: expected {batch.pos.shape[:2] + (robot.n,)} arm joints, got {q.shape}")
    ok = np.broadcast_to(np.asarray(ex["plan_ok"], dtype=bool)[:, None], q.shape[:2]).copy()
    zero = np.zeros(q.shape[:2])
    return IKResult(q=q, success=ok, pos_err_m=zero, rot_err_rad=zero.copy(), iterations=np.zeros(q.shape[:2], np.int32),
                    joint_names=tuple(robot.arm_joints))


def arm_collisions_as_drawn(robot: Robot, model, plan: TaskPlan, res: SynthResult, expert, scene):
    """The arm collisions of every demo of ``res`` as it is (IK from the expert's start, no
    redraws): what the robot stage sees at a first draw. An :class:`fte.robot.ArmCollisions`."""
    q0, _, _, points, arm_scene = _fixed_inputs(robot, expert, plan, scene)
    return check_batch(robot, points, res, q0, plan, model, scene, arm_scene=arm_scene).arm


# ----------------------------------------------------------------------------------------------
# rows of results


def _set_rows(a, idx, v):
    if a is None:
        return None
    a = a.copy()
    a[idx] = v
    return a


_GOAL_FIELDS = ("pos", "quat_xyzw", "rot_prior", "start_pos", "start_quat_xyzw", "time_scale", "start_ref", "ori_ref")
_PB_FIELDS = ("index", "objects", "goal_noise", "task", "start", "time_scale")


def _take(res: SynthResult, idx) -> SynthResult:
    b = res.batch
    batch = SynthBatch(t=b.t[idx], pos=b.pos[idx], quat_xyzw=b.quat_xyzw[idx], gripper=b.gripper[idx],
                       bounds=b.bounds, goals=b.goals.take(idx), extras={k: v[idx] for k, v in b.extras.items()})
    return replace(res, batch=batch, perturbations=res.perturbations.take(idx),
                   object_poses={k: v[idx] for k, v in res.object_poses.items()})


def _splice(res: SynthResult, idx: np.ndarray, sub: SynthResult) -> SynthResult:
    """``res`` with rows ``idx`` replaced by the demos of ``sub`` (same model, same length)."""
    b, s = res.batch, sub.batch
    if s.pos.shape[1:] != b.pos.shape[1:] or not np.array_equal(s.bounds, b.bounds):
        raise FteError("redrawn demos do not have the batch's samples (the rollout length changed)")
    goals = Goals(*[_set_rows(getattr(b.goals, f), idx, getattr(s.goals, f)) for f in _GOAL_FIELDS])
    extras = {k: _set_rows(v, idx, s.extras[k]) for k, v in b.extras.items() if k in s.extras}
    batch = SynthBatch(t=_set_rows(b.t, idx, s.t), pos=_set_rows(b.pos, idx, s.pos),
                       quat_xyzw=_set_rows(b.quat_xyzw, idx, s.quat_xyzw), gripper=_set_rows(b.gripper, idx, s.gripper),
                       bounds=b.bounds, goals=goals, extras=extras)
    p, q = res.perturbations, sub.perturbations
    att = np.zeros(p.n, np.int64) if p.attempt is None else p.attempt.copy()
    att[idx] = 0 if q.attempt is None else q.attempt
    pb = replace(p, **{f: _set_rows(getattr(p, f), idx, getattr(q, f)) for f in _PB_FIELDS},
                 attempt=att if att.any() else None)
    poses = {k: _set_rows(v, idx, sub.object_poses[k]) for k, v in res.object_poses.items()}
    return replace(res, batch=batch, perturbations=pb, object_poses=poses)


def _splice_check(c: JointCheck, idx: np.ndarray, s: JointCheck) -> JointCheck:
    ik = replace(c.ik, **{f: _set_rows(getattr(c.ik, f), idx, getattr(s.ik, f))
                          for f in ("q", "success", "pos_err_m", "rot_err_rad", "iterations")})
    fe = Feasibility(**{f: _set_rows(getattr(c.feasibility, f), idx, getattr(s.feasibility, f))
                        for f in Feasibility.__dataclass_fields__})
    arm = None
    if c.arm is not None:
        arm = replace(c.arm, **{f: _set_rows(getattr(c.arm, f), idx, getattr(s.arm, f))
                                for f in ("rho", "rho_max", "clearance", "collided", "worst_link")})
    return JointCheck(ik=ik, feasibility=fe, arm=arm, rejected=_set_rows(c.rejected, idx, s.rejected))


def _take_check(c: JointCheck, idx) -> JointCheck:
    ik = replace(c.ik, **{f: getattr(c.ik, f)[idx] for f in ("q", "success", "pos_err_m", "rot_err_rad", "iterations")})
    fe = Feasibility(**{f: getattr(c.feasibility, f)[idx] for f in Feasibility.__dataclass_fields__})
    arm = None if c.arm is None else replace(c.arm, **{f: getattr(c.arm, f)[idx] for f in
                                                       ("rho", "rho_max", "clearance", "collided", "worst_link")})
    return JointCheck(ik=ik, feasibility=fe, arm=arm, rejected=c.rejected[idx])


# ----------------------------------------------------------------------------------------------
# the stage


def _summary(c: JointCheck, res: SynthResult) -> dict:
    f = c.feasibility
    n = len(f.feasible)
    shares = f.rejection_shares()
    out = {"num_demos": n, "ik_success_samples": c.ik.success_rate, "feasible_share": float(f.feasible.mean()) if n else 1.0,
           "rejected_share": float(c.rejected.mean()) if n else 0.0,
           "infeasible_share_by_reason": {r: shares[r] for r in REASONS},
           "max_joint_speed_ratio": float(f.max_speed_ratio.max()) if n else 0.0}
    ok = f.feasible
    if ok.any():
        out["accepted_max_pos_err_m"] = float(f.max_pos_err_m[ok].max())
        out["accepted_max_rot_err_deg"] = float(np.rad2deg(f.max_rot_err_rad[ok].max()))
    if c.arm is not None:
        out["infeasible_share_by_reason"][ARM_COLLISION] = float(c.arm.collided.mean()) if n else 0.0
        out["arm_collision_rate"] = float(c.arm.collided.mean()) if n else 0.0
        out["arm_min_clearance"] = float(c.arm.clearance.min()) if n else None
        names = c.arm.link_names
        hit = c.arm.worst_link[c.arm.collided]
        out["arm_collision_links"] = {names[k]: int((hit == k).sum()) for k in np.unique(hit) if k >= 0}
    ex = res.batch.extras
    if "collided" in ex:
        out["ee_collision_rate"] = float(np.mean(ex["collided"])) if n else 0.0
        out["ee_min_clearance"] = float(np.min(ex["clearance"])) if n else None
    return out


# (robot, expert, plan, scene) -> what the robot stage derives from them alone, for the last call:
# every shard of a sharded run in one process has the same objects (fte.pipeline.run_context).
_FIXED: list = [None, None]


def _fixed_inputs(robot: Robot, expert, plan: TaskPlan, scene):
    """Start configuration, the expert's IK, the arm's collision points and obstacle field.

    They depend on these objects only; the last call's are kept (the key holds the objects
    themselves, compared by identity) so the shards of a run do not rebuild them.
    """
    key = (robot, expert, plan, scene)
    if _FIXED[0] is not None and all(a is b for a, b in zip(_FIXED[0], key)):
        return _FIXED[1]
    o = robot.options
    q0, q0_src = start_configuration(robot, expert)
    ik_e = check_expert(robot, expert, q0)
    points = collision_points(robot, o.collision_points) if scene is not None else None
    arm_scene = arm_obstacle_field(scene, plan, o.collision_margin_m) if scene is not None else None
    _FIXED[:] = [key, (q0, q0_src, ik_e, points, arm_scene)]
    return _FIXED[1]


def joint_space(robot: Robot, model, plan: TaskPlan, res: SynthResult, expert, *, method: str, seed: int,
                scene=None, keep_infeasible: bool = False, batch_size: int | None = None,
                planner_obstacles: bool = False, reporter=None, extra_reject=None) -> JointSpaceResult:
    """The robot stage (see the module docstring).

    Parameters
    ----------
    robot : Robot
    model : SkillModel
    plan : TaskPlan
    res : SynthResult
        The synthesized demos (attempt 0 of each).
    expert : Demo
        The expert (its ``arm_q`` starts the IK when present).
    method, seed, scene, batch_size, planner_obstacles
        As the run synthesized ``res`` (redraws are synthesized the same way).
    keep_infeasible : bool
        Keep every demo, flagged (no redraws), whatever ``robot.reject_infeasible`` says.
    reporter : fte.progress.Reporter, optional
    extra_reject : callable, optional
        ``extra_reject(SynthResult) -> (N,) bool``: redrawn demos this rejects are redrawn again
        (the task stage's check, so that a redraw still does its task).

    Returns
    -------
    JointSpaceResult
        Its ``report`` holds ``before_rejection`` and ``after_rejection`` summaries (IK success
        share of samples, infeasible share per reason, arm and end-effector collision rates and
        minimum clearances), the redraw counts and the demos left out.

    Raises
    ------
    FteError
        The expert's own path is out of reach (a wrong base pose), ``arm_q`` of the wrong width,
        or no demo is feasible after the redraws.
    """
    o = robot.options
    q0, q0_src, ik_e, points, arm_scene = _fixed_inputs(robot, expert, plan, scene)
    reject = bool(o.reject_infeasible) and not keep_infeasible
    t0 = time.perf_counter()
    check = check_batch(robot, points, res, q0, plan, model, scene, reject_arm_collisions=o.reject_arm_collisions,
                        arm_scene=arm_scene)
    before = _summary(check, res)
    attempts = np.zeros(res.batch.n, np.int64)
    redraws = 0
    if reject:
        for r in range(1, int(o.max_redraws) + 1):
            idx = np.flatnonzero(check.rejected)
            if not len(idx):
                break
            if reporter is not None:
                reporter.info(f"redrawing {len(idx)} demos the robot cannot run (attempt {r})")
            sub = synthesize_method(method, model, plan, seed=seed, scene=scene, batch_size=batch_size,
                                    planner_obstacles=planner_obstacles,
                                    index=res.perturbations.index[idx], attempt=r)
            sc = check_batch(robot, points, sub, q0, plan, model, scene, reject_arm_collisions=o.reject_arm_collisions,
                             arm_scene=arm_scene)
            if extra_reject is not None:
                sc = replace(sc, rejected=sc.rejected | np.asarray(extra_reject(sub), dtype=bool))
            res = _splice(res, idx, sub)
            check = _splice_check(check, idx, sc)
            attempts[idx] = r
            redraws += len(idx)
    dropped = np.zeros(0, np.int64)
    if reject and check.rejected.any():
        dropped = res.perturbations.index[check.rejected]
        keep = np.flatnonzero(~check.rejected)
        if not len(keep):
            c = _summary(check, res)["infeasible_share_by_reason"]
            raise FteError(f"{plan.name}: no demo is feasible for the robot {_where(robot)} after "
                           f"{o.max_redraws} redraws (infeasible shares: "
                           + ", ".join(f"{k} {v:.0%}" for k, v in c.items()) + "); nothing written")
        res, check, attempts = _take(res, keep), _take_check(check, keep), attempts[keep]
    b = res.batch
    grip_cols = np.repeat(robot.gripper_joint_value(b.gripper)[..., None], len(robot.gripper_qidx), axis=2)
    names = tuple(robot.arm_joints) + tuple(o.gripper_joints)
    extras = {**b.extras, "arm_q": np.concatenate([check.ik.q, grip_cols], axis=2),
              "robot_feasible": check.feasibility.feasible.copy(),
              "joint_speed_ratio": check.feasibility.max_speed_ratio.copy()}
    if check.arm is not None:
        extras["arm_collided"] = check.arm.collided.copy()
        extras["arm_clearance"] = check.arm.clearance.copy()
    res = replace(res, batch=replace(b, extras=extras))
    report = {
        "urdf": str(robot.urdf), "joint_names": list(names), "base": {"pos": list(o.base.pos),
                                                                       "quat_xyzw": list(o.base.quat_xyzw)},
        "ik_start": q0_src, "q0": q0.tolist(),
        "expert_ik": {"samples": int(ik_e.success.size), "max_pos_err_m": float(ik_e.pos_err_m.max()),
                      "max_rot_err_deg": float(np.rad2deg(ik_e.rot_err_rad.max()))},
        "reject_infeasible": reject, "reject_arm_collisions": bool(o.reject_arm_collisions),
        "max_redraws": int(o.max_redraws), "collision_margin_m": float(o.collision_margin_m),
        "redraws": {"total": int(redraws), "demos_redrawn": int((attempts > 0).sum()),
                    "max_per_demo": int(attempts.max()) if len(attempts) else 0},
        "dropped": {"count": int(len(dropped)), "indices": dropped.tolist()},
        "before_rejection": before, "after_rejection": _summary(check, res),
        "wall_time_s": time.perf_counter() - t0,
    }
    return JointSpaceResult(result=res, joint_names=names, check=check, attempts=attempts, report=report)
