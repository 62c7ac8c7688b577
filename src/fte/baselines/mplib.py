r"""MPLib-style baseline: retargeted keyframes joined by a joint-space planner, as the paper ran it.

The paper's MPLib baseline plans the arm in its *joint space*: every keyframe (the start pose and
the goal of every segment, retargeted with the same perturbation samples as FTE, exactly the
keyframes of :mod:`fte.baselines.planner`) is solved to a joint configuration, consecutive
configurations are connected by RRT-Connect with collision checking, the path is simplified and
time-parameterised. MPLib 0.2.1 itself cannot share fte's environment (it pins ``numpy<2`` and
crashes under numpy 2, which the LeRobot export needs, and by default writes a generated SRDF next
to the URDF), so the same planner is built here from the pieces MPLib is made of, with MPLib's
defaults (``Planner.plan_qpos`` of MPLib 0.2.1); ``benchmarks/bench_mplib.py`` runs MPLib itself
in its own virtual environment on the same problems and compares.

1. **Keyframes to joints.** The start pose from the run's start configuration (the expert's first
   ``arm_q``, else IK of its first pose) and each segment goal from the previous keyframe's
   solution, by the robot's batched IK (:func:`fte.robot.solve_ik`, its tolerances, restarts and
   joint limits). A keyframe IK cannot solve is a planning failure.
2. **Plan.** OMPL's RRT-Connect in the arm's joint space (a ``RealVectorStateSpace`` bounded by the
   URDF's joint limits; MPLib's ``rrt_range`` 0.1 rad and ``planning_time`` 1 s). A state is
   valid iff no robot collision geometry (the URDF's collision meshes, pinocchio +
   coal, the gripper joint at the segment's gripper value) intersects an active obstacle, and no
   enabled pair of robot links intersects (self-collision pairs chosen as MPLib's SRDF generator
   does, in memory: adjacent links, pairs colliding at the zero configuration, and pairs that
   always or never collide over random configurations are disabled). Motions are checked every
   ``check_resolution_rad`` (max-norm in joint space). A query whose start or goal configuration
   collides, or without an exact solution in time, is a planning failure.
3. **Obstacles.** The physics twin's collision shapes (:class:`fte.sim.TwinScene`): every body
   (boxes, cylinders, bowls as the twin's convex pieces, ellipsoids) at demo ``n``'s object pose,
   the plant capture's occupied boxes, and the table top as a half-space. Per segment, the
   obstacles are the twin bodies the caller marks active (the same per-segment exclusions as
   FTE's collision metric: a segment's own object, the previous segment's, manipulated objects
   while the gripper is closed); the table is checked against every link except those the tool
   touches the table with (``table_free_links``, default the wrist/jaw and finger links).
4. **Simplify.** ``SimpleSetup.simplifySolution`` (OMPL's ``PathSimplifier`` to convergence), as
   MPLib's ``simplify=True``.
5. **Time-parameterise.** ``time_law="toppra"`` (default): MPLib's ``TOPP``: TOPP-RA (the
   ``toppra`` package) with joint velocity and acceleration limits (MPLib's defaults, 1 rad/s and
   1 rad/s^2) on a cubic spline through the path's states, parameterised uniformly in
   ``[0, 1]``, with the constant-acceleration parametrizer. The path is first densified
   (linear, at most ``spline_step_rad`` between states) so that the spline stays on the checked
   polyline to within a small fraction of that step. fte's batches share one time axis, so the
   time-optimal trajectory (duration ``D``) is then sampled at the expert segment's sample times
   stretched onto it (``q(u D)``, ``u = t / T_k``): its shape and its rest-to-rest profile are
   TOPP-RA's, its duration the expert's (``goals.time_scale`` stretches every demo as in FTE).
   ``time_law="min_jerk"`` (also the fallback when ``toppra`` is missing): the joint-space arc
   length follows ``10 u^3 - 15 u^4 + 6 u^5`` along the polyline.

Joint paths are returned as planned in ``extras["arm_q"]`` (N, T, n + G): the arm joints, then
the gripper joints from the gripper value (the layout of :mod:`fte.joint_space`, whose robot
stage uses these joints instead of solving IK); the end-effector path is their forward
kinematics. Every (demo, segment) query reseeds OMPL from (``options.seed``, demo index,
segment), so a demo does not depend on the batching.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass
from typing import Annotated, Literal

import numba as nb
import numpy as np
from pydantic import Field

from ..errors import FteError
from ..motion.skill import Goals, SkillModel, SynthBatch, collision_extras
from ..options import options
from ..robot.kinematics import _chain_args, fk_all
from ..rotations import fix_quat_signs_batch
from .planner import _ompl, _query_seed, min_jerk

__all__ = ["MplibOptions", "JointWorld", "build_joint_world", "synthesize_mplib",
           "keyframe_indices"]

#: Why a segment has no planned path (``extras["plan_failure"]`` codes; 0: planned).
FAIL_IK, FAIL_START, FAIL_GOAL, FAIL_TIME = 1, 2, 3, 4
FAILURES = {FAIL_IK: "keyframe out of IK's reach", FAIL_START: "start configuration in collision",
            FAIL_GOAL: "goal configuration in collision", FAIL_TIME: "no exact solution in time"}

#: Names of the obstacle groups that are not twin bodies.
PLANT = "__static_boxes__"
TABLE = "__table__"
HELD_TABLE = "__table_for_held_objects__"


@options
class MplibOptions:
    """Settings of the joint-space keyframe planner (MPLib's ``plan_qpos`` defaults).

    Attributes
    ----------
    planning_time_s : float
        RRT-Connect's time limit per query (one segment of one demo), s (MPLib: ``planning_time=1``).
    rrt_range_rad : float
        RRT-Connect's extension step in joint space, rad (MPLib: ``rrt_range=0.1``).
    simplify : bool
        Simplify the path (MPLib: ``simplify=True``).
    check_resolution_rad : float
        Largest joint step between collision checks along a motion, rad (max-norm). MPLib keeps
        OMPL's default, 1 % of the space's extent (0.116 rad for the Spot Arm, up to about 8 cm
        at the jaw); finer here so that the paths are collision-free between checks.
    time_law : "toppra" or "min_jerk"
        TOPP-RA (as MPLib) stretched onto the expert's segment durations, or minimum-jerk in
        joint arc length (see the module docstring).
    joint_vel_limit_rad_s, joint_acc_limit_rad_s2 : float
        TOPP-RA's limits for every joint (MPLib's defaults when none are given: 1 and 1). Only
        the shape of the profile depends on them (the duration is the expert's).
    spline_step_rad : float
        Densification of the path before the spline (max-norm), rad.
    self_collision : bool
        Check the robot against itself (pairs as MPLib's SRDF generator chooses them).
    self_collision_samples : int
        Random configurations that decide the "always" / "never" colliding pairs (MPLib: 100000;
        computed once per robot, in memory, never written to a file).
    table_free_links : tuple of str
        Links not checked against the table top (the tool touches the table with them in the
        examples' contact phases).
    held_table_tol_m : float
        A held object may dip this far into the table top (it slides on it in the sweep), m: the
        task check's support tolerance.
    seed : int or None
        OMPL's seed (per query, derived from ``(seed, demo index, segment)``); None: the run's.
    """

    planning_time_s: Annotated[float, Field(gt=0)] = 1.0
    rrt_range_rad: Annotated[float, Field(gt=0)] = 0.1
    simplify: bool = True
    check_resolution_rad: Annotated[float, Field(gt=0, le=0.5)] = 0.02
    time_law: Literal["toppra", "min_jerk"] = "toppra"
    joint_vel_limit_rad_s: Annotated[float, Field(gt=0)] = 1.0
    joint_acc_limit_rad_s2: Annotated[float, Field(gt=0)] = 1.0
    spline_step_rad: Annotated[float, Field(gt=0, le=0.5)] = 0.02
    self_collision: bool = True
    self_collision_samples: Annotated[int, Field(ge=0, le=1_000_000)] = 3000
    table_free_links: tuple[str, ...] = ("arm_link_wr1", "arm_link_fngr")
    held_table_tol_m: Annotated[float, Field(ge=0, le=0.05)] = 0.003
    seed: int | None = None


# ----------------------------------------------------------------------------------------------
# The collision world
# ----------------------------------------------------------------------------------------------


def _se3(pin, m: np.ndarray):
    return pin.SE3(np.ascontiguousarray(m[:3, :3]), np.ascontiguousarray(m[:3, 3]))


def _body_shapes(coal, body) -> list[tuple[object, np.ndarray]]:
    """The coal shapes of a twin body with their placements in the body's frame."""
    from ..sim.mjcf import bowl_pieces

    off = np.eye(4)
    off[:3, 3] = body.offset_m
    sx, sy, sz = body.size_m
    if body.shape == "box":
        return [(coal.Box(sx, sy, sz), off)]
    if body.shape == "sphere":
        return [(coal.Ellipsoid(np.array([sx, sy, sz]) / 2), off)]
    if body.shape == "cylinder":
        # An elliptic section: its bounding circle (conservative).
        return [(coal.Cylinder(max(sx, sy) / 2, sz), off)]
    floor, boxes = bowl_pieces(body)
    out = []
    for fx, fy, fh, fz in floor:
        m = off.copy()
        m[2, 3] += fz
        out.append((coal.Cylinder(max(fx, fy), 2 * fh), m))
    for c, h, r in boxes:
        m = off.copy()
        m[:3, :3] = r
        m[:3, 3] = off[:3, 3] + c
        out.append((coal.Box(*(2 * np.asarray(h))), m))
    return out


@dataclass(frozen=True, eq=False)
class JointWorld:
    """The robot's collision model and the scene's obstacles, for the joint-space planner.

    Attributes
    ----------
    robot : fte.robot.Robot
    geom : pinocchio.GeometryModel
        The robot's collision geometries (``n_robot`` of them, from the URDF), then the obstacles.
    n_robot : int
    groups : tuple of str
        Obstacle groups: the twin's body names, then :data:`PLANT` and :data:`TABLE` when present.
    geom_group : (G_obs,) int
        Group of each obstacle geometry (geometry ``n_robot + j``).
    local : (G_obs, 4, 4)
        Each obstacle geometry's placement in its body's frame (static groups: in the task frame).
    nominal : dict group -> (4, 4)
        The body's pose when a demo gives none (the twin's), task frame.
    pair_group : (P,) int
        Per collision pair: the obstacle group it involves, or -1 for a robot self pair.
    pair_link : (P,) int
        Per pair: the robot geometry involved (first one for self pairs).
    pair_other : (P,) int
        Per pair: the other geometry (an obstacle, or the second robot geometry of a self pair).
    table_ok : (P,) bool
        Pairs with the table that are checked (the others are never active).
    held : (n_robot,) int
        Per robot geometry: -1 for the robot's links, else the segment in which it is a held
        object's piece (active only then).
    q0 : (n,) float64
        The start configuration of every demo (rad).
    """

    robot: object
    geom: object
    n_robot: int
    groups: tuple[str, ...]
    geom_group: np.ndarray
    local: np.ndarray
    nominal: dict
    pair_group: np.ndarray
    pair_link: np.ndarray
    pair_other: np.ndarray
    table_ok: np.ndarray
    held: np.ndarray
    q0: np.ndarray

    @property
    def body_names(self) -> tuple[str, ...]:
        """The twin bodies (the groups a caller activates per segment)."""
        return tuple(g for g in self.groups if g not in (PLANT, TABLE, HELD_TABLE))


@functools.lru_cache(maxsize=4)
def _self_pairs(robot, samples: int) -> tuple[tuple[int, int], ...]:
    """Robot geometry pairs checked for self-collision, chosen as MPLib's ``generate_srdf`` does.

    Disabled: pairs of the same or adjacent links (parent and child joint), pairs colliding at the
    zero configuration, and pairs that collide in every or in none of ``samples`` random
    configurations (deterministic: seeded). Nothing is written to disk.
    """
    import pinocchio as pin

    model = robot.model
    g = pin.buildGeomFromUrdf(model, str(robot.urdf), pin.COLLISION, package_dirs=list(robot.package_dirs))
    n = g.ngeoms
    joint = np.array([o.parentJoint for o in g.geometryObjects])
    parents = np.asarray(model.parents)
    cand = [(a, b) for a in range(n) for b in range(a + 1, n)
            if joint[a] != joint[b] and parents[joint[a]] != joint[b] and parents[joint[b]] != joint[a]]
    for a, b in cand:
        g.addCollisionPair(pin.CollisionPair(a, b))
    data, gdata = model.createData(), pin.GeometryData(g)

    def hits(q):
        pin.updateGeometryPlacements(model, data, g, gdata, q)
        pin.computeCollisions(g, gdata, False)
        return np.array([gdata.collisionResults[i].isCollision() for i in range(len(cand))], bool)

    keep = ~hits(np.zeros(model.nq))
    if samples > 0:
        rng = np.random.default_rng(0x4D504C)
        lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
        hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
        count = np.zeros(len(cand), np.int64)
        for _ in range(samples):
            count += hits(rng.uniform(lo, hi))
        keep &= (count > 0) & (count < samples)
    return tuple(p for p, k in zip(cand, keep) if k)


def build_joint_world(robot, twin, q0: np.ndarray, options: MplibOptions = MplibOptions(),
                      attachments: tuple = ()) -> JointWorld:
    """The collision world of a robot in a twin scene.

    Parameters
    ----------
    robot : fte.robot.Robot
    twin : fte.sim.TwinScene
        Its bodies, static boxes (the plant) and table top are the obstacles.
    q0 : (n,) float
        Start configuration of every demo, rad.
    options : MplibOptions
    attachments : tuple of (segment k, body name, tool_from_object (4, 4))
        Objects held in a segment (MPLib's attached objects): the body's shapes move with the
        tool in segment ``k`` and are checked against the obstacles, and against the table top
        lowered by ``options.held_table_tol_m`` (a held object slides on the table in the sweep).
    """
    import coal
    import pinocchio as pin

    g = pin.buildGeomFromUrdf(robot.model, str(robot.urdf), pin.COLLISION, package_dirs=list(robot.package_dirs))
    n_links = g.ngeoms
    bodies = {b.name: b for b in twin.bodies}
    held_seg = []
    for k, name, tool_from_obj in attachments:
        for shape, m in _body_shapes(coal, bodies[name]):
            jm = robot.joint_from_tool @ np.asarray(tool_from_obj, np.float64) @ m
            g.addGeometryObject(pin.GeometryObject(f"held{k}_{name}_{len(held_seg)}", int(robot.tool_joint), 0,
                                                   _se3(pin, jm), shape))
            held_seg.append(int(k))
    n_robot = g.ngeoms
    held = np.concatenate([np.full(n_links, -1), np.asarray(held_seg, np.int64)]).astype(np.int64)
    groups, geom_group, local, nominal = [], [], [], {}

    def add(group: str, shape, m: np.ndarray):
        if group not in groups:
            groups.append(group)
        gi = len(groups) - 1
        g.addGeometryObject(pin.GeometryObject(f"obs{len(geom_group)}_{group}", 0, 0, pin.SE3.Identity(), shape))
        geom_group.append(gi)
        local.append(m)

    for b in twin.bodies:
        nominal[b.name] = np.asarray(b.pose, np.float64)
        for shape, m in _body_shapes(coal, b):
            add(b.name, shape, m)
    for c, h in twin.static_boxes:
        m = np.eye(4)
        m[:3, 3] = c
        add(PLANT, coal.Box(*(2 * np.asarray(h))), m)
    nominal[PLANT] = np.eye(4)
    add(TABLE, coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(twin.table_top_z)), np.eye(4))
    nominal[TABLE] = np.eye(4)
    add(HELD_TABLE, coal.Halfspace(np.array([0.0, 0.0, 1.0]), float(twin.table_top_z - options.held_table_tol_m)),
        np.eye(4))
    nominal[HELD_TABLE] = np.eye(4)
    link_of = [robot.model.frames[o.parentFrame].name for o in g.geometryObjects[:n_links]]
    free = set(options.table_free_links)
    pair_group, pair_link, pair_other, table_ok = [], [], [], []
    table, held_table = groups.index(TABLE), groups.index(HELD_TABLE)
    for j, gi in enumerate(geom_group):
        for r in range(n_robot):
            g.addCollisionPair(pin.CollisionPair(r, n_robot + j))
            pair_group.append(gi)
            pair_link.append(r)
            pair_other.append(n_robot + j)
            if held[r] >= 0:  # a held object: against the lowered table, not the table
                table_ok.append(gi != table)
            else:
                table_ok.append(gi != held_table and (gi != table or link_of[r] not in free))
    if options.self_collision:
        for a, b in _self_pairs(robot, int(options.self_collision_samples)):
            g.addCollisionPair(pin.CollisionPair(a, b))
            pair_group.append(-1)
            pair_link.append(a)
            pair_other.append(b)
            table_ok.append(True)
    return JointWorld(robot=robot, geom=g, n_robot=n_robot, groups=tuple(groups),
                      geom_group=np.asarray(geom_group, np.int64), local=np.asarray(local).reshape(-1, 4, 4),
                      nominal=nominal, pair_group=np.asarray(pair_group, np.int64),
                      pair_link=np.asarray(pair_link, np.int64), pair_other=np.asarray(pair_other, np.int64),
                      table_ok=np.asarray(table_ok, bool), held=held,
                      q0=np.asarray(q0, np.float64).copy())


@nb.njit(cache=True)
def _broad_phase(parent, placement, jtype, axis, qidx, qs, joint_of, geom_place, r_c, r_h, o_lo, o_hi, half, plane_n,
                 plane_d, act, self_a, self_b, ov, sv, need):
    """Bounding-box culling of every state of ``qs`` (S, nq): fills ``ov`` (S, G_r, O) with the
    active robot-obstacle pairs whose world-aligned boxes overlap (or, for a half-space, whose box
    reaches it), ``sv`` (S, P_self) with the overlapping self pairs, ``need`` (S,) with either.

    fte's forward kinematics of every joint, serially (a motion has a few dozen states, too few
    for a parallel kernel's start-up to pay)."""
    n_s, n_g, n_o = ov.shape
    fk = np.empty((parent.shape[0], 3, 4))
    lo = np.empty((n_g, 3))
    hi = np.empty((n_g, 3))
    for s in range(n_s):
        fk_all(parent, placement, jtype, axis, qidx, qs[s], fk)
        slo = np.full(3, np.inf)
        shi = np.full(3, -np.inf)
        for g in range(n_g):
            j = joint_of[g]
            for a in range(3):
                # world placement of the geometry: fk[j] @ geom_place[g]
                c = fk[j, a, 3]
                hh = 0.0
                for b in range(3):
                    rab = 0.0
                    for k in range(3):
                        rab += fk[j, a, k] * geom_place[g, k, b]
                    c += rab * r_c[g, b]
                    hh += abs(rab) * r_h[g, b]
                for k in range(3):
                    c += fk[j, a, k] * geom_place[g, k, 3]
                lo[g, a] = c - hh
                hi[g, a] = c + hh
                slo[a] = min(slo[a], c - hh)
                shi[a] = max(shi[a], c + hh)
        any_ = False
        for o in range(n_o):
            if half[o]:
                for g in range(n_g):
                    if not act[g, o]:
                        continue
                    cn = 0.0
                    hn = 0.0
                    for a in range(3):
                        cn += plane_n[o, a] * 0.5 * (lo[g, a] + hi[g, a])
                        hn += abs(plane_n[o, a]) * 0.5 * (hi[g, a] - lo[g, a])
                    if cn - hn <= plane_d[o]:
                        ov[s, g, o] = True
                        any_ = True
                continue
            if (slo[0] > o_hi[o, 0] or shi[0] < o_lo[o, 0] or slo[1] > o_hi[o, 1] or shi[1] < o_lo[o, 1]
                    or slo[2] > o_hi[o, 2] or shi[2] < o_lo[o, 2]):
                continue
            for g in range(n_g):
                if act[g, o] and not (lo[g, 0] > o_hi[o, 0] or hi[g, 0] < o_lo[o, 0] or lo[g, 1] > o_hi[o, 1]
                                      or hi[g, 1] < o_lo[o, 1] or lo[g, 2] > o_hi[o, 2] or hi[g, 2] < o_lo[o, 2]):
                    ov[s, g, o] = True
                    any_ = True
        for p in range(self_a.shape[0]):
            a_, b_ = self_a[p], self_b[p]
            if not (lo[a_, 0] > hi[b_, 0] or hi[a_, 0] < lo[b_, 0] or lo[a_, 1] > hi[b_, 1] or hi[a_, 1] < lo[b_, 1]
                    or lo[a_, 2] > hi[b_, 2] or hi[a_, 2] < lo[b_, 2]):
                sv[s, p] = True
                any_ = True
        need[s] = any_


def _local_box(geometry) -> tuple[np.ndarray, np.ndarray]:
    """Centre and half extents (3,) of a coal geometry's bounding box in its own frame."""
    geometry.computeLocalAABB()
    bb = geometry.aabb_local
    lo, hi = np.asarray(bb.min_, np.float64), np.asarray(bb.max_, np.float64)
    return (lo + hi) / 2, (hi - lo) / 2


class _Checker:
    """Collision queries of one demo and segment against a :class:`JointWorld` (not thread-safe).

    A query updates the robot's geometry placements (pinocchio), culls the active pairs whose
    world-aligned bounding boxes are apart (numpy), and runs coal's exact test on the rest.
    """

    def __init__(self, world: JointWorld):
        import coal
        import pinocchio as pin

        self.pin = pin
        self.w = world
        self.data = world.robot.model.createData()
        self.gdata = pin.GeometryData(world.geom)
        self.base_from_task = np.linalg.inv(world.robot.task_from_base)
        self.grip = 0.0
        self.q_full = world.robot.full_q(world.q0, 0.0)
        self.arm_qidx = world.robot.arm_qidx
        self.checks = 0
        objs = world.geom.geometryObjects
        rb = [_local_box(objs[i].geometry) for i in range(world.n_robot)]
        self.joint_of = np.array([objs[i].parentJoint for i in range(world.n_robot)], np.int64)
        self.chain = _chain_args(world.robot)
        self.geom_place = np.array([objs[i].placement.homogeneous for i in range(world.n_robot)])
        self.r_c = np.array([c for c, _ in rb])
        self.r_h = np.array([h for _, h in rb])
        self.half = np.array([isinstance(objs[world.n_robot + j].geometry, coal.Halfspace)
                              for j in range(len(world.geom_group))])
        ob = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) if hs else _local_box(objs[world.n_robot + j].geometry)
              for j, hs in enumerate(self.half)]
        self.o_c = np.array([c for c, _ in ob], np.float64).reshape(-1, 3)
        self.o_h = np.array([h for _, h in ob], np.float64).reshape(-1, 3)
        self.o_lo = np.zeros((len(ob), 3))
        self.o_hi = np.zeros((len(ob), 3))
        self.plane_n = np.zeros((len(ob), 3))
        self.plane_d = np.zeros(len(ob))
        g_obs = len(world.geom_group)
        obs = world.pair_group >= 0
        # Pair index of (robot geometry, obstacle geometry), and the self pairs.
        self.pair_id = np.full((world.n_robot, g_obs), -1, np.int64)
        self.pair_id[world.pair_link[obs], world.pair_other[obs] - world.n_robot] = np.flatnonzero(obs)
        self.group_of = world.geom_group
        self.table_ok = np.zeros((world.n_robot, g_obs), bool)
        self.table_ok[world.pair_link[obs], world.pair_other[obs] - world.n_robot] = world.table_ok[obs]
        self.self_ids = np.flatnonzero(~obs)
        self.self_a = world.pair_link[~obs]
        self.self_b = world.pair_other[~obs]
        self.act = np.zeros((world.n_robot, g_obs), bool)

    def set_scene(self, poses: dict, active_groups: np.ndarray, gripper: float, segment: int = -1) -> None:
        """Object poses of one demo (name -> (4, 4) task frame), the active groups (bool per
        ``world.groups``) and the gripper value of the segment."""
        w, pin = self.w, self.pin
        for j, gi in enumerate(w.geom_group):
            nm = w.groups[gi]
            m = self.base_from_task @ poses.get(nm, w.nominal[nm]) @ w.local[j]
            w.geom.geometryObjects[w.n_robot + j].placement = _se3(pin, m)
            if self.half[j]:
                geo = w.geom.geometryObjects[w.n_robot + j].geometry
                n_l, d_l = np.asarray(geo.n, np.float64), float(geo.d)
                self.plane_n[j] = m[:3, :3] @ n_l
                self.plane_d[j] = d_l + self.plane_n[j] @ m[:3, 3]
            else:
                c = m[:3, :3] @ self.o_c[j] + m[:3, 3]
                h = np.abs(m[:3, :3]) @ self.o_h[j]
                self.o_lo[j], self.o_hi[j] = c - h, c + h
        self.act = np.asarray(active_groups, bool)[self.group_of][None, :] & self.table_ok
        self.act &= ((w.held < 0) | (w.held == segment))[:, None]
        self.grip = float(gripper)
        # The full configuration's other joints (gripper at the segment's value), once per scene.
        self.q_full = w.robot.full_q(w.q0, self.grip)
        self.arm_qidx = w.robot.arm_qidx

    def first_hit(self, qs: np.ndarray) -> int:
        """Index of the first of the arm configurations ``qs`` (S, n) that collides, or -1.

        The bounding boxes of every state are computed in one batch; coal's exact test runs, in
        order, only on the pairs whose boxes overlap.
        """
        pin, w = self.pin, self.w
        model, data = w.robot.model, self.data
        qs = np.asarray(qs, dtype=np.float64).reshape(-1, w.robot.n)
        self.checks += len(qs)
        qf = np.repeat(self.q_full[None], len(qs), axis=0)
        qf[:, self.arm_qidx] = qs
        ns = len(qs)
        ov = np.zeros((ns, w.n_robot, len(self.half)), bool)
        sv = np.zeros((ns, len(self.self_a)), bool)
        need = np.zeros(ns, bool)
        _broad_phase(*self.chain, qf, self.joint_of, self.geom_place, self.r_c, self.r_h, self.o_lo, self.o_hi,
                     self.half, self.plane_n, self.plane_d, self.act, self.self_a, self.self_b, ov, sv, need)
        for s in np.flatnonzero(need):
            pin.updateGeometryPlacements(w.robot.model, self.data, w.geom, self.gdata, qf[s])
            for p in self.pair_id[ov[s]]:
                if pin.computeCollision(w.geom, self.gdata, int(p)):
                    return int(s)
            for p in self.self_ids[sv[s]]:
                if pin.computeCollision(w.geom, self.gdata, int(p)):
                    return int(s)
        return -1

    def collides(self, q: np.ndarray) -> bool:
        """Whether arm configuration ``q`` (n,) collides."""
        return self.first_hit(np.asarray(q, dtype=np.float64)[None]) >= 0

    def motion_ok(self, a: np.ndarray, b: np.ndarray, res: float) -> bool:
        """``b`` and the states every ``res`` (max-norm) from ``a`` to ``b`` are collision-free."""
        steps = max(1, math.ceil(float(np.abs(b - a).max()) / res))
        return self.first_hit(a + (b - a) * (np.arange(1, steps + 1) / steps)[:, None]) < 0


