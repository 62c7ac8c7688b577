"""Whether a closed-loop episode did its task, and the paper's metrics of it.

The task's ``success:`` predicates (:func:`fte.metrics.task.predicate_results`) are evaluated on
the simulated object poses of the episode. A predicate that names a segment has no segment to
look at in a closed-loop episode (a policy has no segment boundaries, and need not keep the
demo's timing), so its window is widened, never narrowed:

- ``when: any`` or ``end`` in a segment: at some sample of the episode (the box was ``moved``
  6 cm at some point, not necessarily at the end of the push);
- ``when: all`` in a segment: over some run of consecutive samples as long as that segment of
  the instance's synthesized demo (the sponge stayed over the spill for as long as the wipe);
- predicates on the whole demo are unchanged.

So a path that passes the synthesis pipeline's check passes this one. Validity
(:func:`fte.metrics.task.physical_validity`) uses the simulated poses (no grasp-width check: the
twin's fingers cannot close on what they do not hold). Writing error, and the end effector's
and the arm's collisions with the scene's density field, use the instance's segment boundaries
(which layers are obstacles in which segment) at the same sample indices, clipped to the
episode.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..metrics.task import physical_validity, predicate_results, task_success
from ..motion.attach import ObjectMotion

__all__ = ["EpisodeOutcome", "closed_loop_predicates", "episode_outcome", "clip_bounds"]


@dataclass(frozen=True)
class EpisodeOutcome:
    """Success of one episode so far: ``success``, ``predicates`` label -> bool, ``valid``,
    ``invalid_reasons``, ``writing_error`` (or None)."""

    success: bool
    predicates: dict
    valid: bool
    invalid_reasons: tuple
    writing_error: float | None


def clip_bounds(bounds: np.ndarray, t_n: int) -> np.ndarray:
    """A reference's segment boundaries clipped to an episode of ``t_n`` samples (the last one
    at its end)."""
    b = np.minimum(np.asarray(bounds, dtype=np.int64), t_n - 1)
    b[-1] = t_n - 1
    return b


def closed_loop_predicates(preds, poses: dict, shapes: dict, ref_bounds: np.ndarray, labels: tuple,
                           writing_error=None) -> dict:
    """Each predicate over one episode (see the module docstring): label -> (1,) bool.

    Parameters
    ----------
    preds : sequence of SuccessPredicate
    poses : dict name -> (1, T, 4, 4)
    shapes : dict name -> ObjectShape
    ref_bounds : (K + 1,) int
        The instance's synthesized demo's segment boundaries (their lengths set ``all`` runs).
    labels : tuple of str
        Segment labels.
    writing_error : (1,) float, optional
    """
    t_n = next(iter(poses.values())).shape[1]
    whole = np.array([0, t_n - 1])
    out = {}
    for p in preds:
        if p.segment is None or p.kind == "writing_error":
            out.update(predicate_results([p], poses, shapes, whole, labels, writing_error=writing_error))
            continue
        if p.when in ("any", "end"):
            r = predicate_results([replace(p, segment=None, when="any", name=p.label)], poses, shapes, whole, labels)
            out[p.label] = r[p.label]
            continue
        # all: some run of consecutive samples as long as the reference's segment
        k = labels.index(p.segment) if isinstance(p.segment, str) and not p.segment.lstrip("-").isdigit() \
            else int(p.segment)
        length = int(ref_bounds[k + 1] - ref_bounds[k]) + 1
        if t_n < length:
            out[p.label] = np.zeros(1, bool)
            continue
        starts = np.arange(t_n - length + 1)
        win = starts[:, None] + np.arange(length)[None]
        wp = {nm: v[0][win] for nm, v in poses.items()}  # (S, L, 4, 4): each window a "demo"
        r = predicate_results([replace(p, segment=None, name=p.label)], wp, shapes, np.array([0, length - 1]), labels)
        out[p.label] = np.array([bool(r[p.label].any())])
    return out


def episode_outcome(plan, model, poses: dict, pos: np.ndarray, ref_bounds: np.ndarray, *,
                    validity: bool = True) -> EpisodeOutcome:
    """Success, validity and writing error of one episode.

    Parameters
    ----------
    plan : TaskPlan
    model : SkillModel
    poses : dict name -> (T, 4, 4)
        Every task object's pose at every sample (simulated; objects without a body keep theirs).
    pos : (T, 3) m
        The tool's path (task frame).
    ref_bounds : (K + 1,) int
        The instance's synthesized demo's segment boundaries.
    validity : bool
        Check physical validity (False: reported valid; the environment checks it at the
        episode's end only, where it is decided).
    """
    from ..outcomes import _writing

    P = {nm: np.asarray(v, dtype=np.float64)[None] for nm, v in poses.items()}
    t_n = len(pos)
    bounds = clip_bounds(ref_bounds, t_n)
    err = None
    if plan.writing is not None:
        err, _ = _writing(plan, model, np.asarray(pos, dtype=np.float64)[None], P, bounds)
    labels = tuple(s.label for s in model.segments)
    preds = closed_loop_predicates(plan.success, P, plan.shapes, ref_bounds, labels, writing_error=err)
    ok = bool(task_success(preds, 1)[0])
    if not validity:
        return EpisodeOutcome(success=ok, predicates={k: bool(v[0]) for k, v in preds.items()}, valid=True,
                              invalid_reasons=(), writing_error=None if err is None else float(err[0]))
    motion = ObjectMotion(poses=P, carried={}, grasp_index={}, grasp_width_m={}, open_before_grasp={}, pushed={})
    valid, reasons = physical_validity(motion, plan.shapes, plan.manipulated, open_m=plan.gripper_open_m,
                                       closed_m=plan.gripper_closed_m, options=plan.task_check.validity)
    return EpisodeOutcome(success=ok, predicates={k: bool(v[0]) for k, v in preds.items()}, valid=bool(valid[0]),
                          invalid_reasons=tuple(k for k, v in reasons.items() if v[0]),
                          writing_error=None if err is None else float(err[0]))
