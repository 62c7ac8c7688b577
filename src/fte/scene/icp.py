"""Registration of point sets: closed-form Umeyama and point-to-point ICP.

Used by :func:`fte.scene.align.align_scene` to register a capture's Gaussian centres to a
robot-frame point cloud; both work on plain ``(N, 3)`` arrays.

Pieces
------
:func:`umeyama`
    Closed-form least-squares similarity between corresponding point sets (Umeyama 1991),
    with the reflection fix, optionally weighted.
:func:`icp`
    Point-to-point ICP: scipy ``cKDTree`` nearest neighbours, one Umeyama step per
    iteration, outlier handling by a hard distance gate, trimming and/or an adaptive
    median + k MAD gate; Anderson-accelerated (safeguarded) and run coarse to fine over
    nested subsets. Without an initial guess, a coarse search over the principal-axis
    frames (24 proper signed axis permutations, plus the identity) picks the start.
    ``method="small_gicp"`` refines a rigid pose with the small_gicp library instead (GICP).

Fit quality
-----------
After the fit, every (subsampled) source point's distance to its nearest target point is
measured in the target (robot) frame. Points within ``inlier_m`` (default: the
``max_correspondence_m`` gate if given, else :data:`DEFAULT_INLIER_M` = 2 cm) are inliers;
``rmse_m`` is the RMS of the inliers' distances and ``inlier_fraction`` their share. A fit
is *poor* when ``rmse_m > poor_rmse_m`` (default :data:`POOR_RMSE_M` = 1 cm) or
``inlier_fraction < poor_inlier_fraction`` (default :data:`POOR_INLIER_FRACTION` = 0.5).
Point-to-point distances include the target's sampling spacing: a target sampled coarser
than about 1.5 cm reads as poor even when aligned; raise the thresholds for such clouds.

Limits
------
The statistics are one-sided (source to target), so they cannot see a source that slid
along a plane or flipped about a symmetry of the scene: a "good" fit is necessary, not
sufficient. The automatic coarse start assumes both clouds cover roughly the same part of
the scene (centroids, principal axes and, with scale, RMS spreads correspond). With heavy
partial overlap (each cloud missing 10-30% of the other) and an unknown scale it is often
wrong; then give ``init``, e.g. ``umeyama`` on three or more hand-picked point pairs, from
which the refinement recovers reliably.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..errors import input_error
from .transform import Sim3

__all__ = [
    "AlignResult",
    "umeyama",
    "icp",
    "POOR_RMSE_M",
    "POOR_INLIER_FRACTION",
    "DEFAULT_INLIER_M",
]

#: A fit whose inlier RMS residual exceeds this (m, robot frame) is poor.
POOR_RMSE_M = 0.01
#: A fit with a smaller share of source points within ``inlier_m`` of the target is poor.
POOR_INLIER_FRACTION = 0.5
#: Default inlier distance (m, robot frame) for the reported statistics.
DEFAULT_INLIER_M = 0.02

# MAD -> standard deviation for a normal distribution.
_MAD_TO_SIGMA = 1.4826
# Adaptive gate width (robust sigmas) of the coarse search.
_COARSE_K = 3.0
# Anderson acceleration memory of the refinement (0: plain ICP).
_AA_MEMORY = 5
# Coarse search: candidates kept after the first round.
_COARSE_KEEP = 5
# Relative singular-value floor below which a point set counts as collinear.
_DEGENERATE_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class AlignResult:
    """The outcome of a registration.

    Attributes
    ----------
    transform : Sim3
        Maps source (scene / capture frame) points to the target (robot base) frame.
    rmse_m : float
        RMS nearest-neighbour distance of the inlier source points after alignment, m
        (target frame); ``inf`` when there are no inliers.
    inlier_fraction : float
        Share of the (subsampled) source points within ``inlier_m`` of the target, 0..1.
    iterations : int
        ICP iterations of the refinement, over all its coarse-to-fine levels (the coarse
        start search not counted).
    converged : bool
        The update fell below the tolerance before ``max_iterations``.
    quality : str
        ``"good"``, or ``"poor: ..."`` naming the violated threshold(s).
    poor : bool
        ``rmse_m > poor_rmse_m`` or ``inlier_fraction < poor_inlier_fraction``.
    inlier_m : float
        The inlier distance used for ``rmse_m`` and ``inlier_fraction``, m.
    init : Sim3
        The starting transform (the given ``init`` or the coarse search's pick).
    n_source, n_target : int
        Points used (after subsampling / filtering).
    last_step_m : float
        RMS move of the source points in the last update, m (NaN for ``small_gicp``). When
        ``converged`` is False the iteration limit stopped the refinement: a last update far
        below ``rmse_m`` means the fit had settled (to the noise of the correspondences), not
        that it failed; ``quality`` judges the fit.
    """

    transform: Sim3
    rmse_m: float
    inlier_fraction: float
    iterations: int
    converged: bool
    quality: str
    poor: bool
    inlier_m: float
    init: Sim3
    n_source: int
    n_target: int
    last_step_m: float = float("nan")

    def summary(self) -> str:
        """One line for logs and the CLI."""
        return (f"rmse {self.rmse_m * 1e3:.2f} mm, inliers {100 * self.inlier_fraction:.1f}% "
                f"(within {self.inlier_m * 1e3:.1f} mm), {self.iterations} iterations"
                f"{'' if self.converged else self._limit_note()}, scale {self.transform.scale:.6g}: "
                f"{self.quality}")

    def _limit_note(self) -> str:
        # Stopping at the iteration limit is not a failed fit: say how much the last update moved.
        if not np.isfinite(self.last_step_m):
            return " (iteration limit reached)"
        return f" (iteration limit reached; the last update moved the points {self.last_step_m * 1e3:.3g} mm)"


# --------------------------------------------------------------------------------------
# Umeyama
# --------------------------------------------------------------------------------------


def _umeyama_batch(src: np.ndarray, dst: np.ndarray, w: np.ndarray, with_scale: bool,
                   fixed_scale: np.ndarray | None = None):
    """Weighted Umeyama over a batch.

    src, dst : (B, N, 3) float64; w : (B, N) float64 >= 0 (each row with positive sum).
    Without ``with_scale`` the scale is ``fixed_scale`` (B,) (default 1): the optimal
    rotation does not depend on it, the translation does.
    Returns scale (B,), rotation (B, 3, 3), translation (B, 3), and a degeneracy flag (B,)
    (fewer than 3 weighted points, or collinear source / target).
    """
    wsum = w.sum(axis=1)
    safe = np.where(wsum > 0, wsum, 1.0)
    mu_s = np.einsum("bn,bni->bi", w, src) / safe[:, None]
    mu_d = np.einsum("bn,bni->bi", w, dst) / safe[:, None]
    xs = src - mu_s[:, None]
    xd = dst - mu_d[:, None]
    cov = np.einsum("bn,bni,bnj->bij", w, xd, xs) / safe[:, None, None]
    var_s = np.einsum("bn,bni,bni->b", w, xs, xs) / safe
    u, d, vt = np.linalg.svd(cov)
    # Reflection fix: flip the weakest axis when U V^T would be a reflection.
    sign = np.sign(np.linalg.det(u) * np.linalg.det(vt))
    sign = np.where(sign == 0, 1.0, sign)
    fix = np.ones((len(w), 3))
    fix[:, 2] = sign
    rot = np.einsum("bij,bj,bjk->bik", u, fix, vt)
    if with_scale:
        scale = np.einsum("bi,bi->b", d, fix) / np.where(var_s > 0, var_s, 1.0)
    else:
        scale = np.ones(len(w)) if fixed_scale is None else np.asarray(fixed_scale, dtype=np.float64)
    trans = mu_d - scale[:, None] * np.einsum("bij,bj->bi", rot, mu_s)
    # Source spread (second singular value of its scatter) and the cross-covariance rank.
    scat_s = np.linalg.svd(np.einsum("bn,bni,bnj->bij", w, xs, xs) / safe[:, None, None], compute_uv=False)
    npts = (w > 0).sum(axis=1)
    degenerate = (
        (npts < 3)
        | ~(scat_s[:, 1] > _DEGENERATE_RTOL * scat_s[:, 0])
        | ~(d[:, 1] > _DEGENERATE_RTOL * np.maximum(d[:, 0], 1e-300))
        | ~(scale > 0)
        | ~np.isfinite(rot).all(axis=(1, 2))
    )
    return scale, rot, trans, degenerate


def _as_points(a: Any, where: str, field: str, min_points: int = 1) -> np.ndarray:
    p = np.asarray(a, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise input_error(where, field, f"expected an (N, 3) array of points, got shape {p.shape}")
    if len(p) < min_points:
        raise input_error(where, field, f"has {len(p)} points, expected at least {min_points}")
    if not np.all(np.isfinite(p)):
        bad = int(np.argmax(~np.isfinite(p).all(axis=1)))
        raise input_error(where, field, f"has NaN/inf coordinates (first at row {bad}); expected finite numbers")
    return p


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool,
            weights: np.ndarray | None = None) -> Sim3:
    """Least-squares similarity ``dst ≈ s R src + t`` between corresponding points (Umeyama 1991).

    Minimises ``Σ w_i |dst_i - (s R src_i + t)|²`` in closed form from the SVD of the
    cross-covariance, with the reflection fix (``R`` is always a proper rotation).

    Parameters
    ----------
    src, dst : (N, 3) array
        Corresponding points, ``src[i] ↔ dst[i]``, any consistent units.
    with_scale : bool
        Estimate the scale ``s``; otherwise ``s = 1`` (rigid, Kabsch).
    weights : (N,) array, optional
        Non-negative weights (default: all 1).

    Returns
    -------
    Sim3
        Maps ``src`` to ``dst``.

    Raises
    ------
    FteError
        Fewer than 3 (positively weighted) points, non-finite input, or a degenerate
        configuration (collinear or coincident source or target points), where the rotation
        is not determined.
    """
    s = _as_points(src, "umeyama", "src")
    d = _as_points(dst, "umeyama", "dst")
    if len(s) != len(d):
        raise input_error("umeyama", "dst", f"has {len(d)} points, expected {len(s)} (one per src point)")
    if weights is None:
        w = np.ones(len(s))
    else:
        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (len(s),) or not np.all(np.isfinite(w)) or (w < 0).any():
            raise input_error("umeyama", "weights", f"expected {len(s)} finite non-negative numbers")
    if (w > 0).sum() < 3:
        raise input_error("umeyama", "src", f"has {int((w > 0).sum())} (weighted) points, expected at least 3")
    scale, rot, trans, degenerate = _umeyama_batch(s[None], d[None], w[None], with_scale)
    if degenerate[0]:
        raise input_error("umeyama", "src/dst",
                          "degenerate point configuration (collinear or coincident points): the rotation "
                          "is not determined; expected at least 3 non-collinear correspondences")
    return Sim3(float(scale[0]), rot[0], trans[0])


# --------------------------------------------------------------------------------------
# ICP
# --------------------------------------------------------------------------------------


def _apply_batch(scale, rot, trans, p):
    """(B,), (B,3,3), (B,3) applied to p (N,3) -> (B,N,3)."""
    return scale[:, None, None] * np.einsum("bij,nj->bni", rot, p) + trans[:, None, :]


def _select_pairs(d: np.ndarray, max_corr: float | None, trim_fraction: float,
                  robust_k: float | None) -> np.ndarray:
    """(B, N) distances -> (B, N) 0/1 weights of the pairs kept for the Umeyama step."""
    keep = np.isfinite(d)
    if max_corr is not None:
        keep &= d <= max_corr
    dm = np.where(keep, d, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows: handled as degenerate
        if trim_fraction > 0:
            thr = np.nanquantile(dm, 1.0 - trim_fraction, axis=1)
            keep &= d <= thr[:, None]
            dm = np.where(keep, d, np.nan)
        if robust_k is not None:
            med = np.nanmedian(dm, axis=1)
            mad = np.nanmedian(np.abs(dm - med[:, None]), axis=1)
            keep &= d <= (med + robust_k * _MAD_TO_SIGMA * mad)[:, None]
    return keep.astype(np.float64)


def _icp_batch(src, target, tree, scale, rot, trans, *, with_scale, iterations, tolerance,
               max_corr, trim_fraction, robust_k, workers):
    """Run point-to-point ICP from B starts at once.

    Returns scale, rot, trans, iterations done, converged (B,), failed (B,) (degenerate
    correspondences). Rows that converge or fail are frozen.
    """
    b, n = len(scale), len(src)
    m = len(target)
    active = np.ones(b, dtype=bool)
    converged = np.zeros(b, dtype=bool)
    failed = np.zeros(b, dtype=bool)
    it = 0
    bound = np.inf if max_corr is None else float(max_corr)
    cur = _apply_batch(scale, rot, trans, src)
    for it in range(1, iterations + 1):
        idx_act = np.flatnonzero(active)
        p = cur[idx_act]
        d, j = tree.query(p.reshape(-1, 3), k=1, distance_upper_bound=bound, workers=workers)
        d = d.reshape(len(idx_act), n)
        j = np.minimum(j, m - 1).reshape(len(idx_act), n)  # misses carry d = inf, weight 0
        w = _select_pairs(d, max_corr, trim_fraction, robust_k)
        q = target[j]
        s_new, r_new, t_new, degen = _umeyama_batch(np.broadcast_to(src, (len(idx_act), n, 3)), q, w,
                                                    with_scale, fixed_scale=scale[idx_act])
        failed[idx_act[degen]] = True
        ok = ~degen
        upd = idx_act[ok]
        new = _apply_batch(s_new[ok], r_new[ok], t_new[ok], src)
        # Scale-free step size: RMS point displacement relative to the RMS spread.
        step = np.sqrt(((new - cur[upd]) ** 2).sum(-1).mean(-1))
        spread = np.sqrt(((new - new.mean(axis=1, keepdims=True)) ** 2).sum(-1).mean(-1))
        scale[upd], rot[upd], trans[upd] = s_new[ok], r_new[ok], t_new[ok]
        cur[upd] = new
        done = step <= tolerance * np.maximum(spread, 1e-300)
        converged[upd[done]] = True
        active[idx_act[degen]] = False
        active[upd[done]] = False
        if not active.any():
            break
    return scale, rot, trans, it, converged, failed


class _Chart:
    """Coordinates for one refinement: ``x = [log s, rotvec(R R0^T), (s R c + t) / L]`` with
    ``c`` the source centroid and ``L`` the target's RMS spread, so every component is a
    comparable, unitless displacement (what Anderson mixing needs) and rotations stay far
    from the rotation-vector wrap at pi."""

    def __init__(self, src_centroid: np.ndarray, r0: np.ndarray, length: float):
        self.c, self.r0, self.L = src_centroid, r0, length

    def to_x(self, s: float, r: np.ndarray, t: np.ndarray) -> np.ndarray:
        rv = Rotation.from_matrix(r @ self.r0.T).as_rotvec()
        return np.concatenate([[math.log(s)], rv, (s * r @ self.c + t) / self.L])

    def from_x(self, x: np.ndarray):
        s = math.exp(float(x[0]))
        r = Rotation.from_rotvec(x[1:4]).as_matrix() @ self.r0
        return s, r, x[4:7] * self.L - s * r @ self.c


def _icp_refine(src, target, tree, start: Sim3, *, with_scale, iterations, tolerance, max_corr,
                trim_fraction, robust_k, workers, memory=None):
    """Point-to-point ICP from one start, with Anderson acceleration (Pavlov et al. 2018).

    Plain ICP is a fixed-point iteration ``x <- G(x)`` (pair, then solve) that converges
    linearly and slowly where the cloud can slide (planes, shallow curvature). Anderson
    mixing extrapolates from the last ``memory`` steps; a mixed point whose truncated
    squared residual is worse than the last plain point's is discarded for the plain step
    (and the history reset), so the safeguarded iteration never does worse than plain ICP
    by more than one extra query.

    Returns (Sim3, iterations, converged, last update (RMS point move), m). Raises FteError on
    degenerate correspondences.
    """
    m = len(target)
    memory = _AA_MEMORY if memory is None else memory
    bound = np.inf if max_corr is None else float(max_corr)
    length = float(np.sqrt(((target - target.mean(0)) ** 2).sum(1).mean())) or 1.0
    chart = _Chart(src.mean(0), start.rotation, length)
    fixed = np.array([start.scale])
    x = chart.to_x(start.scale, start.rotation, start.translation)
    hist_g: list[np.ndarray] = []
    hist_f: list[np.ndarray] = []
    tau = np.inf          # truncation of the residual used to compare iterates
    e_ref = np.inf        # residual at the last point a plain step was taken from
    g_ref = None          # that plain step
    mixed = False
    it = 0
    for it in range(1, iterations + 1):
        s, r, t = chart.from_x(x)
        cur = s * src @ r.T + t
        d, j = tree.query(cur, k=1, distance_upper_bound=bound, workers=workers)
        e = float(np.mean(np.minimum(d, tau) ** 2))
        if mixed and not e <= e_ref:
            # The extrapolated point is worse: take the plain step instead, forget the history.
            x, mixed = g_ref, False
            hist_g.clear()
            hist_f.clear()
            s, r, t = chart.from_x(x)
            cur = s * src @ r.T + t
            d, j = tree.query(cur, k=1, distance_upper_bound=bound, workers=workers)
        j = np.minimum(j, m - 1)  # misses carry d = inf, weight 0
        w = _select_pairs(d[None], max_corr, trim_fraction, robust_k)[0]
        kept = d[w > 0]
        s_new, r_new, t_new, degen = _umeyama_batch(src[None], target[j][None], w[None], with_scale,
                                                    fixed_scale=fixed)
        if degen[0]:
            raise input_error("icp", "source_points/target_points",
                              "correspondences became degenerate (fewer than 3 non-collinear pairs survive "
                              "the gates); loosen max_correspondence_m / trim_fraction or give an init")
        new = float(s_new[0]) * src @ r_new[0].T + t_new[0]
        step = float(np.sqrt(((new - cur) ** 2).sum(1).mean()))
        spread = float(np.sqrt(((new - new.mean(0)) ** 2).sum(1).mean()))
        g = chart.to_x(float(s_new[0]), r_new[0], t_new[0])
        if step <= tolerance * max(spread, 1e-300):
            return Sim3(float(s_new[0]), r_new[0], t_new[0]), it, True, step
        # Compare later iterates on the residual truncated at this iteration's gate.
        tau = float(kept.max()) if len(kept) else np.inf
        e_ref = float(np.mean(np.minimum(d, tau) ** 2))
        g_ref = g
        f = g - x
        hist_g.append(g)
        hist_f.append(f)
        if len(hist_f) > memory + 1:
            hist_g.pop(0)
            hist_f.pop(0)
        x, mixed = g, False
        if memory > 0 and len(hist_f) >= 2:
            df = np.diff(np.array(hist_f), axis=0).T  # (7, k)
            dg = np.diff(np.array(hist_g), axis=0).T
            # Small ridge term: the differences get nearly parallel as the iteration settles.
            a = df.T @ df
            gamma = np.linalg.solve(a + 1e-10 * (np.trace(a) + 1e-300) * np.eye(len(a)), df.T @ f)
            xa = g - dg @ gamma
            if np.all(np.isfinite(xa)) and np.linalg.norm(xa - g) < 10.0 * max(np.linalg.norm(f), 1e-300):
                x, mixed = xa, True
    s, r, t = chart.from_x(g_ref if g_ref is not None else x)
    return Sim3(s, r, t), it, False, step


def _signed_permutations() -> np.ndarray:
    """The 24 proper signed permutation matrices (the rotation group of the cube), (24, 3, 3)."""
    mats = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for sx in (1, -1):
            for sy in (1, -1):
                for sz in (1, -1):
                    p = np.zeros((3, 3))
                    p[0, perm[0]], p[1, perm[1]], p[2, perm[2]] = sx, sy, sz
                    if np.linalg.det(p) > 0:
                        mats.append(p)
    return np.array(mats)


def _pca_frame(p: np.ndarray, where: str):
    mu = p.mean(axis=0)
    x = p - mu
    cov = x.T @ x / len(p)
    evals, evecs = np.linalg.eigh(cov)  # ascending
    if not evals[1] > _DEGENERATE_RTOL * max(evals[2], 1e-300):
        raise input_error("icp", where, "points are collinear or coincident; expected a 3D point cloud")
    return mu, evecs, float(np.sqrt(max(evals.sum(), 0.0)))


def _trimmed_rms(d: np.ndarray, keep: float = 0.8) -> np.ndarray:
    """RMS of the smallest ``keep`` share of each row of (B, N) distances."""
    k = max(1, int(math.ceil(keep * d.shape[1])))
    part = np.partition(d, k - 1, axis=1)[:, :k]
    return np.sqrt((part ** 2).mean(axis=1))


def _coarse_init(src, target, tree, rng, *, with_scale, trim_fraction, n_points, iterations,
                 workers) -> Sim3:
    """Pick a start from the principal-axis frames: 24 proper axis permutations + identity.

    Each candidate maps the source centroid to the target centroid (and, with scale, matches
    the RMS spreads) and is refined by ICP on a subsample; the one with the lowest symmetric
    trimmed RMS distance (source→target and target→source, the best 80% of each) wins.
    """
    mu_s, e_s, spread_s = _pca_frame(src, "source_points")
    mu_t, e_t, spread_t = _pca_frame(target, "target_points")
    s0 = spread_t / spread_s if with_scale else 1.0
    perms = _signed_permutations()
    # Eigenvector columns may have either handedness; make them proper frames.
    e_s = e_s * np.array([1.0, 1.0, np.sign(np.linalg.det(e_s))])
    e_t = e_t * np.array([1.0, 1.0, np.sign(np.linalg.det(e_t))])
    rots = np.concatenate([np.einsum("ij,bjk,lk->bil", e_t, perms, e_s), np.eye(3)[None]])
    b = len(rots)
    scale = np.full(b, s0)
    trans = mu_t - s0 * np.einsum("bij,j->bi", rots, mu_s)
    sub_s = src[rng.choice(len(src), n_points, replace=False)] if len(src) > n_points else src
    sub_t = target[rng.choice(len(target), n_points, replace=False)] if len(target) > n_points else target
    # Far-off candidates make nearest-neighbour queries slow; a thinner target tree is
    # enough to rank them.
    n_tree = 10 * n_points
    if len(target) > n_tree:
        target = target[rng.choice(len(target), n_tree, replace=False)]
        tree = cKDTree(target)
    # Successive halving: every candidate gets a quarter of the iterations, the best few
    # the rest (a candidate must be near convergence for its score to mean much). A robust
    # gate, not a metric one: wrong candidates start far off and a hard gate would starve
    # them of pairs before they can be compared.
    first = max(1, iterations // 4)
    score = np.full(len(scale), np.inf)  # set by the first round, used to pick in the second
    for rnd, n_it in enumerate((first, iterations - first)):
        if rnd == 1:
            pick = np.argsort(score)[:_COARSE_KEEP]
            pick = pick[np.isfinite(score[pick])]
            scale, rots, trans = scale[pick], rots[pick], trans[pick]
        if n_it > 0:
            scale, rots, trans, _, _, failed = _icp_batch(
                sub_s, target, tree, scale, rots, trans, with_scale=with_scale, iterations=n_it,
                tolerance=0.0, max_corr=None, trim_fraction=trim_fraction, robust_k=_COARSE_K,
                workers=workers)
        else:
            failed = np.zeros(len(scale), dtype=bool)
        score = _coarse_score(sub_s, sub_t, tree, scale, rots, trans, workers)
        score[failed] = np.inf
        if not np.isfinite(score).any():
            raise input_error("icp", "source_points/target_points",
                              "coarse alignment failed for every start (degenerate correspondences)")
    best = int(np.argmin(score))
    return Sim3(float(scale[best]), rots[best], trans[best])


def _coarse_score(sub_s, sub_t, tree, scale, rots, trans, workers) -> np.ndarray:
    """Symmetric trimmed RMS distance (source→target + target→source) per candidate, (B,)."""
    b = len(scale)
    moved = _apply_batch(scale, rots, trans, sub_s)
    d_st = tree.query(moved.reshape(-1, 3), k=1, workers=workers)[0].reshape(b, -1)
    d_ts = np.empty((b, len(sub_t)))
    for i in range(b):  # one small tree per candidate (25 at most), not a loop over points
        d_ts[i] = cKDTree(moved[i]).query(sub_t, k=1, workers=workers)[0]
    score = _trimmed_rms(d_st) + _trimmed_rms(d_ts)
    return np.where(np.isfinite(score), score, np.inf)


def _small_gicp_refine(src, target, init: Sim3, *, max_corr, max_iterations, tolerance,
                       workers) -> tuple[Sim3, int, bool]:
    try:
        import small_gicp
    except ImportError:
        raise input_error("icp", "method", "'small_gicp' needs the small_gicp package "
                                           "(pip install small_gicp); expected method='kdtree' otherwise") from None
    threads = (os.cpu_count() or 1) if workers == -1 else max(1, int(workers))
    # small_gicp is rigid: pre-scale the source by the (fixed) initial scale.
    scaled = np.ascontiguousarray(init.scale * src)
    tgt = small_gicp.PointCloud(np.ascontiguousarray(target))
    ttree = small_gicp.KdTree(tgt, num_threads=threads)
    small_gicp.estimate_covariances(tgt, ttree, num_neighbors=20, num_threads=threads)
    srcc = small_gicp.PointCloud(scaled)
    small_gicp.estimate_covariances(srcc, num_neighbors=20, num_threads=threads)
    t0 = np.eye(4)
    t0[:3, :3] = init.rotation
    t0[:3, 3] = init.translation
    spread = float(np.sqrt(((target - target.mean(0)) ** 2).sum(1).mean()))
    res = small_gicp.align(
        tgt, srcc, ttree, init_T_target_source=t0, registration_type="GICP",
        max_correspondence_distance=float(max_corr) if max_corr is not None else 0.05 * spread,
        num_threads=threads, max_iterations=int(max_iterations),
        rotation_epsilon=max(tolerance, 1e-12), translation_epsilon=max(tolerance * spread, 1e-12))
    t = np.asarray(res.T_target_source)
    return Sim3(init.scale, t[:3, :3], t[:3, 3]), int(res.iterations), bool(res.converged)


def icp(
    source_points: np.ndarray,
    target_points: np.ndarray,
    *,
    init: Sim3 | None = None,
    with_scale: bool = False,
    max_iterations: int = 50,
    tolerance: float = 1e-6,
    max_correspondence_m: float | None = None,
    trim_fraction: float = 0.0,
    robust_k: float | None = 3.0,
    subsample: int | None = 50_000,
    inlier_m: float | None = None,
    poor_rmse_m: float = POOR_RMSE_M,
    poor_inlier_fraction: float = POOR_INLIER_FRACTION,
    method: Literal["kdtree", "small_gicp"] = "kdtree",
    coarse_iterations: int = 40,
    coarse_points: int = 1000,
    seed: int = 0,
    workers: int = -1,
) -> AlignResult:
    """Register ``source_points`` to ``target_points`` by point-to-point ICP.

    Each iteration pairs every source point (moved by the current estimate) with its
    nearest target point (scipy ``cKDTree``), drops outlying pairs and solves the pairs in
    closed form (:func:`umeyama`). The kept pairs are those within ``max_correspondence_m``
    (if given), then the best ``1 - trim_fraction`` of them (Trimmed ICP), then those within
    ``median + robust_k * 1.4826 * MAD`` of the current distances (if ``robust_k``; an
    adaptive gate that follows the residuals down as the fit improves). The iteration is
    Anderson-accelerated with a safeguard (a mixed step that raises the residual is
    replaced by the plain one), which saves about a quarter of the iterations, more where
    the cloud slides along planes.

    Parameters
    ----------
    source_points : (N, 3) array
        Points in the source (scene / capture) frame, any units.
    target_points : (M, 3) array
        Points in the target (robot base) frame, m.
    init : Sim3, optional
        Starting source→target transform. Default: a coarse search — centroids matched,
        principal axes matched under each of the 24 proper axis permutations (plus the
        identity rotation), scale from the ratio of RMS spreads when ``with_scale``; each
        candidate gets ``coarse_iterations // 4`` ICP iterations on ``coarse_points`` points,
        the best 5 (symmetric trimmed RMS distance) the rest of ``coarse_iterations``, and
        the best of those is refined (a 3-sigma adaptive gate and ``trim_fraction`` apply
        during the search). Pass ``Sim3.identity()`` to start from the identity. With
        ``with_scale=False`` the init's scale is kept fixed. The coarse search assumes both
        clouds cover roughly the same part of the scene (their centroids and spreads
        correspond); otherwise give an ``init`` (module docstring, "Limits").
    with_scale : bool
        Estimate a similarity (scale too) rather than a rigid transform.
    max_iterations : int
        Refinement iterations at most, in total over the coarse-to-fine levels (the
        refinement converges first on nested random subsets of 2000+ points, x4 apart, then
        on all ``subsample`` points; the last level keeps up to 5 of the budget).
    tolerance : float
        Converged when an update moves the source points by less than ``tolerance`` times
        their RMS spread (RMS displacement; scale-free).
    max_correspondence_m : float, optional
        Hard gate on pair distance, m (target frame). Also the default ``inlier_m``.
    trim_fraction : float, 0 <= f < 1
        Share of the worst pairs dropped each iteration (set it to about the expected
        non-overlapping share of the source).
    robust_k : float or None
        Adaptive gate width in robust standard deviations; None turns it off.
    subsample : int or None
        Use at most this many source points (random, reproducible from ``seed``); the
        target is used whole (one tree build).
    inlier_m : float, optional
        Distance, m, within which a source point counts as an inlier for the reported
        ``rmse_m`` / ``inlier_fraction``; default ``max_correspondence_m`` or
        :data:`DEFAULT_INLIER_M`.
    poor_rmse_m, poor_inlier_fraction : float
        Thresholds for ``AlignResult.poor`` (module docstring).
    method : {"kdtree", "small_gicp"}
        ``"kdtree"`` (default): the ICP above. ``"small_gicp"``: the same start, then a rigid
        GICP refinement by the small_gicp package (rigid only: ``with_scale`` must be False;
        the init's scale is kept; pair gate ``max_correspondence_m`` or 5% of the target's
        RMS spread).
    coarse_iterations, coarse_points : int
        Effort of the coarse search.
    seed : int
        Seeds the subsampling.
    workers : int
        Threads for the nearest-neighbour queries (-1: all cores).

    Returns
    -------
    AlignResult
        ``transform`` maps source → target.

    Raises
    ------
    FteError
        Bad arrays (shape, NaN, fewer than 3 points, collinear clouds), bad options, or
        correspondences that became degenerate during the refinement.
    """
    src_all = _as_points(source_points, "icp", "source_points", 3)
    target = _as_points(target_points, "icp", "target_points", 3)
    if method not in ("kdtree", "small_gicp"):
        raise input_error("icp", "method", f"expected 'kdtree' or 'small_gicp', got {method!r}")
    if method == "small_gicp" and with_scale:
        raise input_error("icp", "with_scale", "small_gicp estimates rigid transforms only; use "
                                               "method='kdtree' to estimate a scale")
    if not 0.0 <= trim_fraction < 1.0:
        raise input_error("icp", "trim_fraction", f"expected 0 <= trim_fraction < 1, got {trim_fraction!r}")
    if robust_k is not None and not robust_k > 0:
        raise input_error("icp", "robust_k", f"expected a positive number or None, got {robust_k!r}")
    if max_correspondence_m is not None and not max_correspondence_m > 0:
        raise input_error("icp", "max_correspondence_m", f"expected > 0 or None, got {max_correspondence_m!r}")
    if inlier_m is None:
        inlier_m = DEFAULT_INLIER_M if max_correspondence_m is None else float(max_correspondence_m)
    if not inlier_m > 0:
        raise input_error("icp", "inlier_m", f"expected > 0, got {inlier_m!r}")
    if int(max_iterations) < 1:
        raise input_error("icp", "max_iterations", f"expected >= 1, got {max_iterations!r}")
    if not tolerance >= 0:
        raise input_error("icp", "tolerance", f"expected >= 0, got {tolerance!r}")
    if init is not None and not isinstance(init, Sim3):
        raise input_error("icp", "init", f"expected a Sim3 or None, got {type(init).__name__}")
    if subsample is not None and int(subsample) < 3:
        raise input_error("icp", "subsample", f"expected >= 3 or None, got {subsample!r}")

    _pca_frame(src_all, "source_points")  # collinear / coincident clouds fix no rotation
    _pca_frame(target, "target_points")
    rng = np.random.default_rng(seed)
    if subsample is not None and len(src_all) > int(subsample):
        src = src_all[np.sort(rng.choice(len(src_all), int(subsample), replace=False))]
    else:
        src = src_all
    tree = cKDTree(target)

    if init is None:
        start = _coarse_init(src, target, tree, rng, with_scale=with_scale, trim_fraction=trim_fraction,
                             n_points=int(coarse_points), iterations=int(coarse_iterations), workers=workers)
    else:
        start = init

    if method == "small_gicp":
        last = float("nan")
        transform, iters, conv = _small_gicp_refine(src, target, start, max_corr=max_correspondence_m,
                                                    max_iterations=max_iterations, tolerance=tolerance,
                                                    workers=workers)
    else:
        # Coarse to fine: converge on nested random subsets (x4 apart, >= 2000 points) before
        # the full set, so most iterations are cheap; the final level sets the answer.
        order = rng.permutation(len(src))
        sizes = [len(src)]
        while sizes[0] // 4 >= 2000:
            sizes.insert(0, sizes[0] // 4)
        # The total stays within max_iterations; the final level keeps a reserve of it.
        total = int(max_iterations)
        reserve = max(1, min(5, total // 2))
        iters, transform, conv, last = 0, start, False, float("nan")
        for level, k in enumerate(sizes):
            final = level == len(sizes) - 1
            budget = total - iters if final else total - reserve - iters
            if budget <= 0:
                continue
            transform, it, conv, last = _icp_refine(
                src[order[:k]], target, tree, transform, with_scale=with_scale, iterations=budget,
                tolerance=float(tolerance), max_corr=max_correspondence_m, trim_fraction=float(trim_fraction),
                robust_k=robust_k, workers=workers)
            iters += it

    d, _ = tree.query(transform.apply(src), k=1, workers=workers)
    inl = d <= inlier_m
    frac = float(inl.mean())
    rmse = float(np.sqrt((d[inl] ** 2).mean())) if inl.any() else float("inf")
    reasons = []
    if not rmse <= poor_rmse_m:
        reasons.append(f"rmse {rmse * 1e3:.2f} mm > {poor_rmse_m * 1e3:.2f} mm")
    if frac < poor_inlier_fraction:
        reasons.append(f"inlier fraction {frac:.3f} < {poor_inlier_fraction:.3f}")
    return AlignResult(
        transform=transform, rmse_m=rmse, inlier_fraction=frac, iterations=int(iters), converged=conv,
        last_step_m=float(last),
        quality="good" if not reasons else "poor: " + "; ".join(reasons), poor=bool(reasons),
        inlier_m=float(inlier_m), init=start, n_source=len(src), n_target=len(target),
    )