@functools.cache
def _motion_validator_class(ob):
    class _JointMotionValidator(ob.MotionValidator):
        """Checks a motion at a fixed max-norm joint step (OMPL's default step is a share of the
        space's extent)."""

        def __init__(self, si, fn):
            super().__init__(si)
            self._fn = fn

        def checkMotion(self, s1, s2, *rest):  # noqa: N802 (OMPL's name)
            return self._fn(s1, s2)

    return _JointMotionValidator


# ----------------------------------------------------------------------------------------------
# One demo
# ----------------------------------------------------------------------------------------------


def _plan_demo(ob, og, ou, world: JointWorld, chk: _Checker, qk: np.ndarray, ok_k: np.ndarray, index: int,
               poses: dict, active: np.ndarray, seg_grip: np.ndarray, o: MplibOptions):
    """Joint paths of the K segments of one demo (keyframe configurations ``qk`` (K+1, n)).

    Returns ``([path (M, n)] per segment, (K,) failure codes)``; a failed segment is the straight
    line.
    """
    robot = world.robot
    n = robot.n
    space = ob.RealVectorStateSpace(n)
    b = ob.RealVectorBounds(n)
    lo = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    hi = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    for i in range(n):
        b.setLow(i, float(lo[i]))
        b.setHigh(i, float(hi[i]))
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    si = ss.getSpaceInformation()

    def arr(s):
        return np.array([s[i] for i in range(n)])

    ss.setStateValidityChecker(lambda s: not chk.collides(arr(s)))
    mv = _motion_validator_class(ob)(si, lambda s1, s2: chk.motion_ok(arr(s1), arr(s2), o.check_resolution_rad))
    si.setMotionValidator(mv)
    si.setup()
    start, goal = space.allocState(), space.allocState()
    paths, why = [], np.zeros(qk.shape[0] - 1, np.int8)
    try:
        for k in range(qk.shape[0] - 1):
            a, z = qk[k], qk[k + 1]
            straight = np.stack([a, z])
            chk.set_scene(poses, active[k], seg_grip[k], k)
            why[k] = (FAIL_IK if not (ok_k[k] and ok_k[k + 1]) else FAIL_START if chk.collides(a)
                      else FAIL_GOAL if chk.collides(z) else 0)
            if why[k]:
                paths.append(straight)
                continue
            if np.abs(z - a).max() < 1e-12:
                paths.append(straight)
                continue
            for i in range(n):
                start[i], goal[i] = float(a[i]), float(z[i])
            ou.RNG.setSeed(_query_seed(0 if o.seed is None else o.seed, index, k))
            planner = og.RRTConnect(si)
            planner.setRange(o.rrt_range_rad)
            ss.setPlanner(planner)
            ss.clear()
            ss.setStartAndGoalStates(start, goal)
            ss.solve(o.planning_time_s)
            if not ss.haveExactSolutionPath():
                why[k] = FAIL_TIME
                paths.append(straight)
                continue
            if o.simplify:
                ss.simplifySolution(0.0)
            p = np.array([arr(s) for s in ss.getSolutionPath().getStates()])
            if len(p) < 2:
                p = straight
            p[0], p[-1] = a, z
            paths.append(p)
    finally:
        ss.clear()
        del mv, ss, si, space
    return paths, why


