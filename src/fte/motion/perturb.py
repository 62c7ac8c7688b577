"""Sample what varies between synthesized demos, and turn it into per-segment goals.

Every demo ``i`` draws from its own generator ``numpy.random.default_rng([seed, i])`` in a fixed
order (task, start, objects by name, segment goal noise, time scale), always drawing the same
number of numbers per item, so demo ``i`` is the same whatever the number of demos, the batch
size, the worker count, or which other perturbations are switched on. A demo that is redrawn
(e.g. infeasible for the robot, :mod:`fte.joint_space`) takes the next block of the same stream:
attempt ``r`` of demo ``i`` is block ``r`` of ``default_rng([seed, i])``, so it depends only on
``(seed, i, r)``, and attempt 0 is the first draw.

A rigid perturbation is stored as its raw components (translation, m, and rotation vector, rad,
along/about the axes of its frame); :func:`delta_transform` turns it into a 4x4 world-frame
transform that rotates about the perturbed thing's own origin.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import Field
from scipy.spatial.transform import Rotation

from ..options import (
    Bounded,
    OptionsModel,
    Vec3,
    rigid_from_uniform,
    truncnorm_from_uniform,
)
from .skill import Goals, SkillModel

__all__ = [
    "TimeScale",
    "PerturbOptions",
    "PerturbSpec",
    "PerturbationBatch",
    "sample_perturbations",
    "delta_transform",
    "goals_from_perturbations",
    "object_poses",
    "demo_rng",
]


class TimeScale(OptionsModel):
    """Whole-demo duration factor ``1 + e``, ``e`` a truncated Gaussian (bound default: 2 sigma, at most 0.9)."""

    sigma: float = Field(0.0, ge=0.0)
    bound: float | None = Field(None, ge=0.0, lt=1.0)


class PerturbOptions(OptionsModel):
    """What varies between synthesized demos (the task config's ``perturb:`` section).

    objects: per named object, how its pose varies (segments tied to it follow).
    task: one rigid transform of the whole task (all objects and goals) about ``task_origin``.
    start: the robot's start pose.
    time_scale: whole-demo duration factor.
    """

    objects: dict[str, Bounded] = {}
    task: Bounded | None = None
    task_origin: Vec3 = (0.0, 0.0, 0.0)
    start: Bounded | None = None
    time_scale: TimeScale | None = None


@dataclass(frozen=True, eq=False)
class PerturbSpec:
    """Everything perturbation sampling needs: the options plus the task's objects and segments.

    Attributes
    ----------
    options : PerturbOptions
    object_poses : dict name -> (4, 4) array
        Nominal world pose of every object of the task (robot base frame, m), in task order.
    moves_with : dict name -> name
        Objects that share another object's perturbation.
    segment_objects : tuple of (str or None)
        Per segment (in order; may be shorter than the model's segments), the object its goal
        belongs to.
    segment_noise : tuple of (Bounded or None)
        Per segment, the goal noise.
    """

    options: PerturbOptions = field(default_factory=PerturbOptions)
    object_poses: dict = field(default_factory=dict)
    moves_with: dict = field(default_factory=dict)
    segment_objects: tuple = ()
    segment_noise: tuple = ()

    def segment_object(self, k: int) -> str | None:
        return self.segment_objects[k] if k < len(self.segment_objects) else None

    def noise(self, k: int) -> Bounded | None:
        return self.segment_noise[k] if k < len(self.segment_noise) else None


def demo_rng(seed: int, index: int) -> np.random.Generator:
    """The generator of demo ``index`` in a run with ``seed``."""
    return np.random.default_rng([int(seed), int(index)])


@dataclass(frozen=True, eq=False)
class PerturbationBatch:
    """Raw perturbation samples of ``N`` demos.

    Attributes
    ----------
    seed : int
    index : (N,) int
        Demo indices (the generator of demo i is ``demo_rng(seed, index[i])``).
    object_names : tuple of str
        Names of the perturbed objects, in the order of ``objects``.
    objects : (N, n_obj, 6) array
        Per object ``[tx, ty, tz (m), rx, ry, rz (rad)]`` in the object's configured frame.
    goal_noise : (N, K, 6) array
        Per segment goal noise, same layout.
    task : (N, 6) array
        Whole-task rigid transform.
    start : (N, 6) array
        Start-pose perturbation.
    time_scale : (N,) array
        Duration factor.
    attempt : (N,) int array or None
        Which block of each demo's stream was drawn (None: all 0, the first draw).
    """

    seed: int
    index: np.ndarray
    object_names: tuple[str, ...]
    objects: np.ndarray
    goal_noise: np.ndarray
    task: np.ndarray
    start: np.ndarray
    time_scale: np.ndarray
    attempt: np.ndarray | None = None

    def take(self, idx) -> "PerturbationBatch":
        """The samples of demos ``idx`` (slice or index array)."""
        return PerturbationBatch(self.seed, self.index[idx], self.object_names, self.objects[idx],
                                 self.goal_noise[idx], self.task[idx], self.start[idx], self.time_scale[idx],
                                 None if self.attempt is None else self.attempt[idx])

    @property
    def n(self) -> int:
        return int(len(self.index))

    def record(self, i: int) -> dict:
        """JSON-able description of demo ``i``'s perturbation (m and degrees)."""
        def rigid(v):
            return {"trans_m": [round(float(x), 6) for x in v[:3]],
                    "rotvec_deg": [round(float(np.degrees(x)), 4) for x in v[3:]]}
        rec = {
            "seed": int(self.seed),
            "index": int(self.index[i]),
            "objects": {nm: rigid(self.objects[i, j]) for j, nm in enumerate(self.object_names)},
            "goal_noise": [rigid(v) for v in self.goal_noise[i]],
            "task": rigid(self.task[i]),
            "start": rigid(self.start[i]),
            "time_scale": float(self.time_scale[i]),
        }
        if self.attempt is not None and int(self.attempt[i]):
            rec["attempt"] = int(self.attempt[i])
        return rec


def sample_perturbations(spec: PerturbSpec, n_segments: int, n: int, seed: int,
                         start_index: int = 0, *, index=None, attempt=0) -> PerturbationBatch:
    """Draw the perturbations of demos ``start_index .. start_index + n - 1`` (or ``index``).

    Parameters
    ----------
    spec : PerturbSpec
    n_segments : int
        Number of segments ``K`` of the fitted model.
    n : int
    seed : int
    start_index : int
    index : (n,) int array, optional
        The demo indices to draw (instead of the range from ``start_index``).
    attempt : int or (n,) int array
        Redraw number per demo: attempt ``r`` is block ``r`` of the demo's own stream (the
        numbers after ``r`` full draws), so it depends only on ``(seed, index, r)``; attempt 0
        is the first draw.
    """
    p = spec.options
    names = tuple(sorted(p.objects))
    seg_noise = [spec.noise(k) for k in range(n_segments)]
    n_items = 2 + len(names) + n_segments
    idx = np.arange(start_index, start_index + n) if index is None else np.asarray(index, dtype=np.int64).reshape(-1)
    if len(idx) != n:
        raise ValueError(f"sample_perturbations: {len(idx)} indices for n = {n}")
    att = np.broadcast_to(np.asarray(attempt, dtype=np.int64), (n,))
    if np.any(att < 0):
        raise ValueError("sample_perturbations: attempt must be >= 0")
    # One small generator per demo is what makes demos independent of batching; each draws a
    # fixed block of uniforms (6 per rigid item, 1 for the time scale), mapped below all at once.
    # A redraw skips the blocks of the earlier attempts (drawing them is cheap and exact).
    width = n_items * 6 + 1
    u = np.empty((n, width))
    for i in range(n):
        u[i] = demo_rng(seed, idx[i]).random(width * (int(att[i]) + 1))[width * int(att[i]):]
    blocks = u[:, :-1].reshape(n, n_items, 6)
    task = rigid_from_uniform(blocks[:, 0], p.task)
    start = rigid_from_uniform(blocks[:, 1], p.start)
    objs = np.stack([rigid_from_uniform(blocks[:, 2 + j], p.objects[nm]) for j, nm in enumerate(names)], axis=1) \
        if names else np.zeros((n, 0, 6))
    noise = np.stack([rigid_from_uniform(blocks[:, 2 + len(names) + k], seg_noise[k]) for k in range(n_segments)], axis=1)
    scale = np.ones(n)
    if p.time_scale is not None and p.time_scale.sigma > 0:
        b = p.time_scale.bound if p.time_scale.bound is not None else min(2 * p.time_scale.sigma, 0.9)
        scale = 1.0 + truncnorm_from_uniform(u[:, -1], p.time_scale.sigma, b)
    return PerturbationBatch(seed=int(seed), index=idx.copy(), object_names=names,
                             objects=objs, goal_noise=noise, task=task, start=start, time_scale=scale,
                             attempt=None if not att.any() else att.copy())


def delta_transform(raw: np.ndarray, ref: np.ndarray, frame: str = "world") -> np.ndarray:
    """World-frame 4x4 transforms for raw rigid perturbations about a reference pose.

    Parameters
    ----------
    raw : (N, 6) array
        ``[t (3), rotvec (3)]``, m and rad.
    ref : (4, 4) or (N, 4, 4) array
        Pose of the perturbed thing (its origin is the centre of rotation).
    frame : {"world", "local"}
        Axes of ``raw``: world axes, or the axes of ``ref``.

    Returns
    -------
    (N, 4, 4) array ``D`` such that the new pose is ``D @ ref``.
    """
    raw = np.atleast_2d(raw)
    n = len(raw)
    ref = np.broadcast_to(ref, (n, 4, 4))
    rot = Rotation.from_rotvec(raw[:, 3:]).as_matrix()
    tr = raw[:, :3]
    if frame == "local":
        rr = ref[:, :3, :3]
        rot = rr @ rot @ np.transpose(rr, (0, 2, 1))
        tr = np.einsum("nij,nj->ni", rr, tr)
    c = ref[:, :3, 3]
    d = np.tile(np.eye(4), (n, 1, 1))
    d[:, :3, :3] = rot
    d[:, :3, 3] = c + tr - np.einsum("nij,nj->ni", rot, c)
    return d


def _pose_mats(pos: np.ndarray, quat_xyzw: np.ndarray) -> np.ndarray:
    m = np.tile(np.eye(4), pos.shape[:-1] + (1, 1))
    m[..., :3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    m[..., :3, 3] = pos
    return m


def _object_deltas(spec: PerturbSpec, pb: PerturbationBatch) -> dict[str, np.ndarray]:
    # World-frame delta of every perturbed object (about its own origin), and of the objects
    # that move with one.
    out = {}
    for nm in pb.object_names:
        b = spec.options.objects[nm]
        out[nm] = delta_transform(pb.objects[:, pb.object_names.index(nm)], spec.object_poses[nm], b.frame)
    for nm in spec.object_poses:
        other = spec.moves_with.get(nm)
        if other is not None and other in out:
            out[nm] = out[other]
    return out


def object_poses(spec: PerturbSpec, pb: PerturbationBatch) -> dict[str, np.ndarray]:
    """World poses of every object of the task in every demo: name -> (N, 4, 4)."""
    task = _task_delta(spec, pb)
    deltas = _object_deltas(spec, pb)
    eye = np.tile(np.eye(4), (pb.n, 1, 1))
    return {nm: task @ deltas.get(nm, eye) @ pose for nm, pose in spec.object_poses.items()}


def _task_delta(spec: PerturbSpec, pb: PerturbationBatch) -> np.ndarray:
    ref = np.eye(4)
    ref[:3, 3] = spec.options.task_origin
    return delta_transform(pb.task, ref, "world")


def goals_from_perturbations(model: SkillModel, spec: PerturbSpec, pb: PerturbationBatch) -> Goals:
    """Per-segment goals for a perturbation batch.

    The goal of segment k, expert pose ``G_k``, tied to object ``o`` (or to the world), becomes
    ``G'_k = D_task  N_k  D_o  G_k``: the object's move ``D_o``, then the segment's own noise
    ``N_k`` about the moved goal, then the whole-task transform. The similarity retargeting's
    rotation prior is the rotation of ``D_task D_o`` (the rigid move the segment shares with its
    object); noise does not rotate the path's shape.
    """
    n, k = pb.n, model.n_segments
    gp, gq = model.goal_poses()
    g = _pose_mats(gp, gq)  # (K, 4, 4)
    task = _task_delta(spec, pb)
    poses = np.empty((n, k, 4, 4))
    prior = np.empty((n, k, 3, 3))
    start_ref = np.full((n, k, 3), np.nan)
    ori_ref = np.full((n, k, 4), np.nan)
    starts = model.demo.pos[model.bounds[:-1]]
    starts_q = model.demo.quat_xyzw[model.bounds[:-1]]
    obj_delta = _object_deltas(spec, pb)
    for j in range(k):
        nm = spec.segment_object(j)
        gn = spec.noise(j)
        d = obj_delta.get(nm, np.tile(np.eye(4), (n, 1, 1)))
        moved = d @ g[j]
        if gn is not None:
            # Noise rotates about the moved goal; "local" axes are the goal object's (or the goal's own).
            ref = moved.copy()
            if gn.frame == "local" and nm:
                ref[:, :3, :3] = (d @ spec.object_poses[nm])[:, :3, :3]
            noise = delta_transform(pb.goal_noise[:, j], ref, gn.frame)
        else:
            noise = np.tile(np.eye(4), (n, 1, 1))
        poses[:, j] = task @ noise @ moved
        prior[:, j] = (task @ d)[:, :3, :3]
        # A goal whose frame did not move keeps the expert's path (see Goals.start_ref), one whose
        # frame did not turn keeps the expert's orientation chart (Goals.ori_ref).
        frame = task @ d
        still = np.all(np.abs(frame - np.eye(4)) < 1e-12, axis=(1, 2))
        start_ref[still, j] = starts[j]
        unturned = np.all(np.abs(frame[:, :3, :3] - np.eye(3)) < 1e-12, axis=(1, 2))
        ori_ref[unturned, j] = starts_q[j]
    sp, sq = model.demo.pos[0], model.demo.quat_xyzw[0]
    s0 = _pose_mats(sp, sq)
    sd = delta_transform(pb.start, s0, spec.options.start.frame if spec.options.start else "world")
    start = sd @ s0
    return Goals(
        pos=poses[..., :3, 3],
        quat_xyzw=Rotation.from_matrix(poses[..., :3, :3]).as_quat(),
        rot_prior=prior,
        start_pos=start[:, :3, 3],
        start_quat_xyzw=Rotation.from_matrix(start[:, :3, :3]).as_quat(),
        time_scale=pb.time_scale.copy(),
        start_ref=start_ref,
        ori_ref=ori_ref,
    )
