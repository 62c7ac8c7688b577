r"""Baseline: demo-anchored trajectory optimisation in the style of 1001 DEMOS.

1001 DEMOS ("One Demo Is Worth a Thousand Trajectories: Action-View Augmentation for
Visuomotor Policies", Pan et al., 2025) makes new demonstrations from one by *optimising* a trajectory
that leaves a perturbed start and funnels into the demonstration moved with the scene, in a
Gaussian-splat scene that also gives the obstacles and the rendered views. Akash & Begum compare
against such trajectory optimisation. This module is our reimplementation for that comparison,
with the same inputs and outputs as :meth:`fte.motion.skill.SkillModel.rollout` (a
:class:`~fte.motion.skill.Goals` batch in, a :class:`~fte.motion.skill.SynthBatch` out, same
samples, timestamps, segment boundaries and gripper).

The problem, per demo and per segment ``k`` (each demo is its own optimisation)
-------------------------------------------------------------------------------

Positions. The unknowns are ``M`` knots ``P_0..P_{M-1}`` at uniform phase ``s_j = j/(M-1)``
over the segment (``M = knots_per_segment``, clipped to the segment's sample count but at
least 4); ``P_0`` is
fixed at the previous segment's end (the demo's start for ``k = 0``), so segments chain. A
not-a-knot cubic spline (a fixed linear map ``W``, samples x knots) takes the knots to the
expert's own sample times. The cost is a sum of dimensionless means:

.. math::

    J = \frac{w_a}{T}\sum_t f(s_t)\frac{|p_t - a_t|^2}{\ell^2}
      + w_T \frac{|P_{M-1} - g|^2}{\ell^2}
      + \frac{w_{acc}}{M-1}\sum_j \frac{|\Delta^2 P_j / h^2|^2}{A^2}
      + \frac{w_{jerk}}{M-2}\sum_j \frac{|\Delta^3 P_j / h^3|^2}{J_0^2}
      + \frac{w_c}{T}\sum_t c_t \frac{\max(0, \rho(p_t) - m\rho_{th})^2}{\rho_{th}^2}

with ``p = W P`` the sampled path, ``ell = 1 cm``, ``A = 1 m/s^2``, ``J_0 = 10 m/s^3``,
``h`` the (time-scaled) knot spacing in seconds, and:

* **anchor** ``a_t``: the expert segment moved rigidly by the change of its goal pose,
  ``a = G'_k G_k^{-1} e`` (``G_k`` the expert's goal pose, ``G'_k`` the new one), so it ends
  exactly on the new goal; ``f(s) = floor + (1 - floor) s^power`` is the funnel (loose at the
  start, tight at the goal);
* **terminal**: a stiff penalty on the last knot (the goal is reached to a fraction of a mm);
* **smoothness**: second (and optionally third) finite differences of the knot sequence,
  extended at the start by a ghost knot ``P_{-1} = P_0 - h v_in`` that carries the velocity
  the previous segment ended with (so the hand-over does not kink);
* **collision** (only with an :class:`~fte.motion.avoid.AvoidContext`, and only in segments
  whose coupling is enabled, as FTE's): a squared hinge on the gripper-scale obstacle field
  ``rho = S^{1/p}`` of :mod:`fte.scene.obstacles` with the demo's object poses and the layers
  the segment treats as obstacles (``avoid.active[k]``), gradient ``S^{1/p-1}/p grad S``
  (what :meth:`~fte.scene.density.DensityField.query` and :func:`obstacle_rho` give; evaluated
  by a serial numba loop over :func:`~fte.scene.density.field_density_at`, since a segment has
  only a few dozen samples); the hinge sits at ``m rho_th`` (``collision_margin``) so the
  optimum keeps a margin below the collision threshold, and ``c_t`` fades it out near the goal
  (``avoid.options.goal_fade_m``, ``end_fade``) exactly as FTE's coupling fades, so goals that
  touch an object stay reachable.

All position terms have analytic gradients, vectorised over knots and samples. L-BFGS-B
(scipy) minimises ``J`` in CHOMP-style preconditioned coordinates: with ``H = L L^T`` the
Hessian of the quadratic terms (all but collision), the unknowns are ``z`` with
``P = P^{(0)} + L^{-T} z``. The optimum is unchanged, but the terminal penalty's stiffness no
longer makes the problem ill-conditioned. In these coordinates one Newton step solves the
quadratic terms exactly; a segment without a collision term (or, for orientations, without the
view term) is a strictly convex quadratic and stops there (0 iterations), the others start
L-BFGS-B from that step.

Orientations. A demo-anchored rule plus an optimised correction: the expert segment's
orientation path moved by the same goal rotation, ``R_a(t) = R'_g R_g^T R_e(t)`` (which ends
exactly at the goal orientation), times a world-frame correction ``Exp(omega(t))``;
``omega`` lives on the same knots and spline, with ``omega_0`` fixed to the rotation from
``R_a(0)`` to the previous segment's end orientation and ``omega_{M-1} = 0`` (the goal
orientation is met exactly). It minimises a funnel-weighted anchor ``|omega_j|^2 / (0.1 rad)^2``,
the second differences of ``omega`` (``/ (1 rad/s^2)^2``), and the **view** term

.. math:: \frac{w_v}{M-2}\sum_j \gamma_j\,(1 - \cos\theta_j),

``theta_j`` the angle between the wrist camera's viewing axis (the tool z axis, or the
``camera_offset``'s optical axis) and the direction from the camera to the segment's goal
position, with the left Jacobian of SO(3) in its analytic gradient. ``gamma_j`` switches the
term off within ``view_min_dist_m`` of the goal, where that direction is undefined. The
positions are solved first and held fixed here: the view term acts on orientation only.

Choices this reimplementation had to make
-----------------------------------------

What we take from 1001 DEMOS: a per-demo trajectory optimisation, a start at the augmented
pose, a funnel that converges onto the demonstration moved with its object, smoothness,
collision with the splat scene, and a view objective for the wrist camera. We wrote this from
its public description, not from its code or its full text, so its exact cost terms, weights
and solver are not reproduced; where that description leaves things open, we chose:

* *The reference path*: the expert segment moved by the rigid change of the goal pose (not an
  offset blend and not FTE's similarity retargeting), so the baseline keeps the expert's shape
  only as far as the anchor term wins over smoothness.
* *Parameterisation*: absolute knot positions (20-40 per segment is enough for table-top
  moves; the spline interpolates to the expert's samples), so unlike FTE the baseline does
  not carry the expert's fine detail (hand tremor) where the anchor is loose.
* *Smoothness* on absolute accelerations and jerks of the knots (standard trajectory
  optimisation, as CHOMP, Ratliff et al. 2009), not on the deviation from the expert: with
  expert goals the result therefore departs from the expert a little where the funnel is loose
  (on push-pick-place, with the defaults: 1 mm on average, 7.5 mm at most, where a move starts
  after a pause). The default leans on jerk: an acceleration penalty strong enough to keep a
  perturbed start from snapping onto the anchor (several m/s^2) flattens the expert's own
  moves by centimetres, while a jerk penalty leaves minimum-jerk-like human moves nearly
  untouched and still spreads the start offset over the segment.
* *Funnel*: a power law in phase, per segment, that restarts at every segment (each segment
  funnels into its own goal).
* *Goal rotation*: the change of the goal orientation itself (which includes any goal noise),
  not ``Goals.rot_prior`` (FTE's similarity prior).
* *Collision*: the project's gripper-scale density field with a squared hinge (1001 DEMOS
  uses its own splat-based collision check); its per-segment layers and enable flags are FTE's,
  so both methods see the same obstacles.
* *Orientation*: not free, but the rigidly moved expert path plus a smooth correction that
  carries the start mismatch and the view term; positions and orientations are optimised one
  after the other (not jointly), since only the view term couples them.
* *Solver*: L-BFGS-B with the preconditioning above (1001 DEMOS's solver and weights are not
  reproduced); the initial guess is the anchor with the start offset blended out by a
  minimum-jerk ramp (Flash & Hogan 1985).

References: Ratliff, Zucker, Bagnell, Srinivasa, "CHOMP: Gradient optimization techniques for
efficient motion planning", ICRA 2009; Sola, Deray, Atchuthan, "A micro Lie theory for state
estimation in robotics", 2018 (the left Jacobian of SO(3)); Flash & Hogan, J. Neurosci. 1985.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import numba as nb
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation, Slerp

from ..errors import FteError, input_error
from ..motion.skill import Goals, SkillModel, SynthBatch, collision_extras
from ..options import options
from ..rotations import fix_quat_signs_batch, right_jacobian_so3
from ..scene.density import field_density_at
from ..scene.obstacles import from_power_sum

__all__ = [
    "TrajOptOptions",
    "synthesize_trajopt",
    "PositionProblem",
    "OrientationProblem",
    "spline_basis",
    "obstacle_rho",
    "LENGTH_SCALE_M",
    "ACC_SCALE",
    "JERK_SCALE",
    "ANGLE_SCALE_RAD",
    "ANG_ACC_SCALE",
]

#: Deviation that costs 1 (times its weight) in the anchor and terminal terms, m.
LENGTH_SCALE_M = 0.01
#: Acceleration that costs 1 in the smoothness term, m/s^2.
ACC_SCALE = 1.0
#: Jerk that costs 1 in the jerk term, m/s^3.
JERK_SCALE = 10.0
#: Orientation correction that costs 1 in the orientation anchor, rad.
ANGLE_SCALE_RAD = 0.1
#: Angular acceleration of the correction that costs 1, rad/s^2.
ANG_ACC_SCALE = 1.0


@options
class TrajOptOptions:
    """Weights and solver settings of the trajectory-optimisation baseline.

    Every term is a dimensionless mean (see the module docstring), so the weights compare
    directly: a 1 cm deviation from the anchor where the funnel is tight costs ``anchor_weight``.
    The defaults were tuned on push-pick-place: with expert goals the expert comes back to
    1 mm on average (7.5 mm at most), perturbed starts blend in with accelerations below
    2.5 m/s^2 (the expert peaks at 1.4 m/s^2), and goals are met to well under a millimetre.

    Attributes
    ----------
    knots_per_segment : int
        Knots ``M`` per segment (clipped to the segment's sample count, at least 4); a cubic
        spline interpolates them to the expert's samples.
    anchor_weight : float
        ``w_a``, pull towards the expert segment moved to the new goal.
    funnel_floor : float
        Funnel weight at the segment's start (relative to 1 at the goal).
    funnel_power : float
        Shape of the funnel, ``f(s) = floor + (1 - floor) s**power`` over phase ``s``.
    terminal_weight : float
        ``w_T``, hard-ish penalty on the last knot's distance to the goal.
    acc_weight : float
        ``w_acc``, knot accelerations (per ``1 m/s^2``).
    jerk_weight : float
        ``w_jerk``, knot jerks (per ``10 m/s^3``).
    collision_weight : float
        ``w_c``, squared hinge on the obstacle density (only with an avoid context).
    collision_margin : float
        The hinge starts at ``collision_margin * rho_th`` (``rho_th`` of the context's options).
    rot_anchor_weight : float
        Orientation correction (per 0.1 rad), funnel-weighted.
    rot_acc_weight : float
        Angular acceleration of the correction (per ``1 rad/s^2``).
    view_weight : float
        ``w_v``, ``1 - cos`` of the angle between the camera axis and the goal direction.
    view_min_dist_m : float
        The view term fades out (smoothstep) when the camera is closer than this to the goal, m.
    view_segments : tuple of int or None
        Segments with the view term (None: all). A segment whose goal is no object (a retreat
        to a home pose) has nothing to look at.
    maxiter : int
        L-BFGS-B iteration limit per problem (positions and orientations of each segment).
    ftol, gtol : float
        L-BFGS-B tolerances (relative cost decrease; projected gradient, in preconditioned units).
    maxcor : int
        L-BFGS memory.
    """

    knots_per_segment: int = 24
    anchor_weight: float = 1.0
    funnel_floor: float = 0.02
    funnel_power: float = 2.0
    terminal_weight: float = 1.0e3
    acc_weight: float = 0.02
    jerk_weight: float = 0.5
    collision_weight: float = 300.0
    collision_margin: float = 0.5
    rot_anchor_weight: float = 1.0
    rot_acc_weight: float = 0.05
    view_weight: float = 1.0
    view_min_dist_m: float = 0.05
    view_segments: tuple[int, ...] | None = None
    maxiter: int = 300
    ftol: float = 1e-11
    gtol: float = 1e-7
    maxcor: int = 20

    def __post_init__(self):
        if self.view_segments is not None:
            object.__setattr__(self, "view_segments", tuple(int(k) for k in self.view_segments))
        bad = []
        if int(self.knots_per_segment) < 4:
            bad.append("knots_per_segment >= 4")
        for nm in ("anchor_weight", "terminal_weight", "acc_weight", "jerk_weight", "collision_weight",
                   "rot_anchor_weight", "rot_acc_weight", "view_weight", "funnel_power", "view_min_dist_m"):
            if not (getattr(self, nm) >= 0 and np.isfinite(getattr(self, nm))):
                bad.append(f"{nm} >= 0")
        if not (0 < self.funnel_floor <= 1):
            bad.append("0 < funnel_floor <= 1")
        if not (0 <= self.collision_margin <= 1):
            bad.append("0 <= collision_margin <= 1")
        if self.terminal_weight + self.anchor_weight <= 0:
            bad.append("terminal_weight + anchor_weight > 0")
        if self.rot_anchor_weight + self.rot_acc_weight <= 0:
            bad.append("rot_anchor_weight + rot_acc_weight > 0")
        if int(self.maxiter) < 1 or int(self.maxcor) < 1:
            bad.append("maxiter, maxcor >= 1")
        if bad:
            raise input_error("TrajOptOptions", None, "expected " + ", ".join(bad))

    def funnel(self, s: np.ndarray) -> np.ndarray:
        """Funnel weight at phases ``s`` in [0, 1]."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
        return self.funnel_floor + (1.0 - self.funnel_floor) * s**self.funnel_power


# ----------------------------------------------------------------------------------------------
# Building blocks
# ----------------------------------------------------------------------------------------------


def spline_basis(knot_s: np.ndarray, sample_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The not-a-knot cubic spline through knots as a linear map.

    Parameters
    ----------
    knot_s : (M,) increasing array
        Knot phases (M >= 4).
    sample_s : (T,) array
        Where to evaluate.

    Returns
    -------
    W : (T, M) array
        ``y(sample_s) = W @ y_knots``.
    dW_end : (M,) array
        Derivative with respect to phase at ``knot_s[-1]``: ``y'(end) = dW_end @ y_knots``.
    """
    sp = CubicSpline(np.asarray(knot_s, dtype=np.float64), np.eye(len(knot_s)), bc_type="not-a-knot")
    return sp(np.asarray(sample_s, dtype=np.float64)), sp.derivative()(float(knot_s[-1]))


def _diff_matrix(length: int, order: int) -> np.ndarray:
    # Forward finite differences of the given order as a (length - order, length) matrix.
    return np.diff(np.eye(length), n=order, axis=0)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def obstacle_rho(field, points: np.ndarray, *, exclude=(), poses=None,
                 power: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle field ``rho = S**(1/p)`` and its gradient at ``points``.

    Parameters
    ----------
    field : fte.scene.density.DensityField
        Its density is the power sum ``S`` (:func:`fte.scene.obstacles.obstacle_index`).
    points : (..., 3) array, world frame, m
    exclude : sequence of str
        Layers left out.
    poses : mapping str -> (4, 4), optional
        Layer poses (one demo's).
    power : float
        ``p`` (1 for a plain density field).

    Returns
    -------
    rho : (...) array
    grad : (..., 3) array, 1/m
    """
    s, gs = field.query(points, exclude=tuple(exclude), poses=poses)
    pos = s > 0.0
    sp = np.where(pos, s, 1.0)
    rho = np.where(pos, sp ** (1.0 / power), 0.0)
    f = np.where(pos, rho / (power * sp), 0.0)
    return rho, gs * f[..., None]


@nb.njit(cache=True)
def _rho_kernel(fa0, fa1, fa2, fa3, fa4, fa5, fa6, fa7, poses, active, pts, power, rho, grad):
    # Serial on purpose: one segment's few dozen samples per call, where a parallel launch and
    # DensityField.query's Python-side preparation would cost more than the evaluation.
    for t in range(pts.shape[0]):
        s, gx, gy, gz = field_density_at(fa0, fa1, fa2, fa3, fa4, fa5, fa6, fa7, poses, active, 0,
                                         pts[t, 0], pts[t, 1], pts[t, 2])
        r, gx, gy, gz = from_power_sum(s, gx, gy, gz, power)
        rho[t] = r
        grad[t, 0] = gx
        grad[t, 1] = gy
        grad[t, 2] = gz


class _RhoFn:
    """``rho, grad rho`` of one demo's obstacle layers at a segment's samples (what :func:`obstacle_rho`
    gives, without its per-call preparation)."""

    def __init__(self, field, pose_array_one: np.ndarray, active: np.ndarray, power: float):
        self.args = field.kernel_args()
        self.poses = np.ascontiguousarray(pose_array_one, dtype=np.float64)
        self.active = np.ascontiguousarray(active, dtype=np.bool_)
        self.power = float(power)

    def __call__(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = np.ascontiguousarray(pts, dtype=np.float64)
        rho = np.empty(len(pts))
        grad = np.empty((len(pts), 3))
        _rho_kernel(*self.args, self.poses, self.active, pts, self.power, rho, grad)
        return rho, grad


@dataclass(frozen=True, eq=False)
class _Solve:
    x: np.ndarray
    cost0: float
    cost: float
    nit: int
    success: bool


def _lbfgs(fun: Callable, x0: np.ndarray, hess: np.ndarray, options: TrajOptOptions,
           quadratic: bool = False) -> _Solve:
    """Minimise ``fun(X) -> (cost, grad)`` over ``X`` (n, 3), preconditioned by a shared (n, n) Hessian.

    ``hess`` is the Hessian of the quadratic terms (the same for x, y and z). In the coordinates
    ``z`` with ``X = x0 + L^-T z`` (``hess = L L^T``) those terms have the identity Hessian, so one
    Newton step ``z = -L^-1 grad(x0)`` solves them exactly: a problem with only quadratic terms
    (``quadratic``) stops there, the others start L-BFGS-B from it.
    """
    n = x0.shape[0]
    # A relative ridge keeps the factor definite.
    h = hess + (1e-12 * max(np.trace(hess) / n, 1e-300)) * np.eye(n)
    # The factors are tiny: an explicit inverse (two small matmuls per evaluation) beats
    # triangular solves' call overhead.
    lo_inv = np.linalg.inv(np.linalg.cholesky(h))
    lo_inv_t = np.ascontiguousarray(lo_inv.T)

    def to_x(z):
        return x0 + lo_inv_t @ z.reshape(n, 3)

    def fz(z):
        c, g = fun(to_x(z))
        return c, (lo_inv @ g).ravel()

    c0, g0 = fun(x0)
    z1 = -(lo_inv @ g0).ravel()
    c1, _ = fz(z1)
    if quadratic:
        x, c, nit, ok = to_x(z1), c1, 0, True
    else:
        res = minimize(fz, z1 if c1 <= c0 else np.zeros(3 * n), jac=True, method="L-BFGS-B",
                       options={"maxiter": int(options.maxiter), "ftol": options.ftol, "gtol": options.gtol,
                                "maxcor": int(options.maxcor)})
        x, nit, ok = to_x(res.x), int(res.nit), bool(res.success)
        c, _ = fun(x)
    if c > c0:  # never hand back something worse than the initial guess
        x, c = x0.copy(), c0
    return _Solve(x=x, cost0=float(c0), cost=float(c), nit=nit, success=ok)


# ----------------------------------------------------------------------------------------------
# The position problem of one segment
# ----------------------------------------------------------------------------------------------


class PositionProblem:
    """The position cost of one segment of one demo, over its free knots ``X = P_1..P_{M-1}``.

    Parameters
    ----------
    W : (T, M) array
        Spline map from the knots to the samples (:func:`spline_basis`).
    funnel : (T,) array
        Funnel weight at each sample.
    anchor : (T, 3) array, m
        The moved expert segment at each sample.
    start : (3,) array, m
        ``P_0`` (fixed).
    v_in : (3,) array, m/s
        Velocity entering the segment (ghost knot ``P_{-1} = P_0 - h v_in``).
    goal : (3,) array, m
    h : float
        Knot spacing, s.
    options : TrajOptOptions
    rho_fn : callable, optional
        ``rho_fn(points (T, 3)) -> (rho (T,), grad (T, 3))``; None: no collision term.
    collision_fade : (T,) array, optional
        ``c_t`` (default ones).
    rho_th : float
        Collision threshold of the field (the hinge sits at ``collision_margin * rho_th``).
    """

    def __init__(self, W, funnel, anchor, start, v_in, goal, h, options: TrajOptOptions, rho_fn=None,
                 collision_fade=None, rho_th: float = 0.3):
        self.W = np.asarray(W, dtype=np.float64)
        t_n, m = self.W.shape
        self.m = m
        self.funnel = np.asarray(funnel, dtype=np.float64)
        self.anchor = np.asarray(anchor, dtype=np.float64)
        self.start = np.asarray(start, dtype=np.float64)
        self.ghost = self.start - float(h) * np.asarray(v_in, dtype=np.float64)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.h = float(h)
        self.o = options
        self.rho_fn = rho_fn if options.collision_weight > 0 else None
        self.fade = np.ones(t_n) if collision_fade is None else np.asarray(collision_fade, dtype=np.float64)
        self.rho_th = float(rho_th)
        self.d_acc = _diff_matrix(m + 1, 2)   # over [ghost, P_0, X]
        self.d_jerk = _diff_matrix(m + 1, 3)
        # Per-term scale factors (each term a mean, see the module docstring).
        self.k_anchor = options.anchor_weight / (t_n * LENGTH_SCALE_M**2)
        self.k_term = options.terminal_weight / LENGTH_SCALE_M**2
        self.k_acc = options.acc_weight / (len(self.d_acc) * ACC_SCALE**2 * self.h**4)
        self.k_jerk = options.jerk_weight / (len(self.d_jerk) * JERK_SCALE**2 * self.h**6)
        self.k_coll = options.collision_weight / (t_n * self.rho_th**2)

    @property
    def n_free(self) -> int:
        return self.m - 1

    def full(self, x: np.ndarray) -> np.ndarray:
        """All knots ``(M, 3)`` from the free ones ``(M - 1, 3)``."""
        return np.vstack([self.start[None], x])

    def path(self, x: np.ndarray) -> np.ndarray:
        """The sampled path ``(T, 3)``."""
        return self.W @ self.full(x)

    def terms(self, x: np.ndarray) -> dict[str, tuple[float, np.ndarray]]:
        """Each term's value and gradient with respect to ``x`` ``(M - 1, 3)``."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_free, 3)
        p = self.path(x)
        out = {}
        r = p - self.anchor
        fr = self.funnel[:, None] * r
        out["anchor"] = (self.k_anchor * float(np.sum(fr * r)), 2.0 * self.k_anchor * (self.W.T @ fr)[1:])
        e = x[-1] - self.goal
        g = np.zeros_like(x)
        g[-1] = 2.0 * self.k_term * e
        out["terminal"] = (self.k_term * float(e @ e), g)
        ext = np.vstack([self.ghost[None], self.start[None], x])
        for name, d, k in (("acc", self.d_acc, self.k_acc), ("jerk", self.d_jerk, self.k_jerk)):
            if k > 0:
                dr = d @ ext
                out[name] = (k * float(np.sum(dr * dr)), 2.0 * k * (d.T @ dr)[2:])
        if self.rho_fn is not None:
            rho, grad = self.rho_fn(p)
            hinge = np.maximum(0.0, rho - self.o.collision_margin * self.rho_th)
            gp = (2.0 * self.k_coll * self.fade * hinge)[:, None] * grad
            out["collision"] = (self.k_coll * float(np.sum(self.fade * hinge * hinge)), (self.W.T @ gp)[1:])
        return out

    def cost(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Total cost and gradient ``(M - 1, 3)``."""
        ts = self.terms(x)
        return sum(v for v, _ in ts.values()), sum(g for _, g in ts.values())

    def quadratic_hessian(self) -> np.ndarray:
        """(M - 1, M - 1) Hessian of the quadratic terms, per coordinate axis."""
        wf = self.W[:, 1:]
        h = 2.0 * self.k_anchor * (wf.T @ (self.funnel[:, None] * wf))
        h[-1, -1] += 2.0 * self.k_term
        for d, k in ((self.d_acc, self.k_acc), (self.d_jerk, self.k_jerk)):
            if k > 0:
                df = d[:, 2:]
                h += 2.0 * k * (df.T @ df)
        return h


# ----------------------------------------------------------------------------------------------
# The orientation problem of one segment
# ----------------------------------------------------------------------------------------------


def _left_jacobian(phi: np.ndarray) -> np.ndarray:
    # J_l(phi) = J_r(-phi): Exp(phi + d) ~= Exp(J_l(phi) d) Exp(phi).
    return right_jacobian_so3(-np.asarray(phi, dtype=np.float64))


class OrientationProblem:
    """The orientation cost of one segment of one demo, over the interior knots of the correction.

    The tool orientation at knot ``j`` is ``Exp(omega_j) R_a[j]`` (world-frame correction
    ``omega``); ``omega_0 = omega_start`` and ``omega_{M-1} = 0`` are fixed, the unknowns are
    ``X = omega_1..omega_{M-2}`` ``(M - 2, 3)``, rad.

    Parameters
    ----------
    R_anchor : (M, 3, 3) array
        Anchor orientation at the knots.
    knot_pos : (M, 3) array, m
        Tool positions at the knots (the solved position knots).
    omega_start : (3,) array, rad
    goal : (3,) array, m
        Point the camera should look at.
    funnel : (M,) array
        Funnel weight at the knots.
    h : float
        Knot spacing, s.
    options : TrajOptOptions
    cam_axis : (3,) array
        Viewing axis in the tool frame (unit).
    cam_pos : (3,) array, m
        Camera centre in the tool frame.
    view_gate : (M,) array, optional
        ``gamma_j`` (default ones); None or ``view=False`` switches the view term off.
    view : bool
        Whether the segment has the view term.
    """

    def __init__(self, R_anchor, knot_pos, omega_start, goal, funnel, h, options: TrajOptOptions,
                 cam_axis=(0.0, 0.0, 1.0), cam_pos=(0.0, 0.0, 0.0), view_gate=None, view: bool = True):
        self.Ra = np.asarray(R_anchor, dtype=np.float64)
        m = len(self.Ra)
        self.m = m
        self.pos = np.asarray(knot_pos, dtype=np.float64)
        self.w0 = np.asarray(omega_start, dtype=np.float64)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.f = np.asarray(funnel, dtype=np.float64)[1:-1]
        self.h = float(h)
        self.o = options
        self.u = np.asarray(cam_axis, dtype=np.float64)
        self.tc = np.asarray(cam_pos, dtype=np.float64)
        gate = np.ones(m) if view_gate is None else np.asarray(view_gate, dtype=np.float64)
        self.gate = gate[1:-1]
        self.d_acc = _diff_matrix(m, 2)
        n_i = m - 2
        self.k_anchor = options.rot_anchor_weight / (n_i * ANGLE_SCALE_RAD**2)
        self.k_acc = options.rot_acc_weight / (len(self.d_acc) * ANG_ACC_SCALE**2 * self.h**4)
        self.k_view = options.view_weight / n_i if view else 0.0

    @property
    def n_free(self) -> int:
        return self.m - 2

    def full(self, x: np.ndarray) -> np.ndarray:
        """All knots ``(M, 3)`` of the correction."""
        return np.vstack([self.w0[None], x, np.zeros((1, 3))])

    def rotations(self, x: np.ndarray) -> np.ndarray:
        """Tool rotation matrices at all knots ``(M, 3, 3)``."""
        return Rotation.from_rotvec(self.full(x)).as_matrix() @ self.Ra

    def view_cos(self, x: np.ndarray) -> np.ndarray:
        """``cos theta`` at the interior knots."""
        r = self.rotations(x)[1:-1]
        v = r @ self.u
        d = self.goal - (self.pos[1:-1] + r @ self.tc)
        return np.einsum("ij,ij->i", v, d) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)

    def terms(self, x: np.ndarray) -> dict[str, tuple[float, np.ndarray]]:
        """Each term's value and gradient with respect to ``x`` ``(M - 2, 3)``."""
        x = np.asarray(x, dtype=np.float64).reshape(self.n_free, 3)
        out = {"rot_anchor": (self.k_anchor * float(np.sum(self.f[:, None] * x * x)),
                              2.0 * self.k_anchor * self.f[:, None] * x)}
        dr = self.d_acc @ self.full(x)
        out["rot_acc"] = (self.k_acc * float(np.sum(dr * dr)), 2.0 * self.k_acc * (self.d_acc.T @ dr)[1:-1])
        if self.k_view > 0:
            r = Rotation.from_rotvec(x).as_matrix() @ self.Ra[1:-1]
            v = r @ self.u
            rt = r @ self.tc
            d = self.goal - (self.pos[1:-1] + rt)
            nd = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
            dh = d / nd[:, None]
            c = np.einsum("ij,ij->i", v, dh)
            # d cos / d omega = [-(dh x v) + (w x R t_c)]^T J_l(omega), w = (v - c dh) / |d|.
            w = (v - c[:, None] * dh) / nd[:, None]
            row = -np.cross(dh, v) + np.cross(w, rt)
            dc = np.einsum("ni,nij->nj", row, _left_jacobian(x))
            kg = self.k_view * self.gate
            out["view"] = (float(np.sum(kg * (1.0 - c))), -kg[:, None] * dc)
        return out

    def cost(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """Total cost and gradient ``(M - 2, 3)``."""
        ts = self.terms(x)
        return sum(v for v, _ in ts.values()), sum(g for _, g in ts.values())

    def quadratic_hessian(self) -> np.ndarray:
        """(M - 2, M - 2) Hessian of the quadratic terms, per axis."""
        df = self.d_acc[:, 1:-1]
        return 2.0 * self.k_anchor * np.diag(self.f) + 2.0 * self.k_acc * (df.T @ df)


# ----------------------------------------------------------------------------------------------
# Synthesis
# ----------------------------------------------------------------------------------------------


def _camera(camera_offset) -> tuple[np.ndarray, np.ndarray]:
    """Viewing axis and camera centre in the tool frame."""
    if camera_offset is None:
        return np.array([0.0, 0.0, 1.0]), np.zeros(3)
    c = np.asarray(camera_offset, dtype=np.float64)
    if c.shape == (3,):
        n = np.linalg.norm(c)
        if not np.isfinite(n) or n < 1e-9:
            raise input_error("synthesize_trajopt", "camera_offset", "a viewing axis must be non-zero")
        return c / n, np.zeros(3)
    if c.shape != (4, 4) or not np.all(np.isfinite(c)):
        raise input_error("synthesize_trajopt", "camera_offset",
                          f"expected a (4, 4) tool-from-camera pose (OpenCV camera, z forward) or a (3,) "
                          f"viewing axis in the tool frame, got shape {c.shape}")
    r = c[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-5 or np.linalg.det(r) < 0:
        raise input_error("synthesize_trajopt", "camera_offset", "rotation block is not a proper rotation")
    return r[:, 2].copy(), c[:3, 3].copy()


@dataclass(frozen=True, eq=False)
class _SegGeom:
    # Demo-independent data of one segment.
    start: int
    n: int
    tau: float
    s: np.ndarray          # (T,) sample phases
    knot_s: np.ndarray     # (M,)
    W: np.ndarray          # (T, M)
    dW_end: np.ndarray     # (M,)
    e: np.ndarray          # (T, 3) expert positions
    e_knots: np.ndarray    # (M, 3)
    R_e: np.ndarray        # (T, 3, 3) expert orientations
    R_e_knots: np.ndarray  # (M, 3, 3)
    f_samples: np.ndarray  # (T,)
    f_knots: np.ndarray    # (M,)


def _geometry(model: SkillModel, options: TrajOptOptions) -> list[_SegGeom]:
    d = model.demo
    out = []
    for sm in model.models:
        seg = sm.segment
        sl = slice(seg.start, seg.stop + 1)
        n = seg.stop - seg.start + 1
        tau = float(sm.tau)
        s = sm.t / tau
        m = max(4, min(int(options.knots_per_segment), n))
        ks = np.linspace(0.0, 1.0, m)
        w, dw = spline_basis(ks, s)
        e = d.pos[sl]
        rot = Rotation.from_quat(d.quat_xyzw[sl])
        e_k = np.stack([np.interp(ks, s, e[:, a]) for a in range(3)], 1)
        r_k = Slerp(s, rot)(ks).as_matrix()
        out.append(_SegGeom(start=seg.start, n=n, tau=tau, s=s, knot_s=ks, W=w, dW_end=dw, e=e, e_knots=e_k,
                            R_e=rot.as_matrix(), R_e_knots=r_k, f_samples=options.funnel(s),
                            f_knots=options.funnel(ks)))
    return out


def _as_goals(model: SkillModel, goals) -> Goals:
    if isinstance(goals, Goals):
        return goals
    # Arrays: the same conventions as SkillModel.rollout.
    return model._as_goals(goals)


def synthesize_trajopt(
    model: SkillModel,
    goals: "Goals | np.ndarray",
    *,
    avoid=None,
    options: TrajOptOptions = TrajOptOptions(),
    camera_offset: np.ndarray | None = None,
    measure: bool = True,
) -> SynthBatch:
    """Synthesize demos by demo-anchored trajectory optimisation (the 1001 DEMOS-style baseline).

    Parameters
    ----------
    model : SkillModel
        The fitted expert (only its demo, segments and timing are used, not its DMPs).
    goals : Goals, or (N, K, 3) / (N, K, 7) array
        As for :meth:`SkillModel.rollout`: per-segment goal poses, optional start pose and time
        scale.
    avoid : fte.motion.avoid.AvoidContext, optional
        Obstacles: segments whose coupling is enabled get the collision term, and every demo
        gets FTE's collision metric in ``extras`` (``rho``, ``rho_max``, ``clearance``,
        ``collided``, from :func:`fte.motion.skill.collision_extras`).
    options : TrajOptOptions
    camera_offset : (4, 4) or (3,) array, optional
        The wrist camera in the tool frame: a tool-from-camera pose (OpenCV camera, its z axis
        the viewing axis), or a viewing axis with the camera at the tool centre. Default: the
        tool z axis, from the tool centre.

    Returns
    -------
    SynthBatch
        Same ``t``, ``bounds`` and ``gripper`` as :meth:`SkillModel.rollout` for the same goals.
        ``extras``: ``opt_time_s`` (N,) wall time per demo, s; ``opt_cost_initial`` and
        ``opt_cost_final`` (N,), the position and orientation costs summed over segments;
        ``opt_iterations`` (N,) L-BFGS-B iterations summed over all problems;
        ``opt_converged`` (N,) bool, every problem met its tolerance; and the collision metric
        with ``avoid``.
    """
    goals = _as_goals(model, goals)
    n, k_n = goals.pos.shape[:2]
    if k_n != model.n_segments:
        raise FteError(f"synthesize_trajopt: goals are for {k_n} segments but the model has {model.n_segments}")
    if not isinstance(options, TrajOptOptions):
        raise input_error("synthesize_trajopt", "options", "expected a TrajOptOptions")
    cam_axis, cam_pos = _camera(camera_offset)
    d = model.demo
    b = model.bounds
    geos = _geometry(model, options)
    scale = np.ones(n) if goals.time_scale is None else np.asarray(goals.time_scale, dtype=np.float64)
    if scale.shape != (n,) or np.any(~(scale > 0)):
        raise input_error("synthesize_trajopt", "goals.time_scale", f"expected ({n},) positive factors")
    # Start and timestamps as SkillModel.rollout has them.
    start_p = np.broadcast_to(d.pos[0] if goals.start_pos is None else goals.start_pos, (n, 3)).astype(float)
    start_q = np.broadcast_to(d.quat_xyzw[0] if goals.start_quat_xyzw is None else goals.start_quat_xyzw,
                              (n, 4)).astype(float)
    v_expert = np.gradient(d.pos, d.t, axis=0, edge_order=2)[b[0]]

    # Goal frames and anchors, vectorised over demos.
    gp_e, gq_e = model.goal_poses()
    r_goal = Rotation.from_quat(goals.quat_xyzw.reshape(-1, 4)).as_matrix().reshape(n, k_n, 3, 3)
    r_delta = r_goal @ np.swapaxes(Rotation.from_quat(gq_e).as_matrix(), -1, -2)[None]   # (N, K, 3, 3)

    coll = None
    if avoid is not None:
        field = avoid.field
        names = list(field.names)
        per_demo = {nm: np.asarray(p) for nm, p in avoid.object_poses.items() if nm in names}
        for nm, p in per_demo.items():
            if p.shape != (n, 4, 4):
                raise input_error("synthesize_trajopt", f"avoid.object_poses[{nm!r}]",
                                  f"expected ({n}, 4, 4) poses for the {n} demos, got {p.shape}")
        active = np.asarray(avoid.active, dtype=bool)
        if active.shape != (k_n, len(names)):
            raise input_error("synthesize_trajopt", "avoid.active",
                              f"expected ({k_n}, {len(names)}), got {active.shape}")
        pose_arr = field.pose_array(per_demo)   # (L, N or 1, 3, 4)
        coll = (field, pose_arr, active, np.asarray(avoid.enabled, dtype=bool), avoid.options, float(avoid.power))

    t_total = b[-1] - b[0] + 1
    pos = np.empty((n, t_total, 3))
    quat = np.empty((n, t_total, 4))
    times = np.empty((n, t_total))
    grip = np.empty((n, t_total))
    ex_time = np.zeros(n)
    ex_c0 = np.zeros(n)
    ex_c1 = np.zeros(n)
    ex_it = np.zeros(n, dtype=np.int64)
    ex_ok = np.ones(n, dtype=bool)
    view_on = [options.view_weight > 0 and (options.view_segments is None or k in options.view_segments)
               for k in range(k_n)]

    for i in range(n):
        tic = time.perf_counter()
        p0 = start_p[i].copy()
        v_in = v_expert / scale[i]
        r_start = Rotation.from_quat(start_q[i]).as_matrix()
        t_off = 0.0
        for k, geo in enumerate(geos):
            h = scale[i] * geo.tau / (len(geo.knot_s) - 1)
            g = goals.pos[i, k]
            rd = r_delta[i, k]
            anchor = (geo.e - gp_e[k]) @ rd.T + g
            a_knots = (geo.e_knots - gp_e[k]) @ rd.T + g
            ramp = 1.0 - _min_jerk(geo.knot_s)
            x0 = (a_knots + ramp[:, None] * (p0 - a_knots[0]))[1:]
            rho_fn, fade, rho_th = None, None, 0.3
            if coll is not None and coll[3][k]:
                field, pose_arr, active, _, aopt, power = coll
                pi = i if pose_arr.shape[1] > 1 else 0
                rho_fn = _RhoFn(field, pose_arr[:, pi:pi + 1], active[k], power)
                dist = np.linalg.norm(anchor - g, axis=1)
                fade = (_smoothstep(dist / aopt.goal_fade_m) if aopt.goal_fade_m > 0 else np.ones(geo.n)) * \
                       (_smoothstep((1.0 - geo.s) / aopt.end_fade) if aopt.end_fade > 0 else np.ones(geo.n))
                rho_th = aopt.rho_th
            pp = PositionProblem(geo.W, geo.f_samples, anchor, p0, v_in, g, h, options, rho_fn=rho_fn,
                                 collision_fade=fade, rho_th=rho_th)
            sp = _lbfgs(pp.cost, x0, pp.quadratic_hessian(), options, quadratic=pp.rho_fn is None)
            knots = pp.full(sp.x)
            path = geo.W @ knots

            # Orientation: the moved expert path times a smooth correction.
            ra_knots = rd @ geo.R_e_knots
            w0 = Rotation.from_matrix(r_start @ ra_knots[0].T).as_rotvec()
            w_init = ramp[:, None] * w0[None]
            r_init = Rotation.from_rotvec(w_init).as_matrix() @ ra_knots
            dist_cam = np.linalg.norm(g - (knots + r_init @ cam_pos), axis=1)
            gate = _smoothstep(dist_cam / options.view_min_dist_m) if options.view_min_dist_m > 0 else None
            op = OrientationProblem(ra_knots, knots, w0, g, geo.f_knots, h, options, cam_axis=cam_axis,
                                    cam_pos=cam_pos, view_gate=gate, view=view_on[k])
            so = _lbfgs(op.cost, w_init[1:-1], op.quadratic_hessian(), options, quadratic=op.k_view == 0)
            omega = geo.W @ op.full(so.x)
            r_path = Rotation.from_rotvec(omega).as_matrix() @ (rd @ geo.R_e)

            first = 0 if k == 0 else 1  # boundaries are shared: drop the repeated start sample
            a0, a1 = geo.start - b[0] + first, geo.start - b[0] + geo.n
            pos[i, a0:a1] = path[first:]
            quat[i, a0:a1] = Rotation.from_matrix(r_path[first:]).as_quat()
            grip[i, a0:a1] = model.models[k].gripper[first:]
            times[i, a0:a1] = t_off + scale[i] * model.models[k].t[first:]
            t_off += scale[i] * geo.tau
            ex_c0[i] += sp.cost0 + so.cost0
            ex_c1[i] += sp.cost + so.cost
            ex_it[i] += sp.nit + so.nit
            ex_ok[i] &= sp.success and so.success
            # Hand over the end state.
            p0 = path[-1].copy()
            v_in = (geo.dW_end @ knots) / (scale[i] * geo.tau)
            r_start = r_path[-1]
        ex_time[i] = time.perf_counter() - tic

    bounds = b - b[0]
    extras = {"opt_time_s": ex_time, "opt_cost_initial": ex_c0, "opt_cost_final": ex_c1,
              "opt_iterations": ex_it, "opt_converged": ex_ok}
    if avoid is not None and measure:  # measure=False: the caller measures (timing excludes it)
        extras.update(collision_extras(pos, bounds, avoid))
    return SynthBatch(t=d.t[0] + times, pos=pos, quat_xyzw=fix_quat_signs_batch(quat),
                      gripper=np.ascontiguousarray(grip), bounds=bounds, goals=goals, extras=extras)
