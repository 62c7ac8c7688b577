r"""RoboSplat-style baseline: retargeted keyframes joined by a sampling-based planner.

The baseline the paper compares against (after RoboSplat) keeps only the expert's *keyframes*,
the start pose and the pose at every segment boundary (gripper events coincide with segment
boundaries in our data), retargets them with the same perturbation samples as FTE (they are
exactly ``goals.start_pos / start_quat_xyzw`` and ``goals.pos[:, k] / quat_xyzw[:, k]``), and
connects consecutive keyframes with a motion planner:

1. **Plan.** OMPL's RRT-Connect in the end-effector pose space, an ``SE3StateSpace`` whose
   position bounds are the box around the expert's positions and the demo's keyframes, grown by
   ``bounds_margin_m``. The metric is :math:`|\Delta p| + w\,\theta`, with :math:`\theta` the
   rotation angle and :math:`w` = ``orientation_weight_m_per_rad`` (OMPL's SO(3) distance is
   half the rotation angle, so its subspace weight is :math:`2w`).
   By default, as in the paper, the planner ignores obstacles (every state is valid), so
   RRT-Connect connects almost straight and the simplifier turns it into a straight line, which
   is the point of the baseline. With ``PlannerOptions.obstacles`` a state is valid iff the
   obstacle density at the end effector, :math:`\rho = S^{1/p}` of the field of
   ``avoid`` (:mod:`fte.scene.obstacles`) with demo ``n``'s object poses and the segment's
   obstacle layers ``avoid.active[k]``, is below ``avoid.options.rho_th``; motions are checked
   in one batched numba call per motion, every ``check_resolution_m`` along it.
2. **Simplify.** ``SimpleSetup.simplifySolution``: OMPL's ``PathSimplifier`` (vertex
   reduction, partial shortcutting, B-spline smoothing, repair), to convergence by default.
3. **Time-parameterise.** The simplified path is resampled onto the expert segment's sample
   times: its arc length (in the metric above) follows the minimum-jerk profile
   :math:`s(\tau) = 10\tau^3 - 15\tau^4 + 6\tau^5`, :math:`\tau = t / T_k`, over the expert
   segment's duration :math:`T_k`; positions are interpolated linearly and orientations by
   slerp between the planner's states. The timestamps are FTE's (``goals.time_scale``
   stretches each demo the same way), the gripper follows the expert's by phase, so a
   planner batch and an FTE batch for the same goals compare sample by sample.

Queries are independent: every (demo, segment) query reseeds OMPL's seed generator from
(``options.seed``, demo index, segment) and creates the objects that own random generators
(planner, its nearest-neighbour structure and sampler, the simplifier) afresh, so a demo's
path does not depend on the other demos or the batching. A sampling planner is sequential
C++ behind a Python API, so there is one Python loop over demos and segments; each query
costs well under a millisecond of overhead (the state space is reused per demo, the
``SimpleSetup`` cleared between queries).
"""

from __future__ import annotations

import functools
import math
import time

import numba as nb
import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..motion.skill import Goals, SkillModel, SynthBatch, collision_extras
from ..options import options
from ..rotations import fix_quat_signs_batch
from ..scene.density import field_density_value_at

__all__ = ["PlannerOptions", "synthesize_planner", "min_jerk"]


