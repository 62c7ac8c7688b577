"""Every synthesis method behind one call, on the same perturbation samples.

``fte`` (DMP retargeting), ``fte-oa`` (with the density coupling), ``planner`` (RoboSplat-style
keyframes + RRT-Connect; ``planner_obstacles`` plans against the density field), ``mplib`` (the
paper's MPLib baseline: keyframes solved to joints, joint-space RRT-Connect against the robot's
collision meshes and the physics twin's shapes; needs the task's robot) and ``trajopt``
(1001 DEMOS-style demo-anchored optimisation, with its collision term when the task has a
scene). All draw the same perturbations and goals for demo ``i`` (see :mod:`fte.motion.perturb`),
return the same :class:`SynthResult`, and are timed the same way: the wall time covers
generating the trajectories only; the collision metric is computed afterwards, identically for
all. The task comes in as a typed :class:`~fte.plan.TaskPlan` (from :func:`fte.task.plan_task`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .errors import FteError
from .motion.perturb import (
    PerturbationBatch,
    goals_from_perturbations,
    object_poses,
    sample_perturbations,
)
from .motion.skill import SkillModel, SynthBatch, collision_extras, concat_batches
from .plan import TaskPlan, avoid_context, segment_obstacles

__all__ = ["METHODS", "SynthResult", "synthesize", "synthesize_method"]

#: Method names accepted by ``fte synth --method`` and ``fte bench``.
METHODS = ("fte", "fte-oa", "planner", "mplib", "trajopt")


@dataclass(frozen=True, eq=False)
class SynthResult:
    """The output of :func:`synthesize`.

    Attributes
    ----------
    batch : SynthBatch
        All ``N`` demos.
    perturbations : PerturbationBatch
    object_poses : dict name -> (N, 4, 4) array
        World pose of every configured object in every demo.
    wall_time_s : float
        Time spent generating the trajectories from the goals, s.
    """

    batch: SynthBatch
    perturbations: PerturbationBatch
    object_poses: dict
    wall_time_s: float


def held_objects(plan: TaskPlan, model: SkillModel) -> tuple:
    """The objects the expert holds in each segment, as ``(k, name, tool_from_object (4, 4))``.

    From the expert's own object motion (:func:`fte.motion.attach.object_motion`, the task's
    semantics): an object carried through most of segment ``k``, at its pose relative to the tool
    in the middle of the segment. A retargeted grasp keyframe moves with its object, so the
    relative pose of a synthesized grasp is the expert's (the ``mplib`` baseline's attached
    objects).
    """
    from scipy.spatial.transform import Rotation

    from .motion.attach import gripper_threshold, object_motion, object_roles

    if not plan.manipulated:
        return ()
    d = model.demo
    opts = plan.task_check.attach
    thr = gripper_threshold(d.gripper, opts.gripper_threshold)
    attach = tuple(s.attach for s in plan.segments)
    b = np.asarray(model.bounds) - model.bounds[0]
    roles = object_roles(d.pos, d.quat_xyzw, d.gripper, d.t, b, plan.perturb.object_poses, plan.shapes,
                         plan.manipulated, attach=attach, options=opts, threshold=thr)
    mo = object_motion(d.pos[None], d.quat_xyzw[None], d.gripper[None], d.t, b, plan.perturb.object_poses,
                       plan.shapes, plan.manipulated, push=roles, attach=attach, options=opts, threshold=thr)
    out = []
    for k in range(model.n_segments):
        lo, hi = int(b[k]), int(b[k + 1])
        for nm in plan.manipulated:
            held = mo.carried[nm][0, lo:hi + 1]
            if hi <= lo or held.mean() <= 0.5:
                continue
            i = lo + int(np.flatnonzero(held)[len(np.flatnonzero(held)) // 2])
            tool = np.eye(4)
            tool[:3, :3] = Rotation.from_quat(d.quat_xyzw[i]).as_matrix()
            tool[:3, 3] = d.pos[i]
            out.append((k, nm, np.linalg.inv(tool) @ mo.poses[nm][0, i]))
    return tuple(out)


def synthesize(
    model: SkillModel,
    plan: TaskPlan,
    num_demos: int | None = None,
    seed: int | None = None,
    *,
    batch_size: int | None = None,
    progress=None,
    scene=None,
    avoid: bool | None = None,
) -> SynthResult:
    """Synthesize ``num_demos`` demonstrations with FTE.

    The rollout of every chunk of ``batch_size`` demos is one batched computation; demos are
    identical whatever the chunking (each demo's randomness comes from its own generator, see
    :mod:`fte.motion.perturb`).

    Parameters
    ----------
    model : SkillModel
    plan : TaskPlan
        Supplies the perturbations and, by default, ``num_demos``, ``seed`` and ``batch_size``.
    num_demos, seed, batch_size : int, optional
        Override the plan's.
    progress : callable, optional
        Called as ``progress(done, total)`` after each chunk.
    scene : fte.scene.layers.TaskScene, optional
        With a scene, segments avoid its obstacles (unless ``avoid`` is False or the plan
        switches it off) and every demo gets the collision metric (``batch.extras``).
    avoid : bool, optional
        Override ``plan.avoid.enabled``.

    ``wall_time_s`` covers generating the trajectories from the goals (as for every method).
    """
    on = scene is not None and bool(plan.avoid.enabled if avoid is None else avoid)
    return synthesize_method("fte-oa" if on else "fte", model, plan, num_demos, seed, scene=scene,
                             batch_size=batch_size, progress=progress)


def synthesize_method(
    method: str,
    model: SkillModel,
    plan: TaskPlan,
    num_demos: int | None = None,
    seed: int | None = None,
    *,
    scene=None,
    batch_size: int | None = None,
    progress=None,
    planner_obstacles: bool = False,
    start_index: int = 0,
    index=None,
    attempt=0,
) -> SynthResult:
    """Synthesize ``num_demos`` demos with ``method`` (one of :data:`METHODS`).

    Parameters
    ----------
    method : str
    model : SkillModel
    plan : TaskPlan
    num_demos, seed, batch_size : int, optional
        Override the plan's defaults.
    scene : fte.scene.layers.TaskScene, optional
        Needed by ``fte-oa`` and ``planner_obstacles``; with it every method gets the collision
        metric in ``batch.extras``.
    progress : callable ``(done, total)``, optional
    planner_obstacles : bool
        ``planner`` plans against the density field.
    start_index : int
        Index of the first demo: demos ``start_index .. start_index + num_demos - 1`` of the run
        (a shard of it; demo ``i`` is the same whatever range it is synthesized in).
    index : (n,) int array, optional
        Synthesize these demo indices (instead of the range from ``start_index``).
    attempt : int or (n,) int array
        Redraw number per demo (see :func:`~fte.motion.perturb.sample_perturbations`; 0: the
        first draw).
    """
    if method not in METHODS:
        raise FteError(f"method: unknown {method!r}; expected one of {', '.join(METHODS)}")
    if method == "mplib" and plan.joint_world is None:
        raise FteError(f"{plan.name}: method 'mplib' plans the robot's joints; the task has no 'robot' section")
    if scene is None and (method == "fte-oa" or (method == "planner" and planner_obstacles)):
        raise FteError(f"{plan.name}: method {method!r}{' with obstacles' if planner_obstacles else ''} needs a scene "
                       "(the task has no 'scene' section)")
    n = plan.num_demos if num_demos is None else int(num_demos)
    if index is not None:
        n = len(index)
    seed = plan.seed if seed is None else int(seed)
    bs = plan.batch_size if batch_size is None else int(batch_size)
    pb = sample_perturbations(plan.perturb, model.n_segments, n, seed, start_index=int(start_index), index=index,
                              attempt=attempt)
    goals = goals_from_perturbations(model, plan.perturb, pb)
    poses = object_poses(plan.perturb, pb)
    ctx = None
    if scene is not None:
        ctx = avoid_context(plan, model, scene, poses, enabled=True)
    t0 = time.perf_counter()
    parts = []
    if method in ("fte", "fte-oa"):
        for a in range(0, n, bs):
            sl = slice(a, min(a + bs, n))
            av = ctx.take(sl) if (method == "fte-oa") else None
            parts.append(model.rollout(goals.take(sl), avoid=av, measure=False))
            if progress is not None:
                progress(sl.stop, n)
    elif method == "mplib":
        from .baselines.mplib import synthesize_mplib

        world = plan.joint_world(scene, model.demo, held_objects(plan, model))
        opts = plan.mplib if plan.mplib.seed is not None else replace(plan.mplib, seed=seed)
        active = segment_obstacles(plan, model, world.body_names)[0] if world.body_names else None
        parts.append(synthesize_mplib(model, goals, world, object_poses=poses, active=active, avoid=ctx,
                                      options=opts, indices=pb.index, progress=progress, measure=False))
    elif method == "planner":
        from .baselines.planner import synthesize_planner

        opts = plan.planner if plan.planner.seed is not None else replace(plan.planner, seed=seed)
        if planner_obstacles != opts.obstacles:
            opts = replace(opts, obstacles=bool(planner_obstacles))
        parts.append(synthesize_planner(model, goals, avoid=ctx if planner_obstacles else None,
                                        options=opts, indices=pb.index, progress=progress, measure=False))
    else:
        from threadpoolctl import threadpool_limits

        from .baselines.trajopt import synthesize_trajopt

        # One optimisation per demo: BLAS threads only oversubscribe the cores here.
        with threadpool_limits(1):
            for a in range(0, n, bs):
                sl = slice(a, min(a + bs, n))
                parts.append(synthesize_trajopt(model, goals.take(sl), avoid=None if ctx is None else ctx.take(sl),
                                                options=plan.trajopt, camera_offset=plan.wrist_offset, measure=False))
                if progress is not None:
                    progress(sl.stop, n)
    batch = concat_batches(parts)
    wall = time.perf_counter() - t0
    if ctx is not None:
        batch = replace(batch, extras={**batch.extras, **collision_extras(batch.pos, batch.bounds, ctx)})
    return SynthResult(batch=batch, perturbations=pb, object_poses=poses, wall_time_s=wall)
