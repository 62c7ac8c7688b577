"""A task as the synthesis methods see it: typed options and per-segment roles, no config.

:class:`TaskPlan` is built once from a task config by :func:`fte.task.plan_task` (or by hand) and
is all that :mod:`fte.methods` and the output writers read. The functions here derive, from a
plan and a fitted model, which density layers are obstacles in each segment and which objects
travel with the end effector.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .baselines.mplib import MplibOptions
from .baselines.planner import PlannerOptions
from .baselines.trajopt import TrajOptOptions
from .metrics.task import SuccessPredicate, TaskCheckOptions
from .motion.avoid import AvoidContext, AvoidOptions, HandBody
from .motion.perturb import PerturbSpec
from .scene.layers import FIXTURES_LAYER, TaskScene

__all__ = ["SegmentPlan", "TaskPlan", "segment_obstacles", "avoid_context"]


@dataclass(frozen=True)
class SegmentPlan:
    """One segment's role in the task.

    Attributes
    ----------
    label : str
    object : str or None
        The object the segment's goal belongs to (it moves with that object's perturbation, and is
        not an obstacle in this segment or the next).
    attach : tuple of str or None
        Objects moving rigidly with the end effector in this segment (None: the geometry
        decides, :mod:`fte.motion.attach`).
    avoid_enabled : bool or None
        The density coupling in this segment (None: the task's ``avoid.enabled``).
    avoid_exclude : tuple of str or None
        Objects that are not obstacles in this segment (None: the default list, see
        :func:`segment_obstacles`).
    """

    label: str = ""
    object: str | None = None
    attach: tuple[str, ...] | None = None
    avoid_enabled: bool | None = None
    avoid_exclude: tuple[str, ...] | None = None


@dataclass(frozen=True, eq=False)
class TaskPlan:
    """Everything the synthesis methods need from a task.

    Attributes
    ----------
    name : str
    perturb : PerturbSpec
        What varies between demos, with the objects' nominal poses and the segments' objects.
    segments : tuple of SegmentPlan
        Per segment, in order (may be empty: every segment gets the defaults).
    manipulated : tuple of str
        Objects with role ``manipulated``.
    avoid : AvoidOptions
    planner : PlannerOptions
    trajopt : TrajOptOptions
        With ``view_segments`` resolved.
    wrist_offset : (4, 4) array or None
        ``end_effector_from_camera`` of the wrist camera (the trajopt baseline's view term).
    num_demos, seed, batch_size : int
        Defaults of a run.
    hand : HandBody or None
        Points on the robot's hand the obstacle coupling keeps clear (None: the tool point alone;
        see :func:`fte.robot.hand_body`).
    shapes : dict name -> ObjectShape
        Every object's solid (:mod:`fte.scene.shapes`).
    success : tuple of SuccessPredicate
        What the task must achieve (:mod:`fte.metrics.task`).
    task_check : TaskCheckOptions
        The task stage's options (:mod:`fte.outcomes`).
    writing : WritingOptions or None
        The writing metric (``writing_error`` predicates, the pen-on-board check).
    gripper_open_m, gripper_closed_m : float
        The gripper's opening at gripper value 0 and 1, m.
    mplib : MplibOptions
        The joint-space planner baseline's options.
    joint_world : callable or None
        ``joint_world(scene, expert) -> fte.baselines.mplib.JointWorld``: the robot's collision
        model among the task's obstacles (the physics twin's shapes), for ``--method mplib``;
        None without a robot.
    """

    name: str = "task"
    perturb: PerturbSpec = field(default_factory=PerturbSpec)
    segments: tuple[SegmentPlan, ...] = ()
    manipulated: tuple[str, ...] = ()
    avoid: AvoidOptions = field(default_factory=AvoidOptions)
    planner: PlannerOptions = field(default_factory=PlannerOptions)
    trajopt: TrajOptOptions = field(default_factory=TrajOptOptions)
    wrist_offset: np.ndarray | None = None
    num_demos: int = 256
    seed: int = 0
    batch_size: int = 256
    hand: HandBody | None = None
    shapes: dict = field(default_factory=dict)
    success: tuple[SuccessPredicate, ...] = ()
    task_check: TaskCheckOptions = field(default_factory=TaskCheckOptions)
    writing: object = None
    gripper_open_m: float = 0.08
    gripper_closed_m: float = 0.012
    mplib: MplibOptions = field(default_factory=MplibOptions)
    joint_world: object = None

    def segment(self, k: int) -> SegmentPlan | None:
        """Segment ``k``'s plan (None past the listed segments)."""
        return self.segments[k] if k < len(self.segments) else None


def segment_obstacles(plan: TaskPlan, model, field_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Per segment: the obstacle layers (K, L) and whether the coupling is on (K,).

    By default a segment ignores the fixtures, its own object, the previous segment's object (it
    starts there), and manipulated objects while the gripper is closed (they travel with it).
    ``avoid_exclude`` replaces that list (fixtures stay excluded); ``avoid_enabled: False``
    switches the coupling off in that segment.

    Parameters
    ----------
    plan : TaskPlan
    model : SkillModel
    field_names : tuple of str
        The density field's layer names (``L`` of them).
    """
    k_n = model.n_segments
    g = model.demo.gripper
    closed_thr = 0.5 * (g.min() + g.max()) if g.max() - g.min() > 1e-3 else np.inf
    names = list(field_names)
    active = np.ones((k_n, len(names)), dtype=bool)
    enabled = np.ones(k_n, dtype=bool)
    for k in range(k_n):
        sp = plan.segment(k)
        if sp is not None and sp.avoid_exclude is not None:
            ex = set(sp.avoid_exclude)
        else:
            ex = set()
            if sp is not None and sp.object:
                ex.add(sp.object)
            prev = plan.segment(k - 1) if k > 0 else None
            if prev is not None and prev.object:
                ex.add(prev.object)
            if model.segments[k].gripper > closed_thr:
                ex.update(plan.manipulated)
        ex.add(FIXTURES_LAYER)
        for nm in ex:
            if nm in names:
                active[k, names.index(nm)] = False
        if sp is not None and sp.avoid_enabled is not None:
            enabled[k] = bool(sp.avoid_enabled)
    return active, enabled


def avoid_context(plan: TaskPlan, model, scene: TaskScene, object_poses: dict, *,
                  enabled: bool | None = None) -> AvoidContext:
    """The :class:`~fte.motion.avoid.AvoidContext` of a batch with per-demo ``object_poses``.

    ``enabled`` overrides ``plan.avoid.enabled`` (the collision metric is computed either way).
    """
    active, seg_on = segment_obstacles(plan, model, scene.field.names)
    on = plan.avoid.enabled if enabled is None else bool(enabled)
    seg_on = seg_on & on
    poses = {nm: p for nm, p in object_poses.items() if nm in scene.field.names}
    return AvoidContext(field=scene.field, object_poses=poses, active=active, enabled=seg_on, options=plan.avoid,
                        hand=plan.hand)