@options
class PlannerOptions:
    """Settings of the keyframe + sampling-planner baseline.

    Attributes
    ----------
    time_budget_s : float
        Planning time per query (one segment of one demo), s. A query without an exact
        solution by then falls back to the straight interpolation (counted in
        ``extras["plan_failures"]``).
    range_m : float
        RRT-Connect's extension step, in the state-space metric (m, rotation weighted by
        ``orientation_weight_m_per_rad``).
    check_resolution_m : float
        Spacing of the obstacle checks along a motion, m (also OMPL's state validity checking
        resolution, as a fraction of the space's extent).
    simplify : bool
        Simplify the planner's path (``SimpleSetup.simplifySolution``).
    simplify_time_s : float
        Time limit of the simplification, s; 0 runs it to convergence (``simplifyMax``), which
        keeps the output independent of the machine's speed.
    orientation_weight_m_per_rad : float
        Metres of path per radian of rotation, in the planner's metric and the arc length the
        time scaling follows.
    bounds_margin_m : float
        The position bounds of the state space: the box around the expert's positions and the
        demo's keyframes, grown by this much, m.
    seed : int or None
        Seed of OMPL's random generators (per query, derived from ``(seed, demo index, segment)``);
        None: the run's seed (0 when called directly).
    obstacles : bool
        Plan against the obstacle field of ``avoid`` (default False: as in the paper, the
        planner ignores obstacles). Segments whose coupling is off in ``avoid.enabled``
        (contact segments) are planned without obstacles, as FTE does.
    endpoint_free_m : float
        With ``obstacles``: positions within this distance of the query's start or goal
        keyframe count as valid whatever the density (keyframes of contact phases touch
        objects; the analogue of FTE's ``goal_fade_m``), m.
    rho_margin : float
        With ``obstacles``: a state is valid iff ``rho < (1 - rho_margin) * rho_th``. The
        default 0 is the collision threshold itself; shortcutting pulls paths tight against
        obstacles, so between the checks a path can graze the threshold by a few percent.
    """

    time_budget_s: float = 0.05
    range_m: float = 0.1
    check_resolution_m: float = 0.005
    simplify: bool = True
    simplify_time_s: float = 0.0
    orientation_weight_m_per_rad: float = 0.1
    bounds_margin_m: float = 0.15
    seed: int | None = None
    obstacles: bool = False
    endpoint_free_m: float = 0.03
    rho_margin: float = 0.0

    def __post_init__(self):
        ok = (self.time_budget_s > 0 and self.range_m > 0 and self.check_resolution_m > 0
              and self.simplify_time_s >= 0 and self.orientation_weight_m_per_rad >= 0
              and self.bounds_margin_m > 0 and self.endpoint_free_m >= 0
              and 0 <= self.rho_margin < 1)
        if not ok:
            raise FteError(f"PlannerOptions: invalid values {self}")


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk time scaling ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` of ``tau`` in [0, 1]."""
    tau = np.clip(np.asarray(tau, dtype=np.float64), 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def _ompl():
    try:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise FteError("the planner baseline needs OMPL's Python bindings: pip install 'follow-the-expert[planner]'") from e
    return ob, og, ou


# ----------------------------------------------------------------------------------------------
# Obstacle checks
# ----------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _motion_blocked(params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f, poses, active, n,
                    ax, ay, az, bx, by, bz, steps, s_th, ends, free2, body):
    """True if a point ``a + (j / steps)(b - a)``, ``j = 1..steps``, has power sum ``S >= s_th``.

    Points within ``sqrt(free2)`` of a row of ``ends`` are exempt; each point is the centre plus
    the offsets ``body`` (B, 3). The end ``b`` is checked first (an extension toward a new
    sample is likeliest to fail there), then the rest from ``a`` on.
    """
    for jj in range(steps):
        j = steps if jj == 0 else jj
        f = j / steps
        cx = ax + f * (bx - ax)
        cy = ay + f * (by - ay)
        cz = az + f * (bz - az)
        exempt = False
        for e in range(ends.shape[0]):
            dx = cx - ends[e, 0]
            dy = cy - ends[e, 1]
            dz = cz - ends[e, 2]
            if dx * dx + dy * dy + dz * dz <= free2:
                exempt = True
                break
        if exempt:
            continue
        for q in range(body.shape[0]):
            s = field_density_value_at(params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f,
                                       poses, active, n, cx + body[q, 0], cy + body[q, 1], cz + body[q, 2])
            if s >= s_th:
                return True
    return False


class _ObstacleCheck:
    """Validity of end-effector positions against the density field, for the current query.

    ``rho = S**(1/p) < rho_th`` is tested as ``S < rho_th**p`` (``rho_th`` less the margin).
    With a collision radius (a raw field) the 15 body points of the collision metric are
    tested, as the metric does.
    """

    def __init__(self, avoid, options: PlannerOptions):
        from ..motion.avoid import BODY_DIRECTIONS

        self.kargs = avoid.field.kernel_args()
        self.poses = np.ascontiguousarray(avoid.pose_array())
        self.active_k = np.ascontiguousarray(avoid.active, dtype=np.bool_)
        self.s_th = ((1.0 - options.rho_margin) * float(avoid.options.rho_th)) ** float(avoid.power)
        r = float(avoid.collision_radius_m)
        self.body = np.ascontiguousarray(BODY_DIRECTIONS * r if r > 0 else BODY_DIRECTIONS[:1] * 0.0)
        self.res = float(options.check_resolution_m)
        self.free2 = float(options.endpoint_free_m) ** 2
        self.on = False
        self.n = 0
        self.active = self.active_k[0]
        self.ends = np.zeros((2, 3))
        self.blocked(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # compile now, not inside the first query's budget

    def set_query(self, n: int, k: int, on: bool, p0: np.ndarray, p1: np.ndarray) -> None:
        self.on, self.n, self.active = bool(on), int(n), self.active_k[k]
        self.ends = np.ascontiguousarray(np.stack([p0, p1]), dtype=np.float64)

    def blocked(self, ax, ay, az, bx, by, bz) -> bool:
        """Whether the straight move a -> b (a excluded) meets the obstacles."""
        d = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2)
        steps = max(1, math.ceil(d / self.res))
        return _motion_blocked(*self.kargs, self.poses, self.active, self.n, ax, ay, az, bx, by, bz, steps,
                               self.s_th, self.ends, self.free2, self.body)

    def state_valid(self, s) -> bool:
        if not self.on:
            return True
        x, y, z = s.getX(), s.getY(), s.getZ()
        return not self.blocked(x, y, z, x, y, z)

    def motion_valid(self, s1, s2) -> bool:
        # Validity depends on the position only, which SE(3) interpolation moves linearly; s1 is
        # valid by OMPL's contract, s2 is checked.
        if not self.on:
            return True
        return not self.blocked(s1.getX(), s1.getY(), s1.getZ(), s2.getX(), s2.getY(), s2.getZ())


@functools.cache
def _motion_validator_class(ob):
    class _BatchedMotionValidator(ob.MotionValidator):
        """One batched density check per motion (OMPL would call the state checker per point)."""

        def __init__(self, si, check):
            super().__init__(si)
            self._check = check

        def checkMotion(self, s1, s2, *rest):  # noqa: N802 (OMPL's name)
            # RRT-Connect and the simplifier use the two-state form only.
            return self._check.motion_valid(s1, s2)

    return _BatchedMotionValidator


# ----------------------------------------------------------------------------------------------
# One demo
# ----------------------------------------------------------------------------------------------


def _query_seed(seed: int, index: int, k: int) -> int:
    # OMPL takes a nonzero 32-bit seed.
    s = int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, int(index), int(k), 0x504C4E]).generate_state(1)[0])
    return s % 0xFFFFFFFE + 1


def _set_state(st, p, q) -> None:
    st.setXYZ(float(p[0]), float(p[1]), float(p[2]))
    r = st.rotation()
    r.x, r.y, r.z, r.w = float(q[0]), float(q[1]), float(q[2]), float(q[3])


def _path_arrays(path) -> tuple[np.ndarray, np.ndarray]:
    sts = path.getStates()
    p = np.empty((len(sts), 3))
    q = np.empty((len(sts), 4))
    for i, s in enumerate(sts):
        r = s.rotation()
        p[i] = (s.getX(), s.getY(), s.getZ())
        q[i] = (r.x, r.y, r.z, r.w)
    return p, q


def _plan_demo(ob, og, ou, kp: np.ndarray, kq: np.ndarray, lo: np.ndarray, hi: np.ndarray, index: int, n: int,
               o: PlannerOptions, check: _ObstacleCheck | None, enabled: np.ndarray | None):
    """Plan the K segments of one demo; returns the paths [(P (M,3), Q (M,4))] and the failures."""
    space = ob.SE3StateSpace()
    b = ob.RealVectorBounds(3)
    b.low = [float(x) for x in lo]
    b.high = [float(x) for x in hi]
    space.setBounds(b)
    space.setSubspaceWeight(1, 2.0 * o.orientation_weight_m_per_rad)  # OMPL's SO(3) distance is theta / 2
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()
    mv = None
    if check is None:
        ss.setStateValidityChecker(ob.AllValidStateValidityChecker(si))
    else:
        ss.setStateValidityChecker(check.state_valid)
        mv = _motion_validator_class(ob)(si, check)
        si.setMotionValidator(mv)
    si.setStateValidityCheckingResolution(min(0.5, o.check_resolution_m / space.getMaximumExtent()))
    si.setup()
    start, goal = space.allocState(), space.allocState()
    paths, failures = [], 0
    try:
        for k in range(kp.shape[0] - 1):
            p0, p1, q0, q1 = kp[k], kp[k + 1], kq[k], kq[k + 1]
            straight = (np.stack([p0, p1]), np.stack([q0, q1]))
            if check is not None:
                check.set_query(n, k, True if enabled is None else bool(enabled[k]), p0, p1)
            _set_state(start, p0, q0)
            _set_state(goal, p1, q1)
            if space.distance(start, goal) < 1e-12:
                paths.append(straight)
                continue
            # Everything that owns a random generator is created after reseeding: the planner
            # (its sampler and nearest-neighbour structure) and the simplifier (made by setup()).
            # (OMPL would warn that reseeding after the first draw is not deterministic; it is,
            # for the generators created afterwards, and its console is silenced here.)
            ou.RNG.setSeed(_query_seed(0 if o.seed is None else o.seed, index, k))
            planner = og.RRTConnect(si)
            planner.setRange(o.range_m)
            ss.setPlanner(planner)
            ss.clear()
            ss.setStartAndGoalStates(start, goal)
            ss.solve(o.time_budget_s)
            if not ss.haveExactSolutionPath():
                failures += 1
                paths.append(straight)
                continue
            if o.simplify:
                ss.simplifySolution(o.simplify_time_s)
            pp, pq = _path_arrays(ss.getSolutionPath())
            if len(pp) < 2:
                paths.append(straight)
                continue
            # The path starts and ends at the keyframes (copied in double precision); pin them anyway.
            pp[0], pp[-1], pq[0], pq[-1] = p0, p1, q0, q1
            paths.append((pp, pq))
    finally:
        # Drop the references (the motion validator holds a Python object inside C++).
        ss.clear()
        del mv, ss, si, space
    return paths, failures


# ----------------------------------------------------------------------------------------------
# Time parameterisation
# ----------------------------------------------------------------------------------------------


def _resample_batch(paths: list, phases: list[np.ndarray], w_rot: float) -> tuple[np.ndarray, np.ndarray]:
    """All demos' paths sampled at the arc-length fractions of their segments, in one pass.

    Parameters
    ----------
    paths : list over demos of lists over segments of (P (M, 3), Q (M, 4)), M >= 2
    phases : list over segments of (T_k,) arc-length fractions in [0, 1]
    w_rot : float
        Arc length per edge is ``|dp| + w_rot * angle``; positions are linear and orientations
        slerp within an edge.

    Returns
    -------
    pos (N, T, 3), quat_xyzw (N, T, 4), T = sum of T_k.
    """
    n, k_n = len(paths), len(phases)
    flat = [pk for pi in paths for pk in pi]  # path j = i * K + k
    m = np.array([len(p) for p, _ in flat])
    ap = np.concatenate([p for p, _ in flat])
    aq = np.concatenate([q for _, q in flat])
    first = np.concatenate([[0], np.cumsum(m)[:-1]])  # first state of each path
    last = first + m - 1
    path_of_state = np.repeat(np.arange(len(flat)), m)
    src = np.flatnonzero(np.arange(len(ap)) != last[path_of_state])  # edge e joins states src, src + 1
    path_of_edge = path_of_state[src]
    r = Rotation.from_quat(aq)
    rel = (r[src].inv() * r[src + 1]).as_rotvec()  # the short way round
    ang = np.linalg.norm(rel, axis=1)
    d = np.linalg.norm(ap[src + 1] - ap[src], axis=1) + w_rot * ang
    if w_rot == 0.0:
        d = np.where(d > 0, d, ang)  # pure rotations still need a parameter
    e0 = first - np.arange(len(flat))  # first edge of each path (each path has m - 1 edges)
    # Arc length at each edge's start, within its path (per path, so that a demo's samples do not
    # depend on the other demos' paths, not even by rounding).
    start_len = np.empty_like(d)
    total = np.empty(len(flat))
    for j in range(len(flat)):
        c = np.cumsum(d[e0[j]:e0[j] + m[j] - 1])
        start_len[e0[j]] = 0.0
        start_len[e0[j] + 1:e0[j] + m[j] - 1] = c[:-1]
        total[j] = c[-1]
    frac = np.divide(start_len, total[path_of_edge], out=np.zeros_like(start_len), where=total[path_of_edge] > 0)
    # Samples: demo-major, then segment, then phase.
    s_one = np.concatenate(phases)
    seg_one = np.repeat(np.arange(k_n), [len(p) for p in phases])
    s = np.tile(s_one, n)
    path_of_sample = (np.arange(n)[:, None] * k_n + seg_one[None]).ravel()
    # Edge of each sample: the last edge of its path starting at or before it (keys 2 j + fraction).
    e = np.searchsorted(2.0 * path_of_edge + frac, 2.0 * path_of_sample + s, side="right") - 1
    e = np.clip(e, e0[path_of_sample], e0[path_of_sample] + m[path_of_sample] - 2)
    sig = s * total[path_of_sample] - start_len[e]
    u = np.clip(np.divide(sig, d[e], out=np.zeros_like(sig), where=d[e] > 0), 0.0, 1.0)
    a = src[e]
    pos = ap[a] + u[:, None] * (ap[a + 1] - ap[a])
    quat = (r[a] * Rotation.from_rotvec(u[:, None] * rel[e])).as_quat()
    # Keyframes exactly (a degenerate path sits at its end).
    at_end = (s >= 1.0) | (total[path_of_sample] <= 0)
    pos[at_end], quat[at_end] = ap[last[path_of_sample[at_end]]], aq[last[path_of_sample[at_end]]]
    at_start = (s <= 0.0) & ~at_end
    pos[at_start], quat[at_start] = ap[first[path_of_sample[at_start]]], aq[first[path_of_sample[at_start]]]
    t_n = len(s_one)
    return pos.reshape(n, t_n, 3), quat.reshape(n, t_n, 4)


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def synthesize_planner(
    model: SkillModel,
    goals: Goals | np.ndarray,
    *,
    avoid=None,
    options: PlannerOptions = PlannerOptions(),
    indices: np.ndarray | None = None,
    progress=None,
    measure: bool = True,
) -> SynthBatch:
    """Keyframes retargeted to ``goals``, joined by RRT-Connect paths, timed like the expert.

    Parameters
    ----------
    model : SkillModel
        The fitted expert (its segments give the keyframes, durations, sample times, gripper).
    goals : Goals, or arrays as accepted by :meth:`SkillModel.rollout`
        Start pose (default the expert's) and per-segment goal poses of ``N`` demos; the
        keyframes of demo ``n`` are the start pose and ``goals.pos[n, k]`` /
        ``goals.quat_xyzw[n, k]``. ``goals.time_scale`` stretches the timestamps as in FTE;
        ``goals.rot_prior`` is not used (a keyframe has no shape to rotate).
    avoid : fte.motion.avoid.AvoidContext, optional
        The scene's obstacle field: with it every demo gets FTE's collision metric in
        ``extras`` (``rho (N, T)``, ``rho_max``, ``clearance``, ``collided``), and with
        ``options.obstacles`` the planner plans against it.
    options : PlannerOptions
    indices : (N,) int array, optional
        Global demo indices (e.g. ``PerturbationBatch.index``) that seed each demo's queries;
        default ``0..N-1``. A demo's output depends only on its own inputs and index.
    progress : callable, optional
        Called as ``progress(done, total)`` after each demo.

    Returns
    -------
    SynthBatch
        Same ``T``, ``bounds`` and timestamps as ``model.rollout(goals)``; ``extras`` holds
        ``plan_time_s (N,)`` (wall time of the demo's planning and simplification, s) and
        ``plan_failures (N,)`` (segments with no exact solution within the budget, which fall
        back to the straight interpolation), plus the collision metric when ``avoid`` is given.

    Notes
    -----
    Deterministic: the same inputs and ``options.seed`` give identical outputs, except that a
    query whose outcome hinges on the time budget (solved just before it runs out) can go
    either way on a slower or busier machine; its fallback is deterministic.
    """
    ob, og, ou = _ompl()
    goals = model._as_goals(goals)
    n, k_n = goals.pos.shape[:2]
    if k_n != model.n_segments:
        raise FteError(f"synthesize_planner: goals are for {k_n} segments but the model has {model.n_segments}")
    if options.obstacles and avoid is None:
        raise FteError("synthesize_planner: options.obstacles needs an AvoidContext (avoid=...)")
    idx = np.arange(n) if indices is None else np.asarray(indices, dtype=np.int64)
    if idx.shape != (n,):
        raise FteError(f"synthesize_planner: indices must have shape ({n},), got {idx.shape}")
    demo = model.demo
    y0 = demo.pos[0] if goals.start_pos is None else goals.start_pos
    y0 = np.broadcast_to(np.asarray(y0, dtype=np.float64), (n, 3))
    q0 = demo.quat_xyzw[0] if goals.start_quat_xyzw is None else goals.start_quat_xyzw
    q0 = np.broadcast_to(np.asarray(q0, dtype=np.float64), (n, 4))
    kp = np.concatenate([y0[:, None], np.asarray(goals.pos, dtype=np.float64)], axis=1)  # (N, K+1, 3)
    kq = np.concatenate([q0[:, None], np.asarray(goals.quat_xyzw, dtype=np.float64)], axis=1)
    kq = kq / np.linalg.norm(kq, axis=-1, keepdims=True)
    if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(kq))):
        raise FteError("synthesize_planner: goals must be finite")
    scale = np.ones(n) if goals.time_scale is None else np.asarray(goals.time_scale, dtype=np.float64)

    # Timestamps and gripper exactly as SkillModel.rollout makes them.
    t_parts, grip_parts, phases = [], [], []
    t_offset = np.zeros(n)
    for j, m in enumerate(model.models):
        first = 0 if j == 0 else 1  # boundaries are shared: drop the repeated start sample
        t_parts.append(t_offset[:, None] + scale[:, None] * m.t[None, first:])
        t_offset = t_offset + scale * m.tau
        grip_parts.append(np.broadcast_to(m.gripper[first:], (n, len(m.t) - first)))
        phases.append(min_jerk(m.t[first:] / m.tau))
    t = demo.t[0] + np.concatenate(t_parts, axis=1)

    check = _ObstacleCheck(avoid, options) if options.obstacles else None
    enabled = None if avoid is None else np.asarray(avoid.enabled, dtype=bool)
    e_lo, e_hi = demo.pos.min(axis=0), demo.pos.max(axis=0)
    all_paths = []
    plan_time = np.zeros(n)
    failures = np.zeros(n, dtype=np.int64)
    # A sampling planner is sequential: one query per demo and segment. OMPL's console is
    # silenced meanwhile (it reports every timeout; the failures are counted in extras).
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        for i in range(n):
            lo = np.minimum(e_lo, kp[i].min(axis=0)) - options.bounds_margin_m
            hi = np.maximum(e_hi, kp[i].max(axis=0)) + options.bounds_margin_m
            t0 = time.perf_counter()
            paths, failures[i] = _plan_demo(ob, og, ou, kp[i], kq[i], lo, hi, int(idx[i]), i, options, check,
                                            enabled)
            plan_time[i] = time.perf_counter() - t0
            all_paths.append(paths)
            if progress is not None:
                progress(i + 1, n)
    finally:
        ou.setLogLevel(level)
    pos, quat = _resample_batch(all_paths, phases, float(options.orientation_weight_m_per_rad))
    bounds = model.bounds - model.bounds[0]
    extras = {"plan_time_s": plan_time, "plan_failures": failures}
    if avoid is not None and measure:  # measure=False: the caller measures (timing excludes it)
        extras.update(collision_extras(pos, bounds, avoid))
    return SynthBatch(t=t, pos=pos, quat_xyzw=fix_quat_signs_batch(quat),
                      gripper=np.ascontiguousarray(np.concatenate(grip_parts, axis=1)),
                      bounds=bounds, goals=goals, extras=extras)
