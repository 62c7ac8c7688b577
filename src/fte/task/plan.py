"""A task config turned into the typed plan the synthesis methods read.

:func:`plan_task` is the one place where the config's ``objects``, ``segments``, ``perturb``,
``avoid``, ``planner``, ``trajopt``, ``cameras``, ``success``, ``task_check`` and ``synth`` sections become a
:class:`~fte.plan.TaskPlan`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..config import TaskConfig
from ..motion.perturb import PerturbSpec
from ..plan import SegmentPlan, TaskPlan
from ..scene.shapes import shape_of

__all__ = ["plan_task", "perturb_spec", "wrist_offset", "task_hand", "joint_world_factory"]


def perturb_spec(cfg: TaskConfig) -> PerturbSpec:
    """The config's ``perturb`` section with the objects' nominal poses and the segments' objects."""
    return PerturbSpec(
        options=cfg.perturb,
        object_poses={nm: oc.pose.matrix() for nm, oc in cfg.objects.items()},
        moves_with={nm: oc.moves_with for nm, oc in cfg.objects.items() if oc.moves_with is not None},
        segment_objects=tuple(s.object for s in cfg.segments),
        segment_noise=tuple(s.goal_noise for s in cfg.segments),
    )


def wrist_offset(cfg: TaskConfig):
    """``end_effector_from_camera`` (4, 4) of the first wrist camera with a pose, else None."""
    for c in cfg.cameras:
        if c.mount == "wrist" and c.pose is not None:
            return c.pose.matrix()
    return None


def task_hand(cfg: TaskConfig):
    """The hand points the obstacle coupling keeps clear (:func:`fte.robot.hand_body`), or None
    without a robot, without avoidance or with ``robot.avoid_with_hand: false``.

    The points sit ``avoid.ee_radius_m - robot.collision_margin_m`` inside the hand's surface (the
    coupling's field is inflated by the former, the arm's collision check by the latter).
    """
    if cfg.robot is None or not cfg.robot.avoid_with_hand or not cfg.avoid.enabled:
        return None
    from ..robot import hand_body
    from .robot import task_robot

    inset = max(0.0, cfg.avoid.ee_radius_m - cfg.robot.collision_margin_m)
    return hand_body(task_robot(cfg), spacing_m=cfg.robot.hand_spacing_m, inset_m=inset)


def joint_world_factory(cfg: TaskConfig):
    """``make(scene, expert, attachments=()) -> JointWorld`` for ``--method mplib`` (None without a
    robot).

    The robot is loaded, and its collision world built from the physics twin's shapes
    (:func:`fte.task.twin.twin_scene`: the objects, the plant's boxes, the table top) with the
    held objects ``attachments`` (see :func:`fte.baselines.mplib.build_joint_world`), on the
    first call; the last world is kept for the same scene and expert (compared by identity) and
    attachments.
    """
    if cfg.robot is None:
        return None
    last: list = [None, None, None]

    def make(scene, expert, attachments=()):
        key = (scene, expert)
        akey = tuple((int(k), nm, np.asarray(m, np.float64).tobytes()) for k, nm, m in attachments)
        if last[0] is not None and all(a is b for a, b in zip(last[0], key)) and last[2] == akey:
            return last[1]
        from ..baselines.mplib import build_joint_world
        from ..joint_space import start_configuration
        from .robot import task_robot
        from .twin import twin_scene

        robot = task_robot(cfg)
        world = build_joint_world(robot, twin_scene(cfg, scene), start_configuration(robot, expert)[0], cfg.mplib,
                                  attachments=tuple(attachments))
        last[:] = [key, world, akey]
        return world

    return make


def plan_task(cfg: TaskConfig) -> TaskPlan:
    """The :class:`~fte.plan.TaskPlan` of a task config.

    The trajopt baseline's view term acts, unless ``trajopt.view_segments`` says otherwise, in the
    segments that go to an object (where the wrist camera has something to look at).
    """
    segs = tuple(SegmentPlan(label=s.label, object=s.object,
                             attach=None if s.attach is None else tuple(s.attach),
                             avoid_enabled=s.avoid.enabled,
                             avoid_exclude=None if s.avoid.exclude is None else tuple(s.avoid.exclude))
                 for s in cfg.segments)
    trajopt = cfg.trajopt
    if trajopt.view_segments is None:
        view = tuple(k for k, s in enumerate(cfg.segments) if s.object) or None
        trajopt = replace(trajopt, view_segments=view)
    return TaskPlan(
        name=cfg.name,
        shapes={nm: shape_of(nm, oc.shape, oc.size_m) for nm, oc in cfg.objects.items()},
        success=tuple(cfg.success),
        task_check=cfg.task_check,
        writing=cfg.writing,
        gripper_open_m=cfg.render.gripper.open_m,
        gripper_closed_m=cfg.render.gripper.closed_m,
        perturb=perturb_spec(cfg),
        segments=segs,
        manipulated=tuple(nm for nm, oc in cfg.objects.items() if oc.role == "manipulated"),
        avoid=cfg.avoid,
        planner=cfg.planner,
        mplib=cfg.mplib,
        joint_world=joint_world_factory(cfg),
        trajopt=trajopt,
        wrist_offset=wrist_offset(cfg),
        num_demos=cfg.synth.num_demos,
        seed=cfg.synth.seed,
        batch_size=cfg.synth.batch_size,
        hand=task_hand(cfg),
    )