# ----------------------------------------------------------------------------------------------
# Time parameterisation
# ----------------------------------------------------------------------------------------------


def _densify(p: np.ndarray, step: float) -> np.ndarray:
    """The polyline ``p`` (M, n) with states inserted so that no step exceeds ``step`` (max-norm)."""
    out = [p[:1]]
    for a, b in zip(p[:-1], p[1:]):
        m = max(1, math.ceil(float(np.abs(b - a).max()) / step))
        out.append(a + (b - a) * (np.arange(1, m + 1) / m)[:, None])
    return np.concatenate(out)


def _polyline_at(p: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc-length fractions ``s`` (euclidean joint-space length) along the polyline ``p``."""
    d = np.linalg.norm(np.diff(p, axis=0), axis=1)
    c = np.concatenate([[0.0], np.cumsum(d)])
    if c[-1] <= 0:
        return np.repeat(p[:1], len(s), axis=0)
    x = np.clip(s, 0.0, 1.0) * c[-1]
    return np.column_stack([np.interp(x, c, p[:, j]) for j in range(p.shape[1])])


def _toppra():
    try:
        import toppra  # noqa: F401
        import toppra.algorithm
        import toppra.constraint
    except ImportError:
        return None
    return toppra


def _time_path(p: np.ndarray, u: np.ndarray, o: MplibOptions, ta) -> tuple[np.ndarray, bool]:
    """Joint configurations at the segment's normalised times ``u`` in [0, 1] along path ``p``.

    Returns the (len(u), n) configurations and whether TOPP-RA was used.
    """
    if len(p) < 2 or np.abs(p - p[0]).max() < 1e-12:
        return np.repeat(p[:1], len(u), axis=0), False
    if ta is not None and o.time_law == "toppra":
        dense = _densify(p, o.spline_step_rad)
        n = p.shape[1]
        try:
            ta.setup_logging("ERROR")
            path = ta.SplineInterpolator(np.linspace(0.0, 1.0, len(dense)), dense)
            vel = ta.constraint.JointVelocityConstraint(np.full(n, o.joint_vel_limit_rad_s))
            acc = ta.constraint.JointAccelerationConstraint(np.full(n, o.joint_acc_limit_rad_s2))
            traj = ta.algorithm.TOPPRA([vel, acc], path, parametrizer="ParametrizeConstAccel").compute_trajectory()
        except Exception:  # toppra raises assorted errors on degenerate paths  # noqa: BLE001
            traj = None
        if traj is not None and np.isfinite(traj.duration) and traj.duration > 0:
            q = np.asarray(traj(np.clip(u, 0.0, 1.0) * traj.duration), dtype=np.float64).reshape(len(u), n)
            q[u <= 0] = p[0]
            q[u >= 1] = p[-1]
            return q, True
    return _polyline_at(p, min_jerk(u)), False


def keyframe_indices(model: SkillModel) -> np.ndarray:
    """Sample index of every keyframe (the start and each segment's end) in a rollout (K+1,)."""
    ends = np.cumsum([len(m.t) - 1 for m in model.models])
    return np.concatenate([[0], ends])


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def synthesize_mplib(
    model: SkillModel,
    goals: Goals | np.ndarray,
    world: JointWorld,
    *,
    object_poses: dict | None = None,
    active: np.ndarray | None = None,
    avoid=None,
    options: MplibOptions = MplibOptions(),
    indices: np.ndarray | None = None,
    progress=None,
    measure: bool = True,
) -> SynthBatch:
    """Keyframes retargeted to ``goals``, solved to joints, joined by joint-space RRT-Connect.

    Parameters
    ----------
    model : SkillModel
        The fitted expert (segments give the keyframes, durations, sample times, gripper).
    goals : Goals, or arrays as accepted by :meth:`SkillModel.rollout`
        Keyframes of demo ``n``: its start pose and ``goals.pos[n, k]`` / ``quat_xyzw[n, k]``.
    world : JointWorld
        The robot, its start configuration and the obstacles (:func:`build_joint_world`).
    object_poses : dict name -> (N, 4, 4), optional
        Per-demo poses of the twin's bodies (task frame); a body missing here keeps its pose.
    active : (K, len(world.body_names)) bool, optional
        The twin bodies that are obstacles in each segment (default all); the plant's boxes and
        the table are obstacles in every segment.
    avoid : fte.motion.avoid.AvoidContext, optional
        With it every demo gets FTE's end-effector collision metric in ``extras``.
    options : MplibOptions
    indices : (N,) int array, optional
        Global demo indices seeding each demo's queries (default ``0..N-1``).
    progress : callable ``(done, total)``, optional
    measure : bool
        Compute the collision metric here (False: the caller does, outside the timing).

    Returns
    -------
    SynthBatch
        Same ``T`` and timestamps as ``model.rollout(goals)``; positions and orientations are the
        FK of the joints. ``extras``: ``arm_q (N, T, n + G)`` rad (as planned), ``plan_time_s (N,)``,
        ``plan_failures (N,)`` (segments without a collision-free joint path: a keyframe out of
        IK's reach or in collision, or no exact RRT-Connect solution in time; they are straight
        joint-space lines), ``plan_ok (N,)`` bool, ``plan_failure (N, K)`` int8 (per segment, the
        reason: a key of :data:`FAILURES`, 0 when planned), ``keyframe_q (N, K+1, n)``,
        ``toppra_share (N,)`` (segments timed by TOPP-RA).
    """
    from ..robot import solve_ik, tool_poses

    ob, og, ou = _ompl()
    ta = _toppra() if options.time_law == "toppra" else None
    robot = world.robot
    goals = model._as_goals(goals)
    n, k_n = goals.pos.shape[:2]
    if k_n != model.n_segments:
        raise FteError(f"synthesize_mplib: goals are for {k_n} segments but the model has {model.n_segments}")
    idx = np.arange(n) if indices is None else np.asarray(indices, dtype=np.int64)
    if idx.shape != (n,):
        raise FteError(f"synthesize_mplib: indices must have shape ({n},), got {idx.shape}")
    bodies = world.body_names
    if active is None:
        active = np.ones((k_n, len(bodies)), bool)
    active = np.asarray(active, bool)
    if active.shape != (k_n, len(bodies)):
        raise FteError(f"synthesize_mplib: active must have shape ({k_n}, {len(bodies)}), got {active.shape}")
    # Per segment and group: the bodies as given, the plant and the table always.
    act_g = np.ones((k_n, len(world.groups)), bool)
    for j, nm in enumerate(bodies):
        act_g[:, world.groups.index(nm)] = active[:, j]
    poses_all = {} if object_poses is None else {k: np.asarray(v, np.float64) for k, v in object_poses.items()}

    demo = model.demo
    y0 = np.broadcast_to(np.asarray(demo.pos[0] if goals.start_pos is None else goals.start_pos, np.float64), (n, 3))
    q0 = np.broadcast_to(np.asarray(demo.quat_xyzw[0] if goals.start_quat_xyzw is None else goals.start_quat_xyzw,
                                    np.float64), (n, 4))
    kp = np.concatenate([y0[:, None], np.asarray(goals.pos, np.float64)], axis=1)  # (N, K+1, 3)
    kq = np.concatenate([q0[:, None], np.asarray(goals.quat_xyzw, np.float64)], axis=1)
    kq = kq / np.linalg.norm(kq, axis=-1, keepdims=True)
    if not (np.all(np.isfinite(kp)) and np.all(np.isfinite(kq))):
        raise FteError("synthesize_mplib: goals must be finite")
    scale = np.ones(n) if goals.time_scale is None else np.asarray(goals.time_scale, dtype=np.float64)

    # Timestamps and gripper exactly as SkillModel.rollout makes them.
    t_parts, grip_parts, phases = [], [], []
    t_offset = np.zeros(n)
    for j, m in enumerate(model.models):
        first = 0 if j == 0 else 1
        t_parts.append(t_offset[:, None] + scale[:, None] * m.t[None, first:])
        t_offset = t_offset + scale * m.tau
        grip_parts.append(np.broadcast_to(m.gripper[first:], (n, len(m.t) - first)))
        phases.append(m.t[first:] / m.tau)
    t = demo.t[0] + np.concatenate(t_parts, axis=1)
    gripper = np.ascontiguousarray(np.concatenate(grip_parts, axis=1))
    # The segment's gripper in the collision model: the most open value it takes (a moving jaw
    # sweeps everything between; the open jaw is the larger).
    seg_grip = np.array([float(np.min(m.gripper)) for m in model.models])

    t0_all = time.perf_counter()
    # 1. keyframes to joints, in order, each from the previous solution (batched over demos).
    qk = np.empty((n, k_n + 1, robot.n))
    ok_k = np.empty((n, k_n + 1), bool)
    prev = np.broadcast_to(world.q0, (n, robot.n))
    kg = np.concatenate([gripper[:, :1], gripper[:, keyframe_indices(model)[1:]]], axis=1)
    for j in range(k_n + 1):
        ik = solve_ik(robot, kp[:, j:j + 1], kq[:, j:j + 1], prev, kg[:, j:j + 1])
        qk[:, j] = ik.q[:, 0]
        ok_k[:, j] = ik.success[:, 0]
        prev = qk[:, j]
    ik_time = (time.perf_counter() - t0_all) / max(n, 1)

    chk = _Checker(world)
    all_paths, plan_time = [], np.zeros(n)
    why = np.zeros((n, k_n), np.int8)
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        for i in range(n):
            t0 = time.perf_counter()
            poses = {nm: v[i] for nm, v in poses_all.items()}
            paths, why[i] = _plan_demo(ob, og, ou, world, chk, qk[i], ok_k[i], int(idx[i]), poses, act_g,
                                            seg_grip, options)
            plan_time[i] = time.perf_counter() - t0 + ik_time
            all_paths.append(paths)
            if progress is not None:
                progress(i + 1, n)
    finally:
        ou.setLogLevel(level)

    # 2. time parameterisation onto the expert's samples.
    t_n = t.shape[1]
    arm = np.empty((n, t_n, robot.n))
    topp = np.zeros(n)
    for i in range(n):
        parts = []
        for k in range(k_n):
            qs, used = _time_path(all_paths[i][k], phases[k], options, ta)
            parts.append(qs)
            topp[i] += used
        arm[i] = np.concatenate(parts)
    topp /= max(k_n, 1)
    arm = np.clip(arm, robot.lower, robot.upper)
    pose = tool_poses(robot, arm, gripper)
    pos = np.ascontiguousarray(pose[..., :3, 3])
    from scipy.spatial.transform import Rotation

    quat = Rotation.from_matrix(pose[..., :3, :3].reshape(-1, 3, 3)).as_quat().reshape(n, t_n, 4)
    grip_cols = np.repeat(robot.gripper_joint_value(gripper)[..., None], len(robot.gripper_qidx), axis=2)
    bounds = model.bounds - model.bounds[0]
    failures = (why > 0).sum(axis=1)
    extras = {"arm_q": np.concatenate([arm, grip_cols], axis=2), "plan_time_s": plan_time,
              "plan_failures": failures, "plan_ok": failures == 0, "plan_failure": why, "keyframe_q": qk, "toppra_share": topp}
    if avoid is not None and measure:
        extras.update(collision_extras(pos, bounds, avoid))
    return SynthBatch(t=t, pos=pos, quat_xyzw=fix_quat_signs_batch(quat), gripper=gripper, bounds=bounds,
                      goals=goals, extras=extras)
