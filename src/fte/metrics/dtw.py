r"""The paper's DTW metrics of position and orientation, and the time normalisation they use.

Everything here compares a synthesized demonstration with the expert one it came from.

Time normalisation
------------------
Trajectories of different durations are compared on normalised time ``s in [0, 1]``: by sample
index, ``s_k = k / (T - 1)``, or by timestamps, ``s_k = (t_k - t_0) / (t_{T-1} - t_0)``. They are
resampled on ``n`` uniform values ``s_i = i / (n - 1)``: positions linearly, orientations by
spherical linear interpolation (:func:`resample_positions`, :func:`resample_quats`).

Dynamic time warping
--------------------
For sequences ``a_0..a_{n-1}`` and ``b_0..b_{m-1}`` and a ground cost ``c(i, j)``, a *warping
path* is a sequence of index pairs ``p_1 = (0, 0), ..., p_K = (n-1, m-1)`` in which each step
advances ``i``, ``j`` or both by one. Its cost is ``C(p) = sum_k c(p_k)`` and its length ``K``
(the number of matched pairs, ``max(n, m) <= K <= n + m - 1``). The DTW value reported is

.. math::

    \mathrm{DTW}(a, b) = \frac{C(p^*)}{K(p^*)}, \qquad
    p^* = \operatorname{lexmin}_{p} \big(C(p), K(p)\big),

the mean ground cost along the optimal path, where among paths of equal minimal cost the one
with the fewest steps is taken (so the value is defined whatever the tie-breaking). The dynamic
programme carries the pair ``(D, L)`` (accumulated cost, number of steps) and takes the
lexicographic minimum over the three predecessors; because adding ``(c(i, j), 1)`` preserves
the lexicographic order this is exactly ``p^*``:

.. math::

    (D, L)_{i,j} = (c(i, j), 1) + \operatorname{lexmin}\{(D, L)_{i-1,j-1}, (D, L)_{i-1,j},
    (D, L)_{i,j-1}\}, \qquad (D, L)_{0,0} = (c(0, 0), 1).

Ground costs: Euclidean distance ``|a_i - b_j|`` (m) for positions; the geodesic angle
``2 arccos |q_i . q_j|`` (rad) for unit quaternions, evaluated as the equal but
well-conditioned ``4 arcsin(|q_i - s q_j| / 2)`` with ``s = sign(q_i . q_j)``.

Sakoe-Chiba band: with ``band = f`` only cells with ``|i - j| <= w`` are allowed, where
``w = max(ceil(f * max(n, m)), |n - m|)``; the widening to ``|n - m|`` keeps the end cell
reachable. ``band=None`` is unconstrained.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation, Slerp

from ..errors import input_error
from ..rotations import fix_quat_signs
from ._checks import _check_n, _seq, _times, _times_csr, _to_csr, _unit_quats

__all__ = [
    "resample_positions",
    "resample_quats",
    "dtw_position",
    "dtw_orientation",
    "dtw_position_batch",
    "dtw_orientation_batch",
    "dtw_joints_batch",
    "dtw_path",
]

#: Ground-cost kinds of the DTW kernels.
_EUCLIDEAN = 0
_GEODESIC = 1
_KINDS = {"position": _EUCLIDEAN, "orientation": _GEODESIC}


def _band_frac(band: float | None, where: str) -> float:
    """The band fraction for the kernels: -1 means unconstrained."""
    if band is None:
        return -1.0
    b = float(band)
    if not (0.0 <= b <= 1.0):
        raise input_error(where, "band", f"expected a fraction in [0, 1] or None, got {band!r}")
    return b


def _norm_time(length: int, t: np.ndarray | None) -> np.ndarray:
    """Normalised time ``s in [0, 1]`` of a sequence (index based when ``t`` is None)."""
    if length == 1:
        return np.zeros(1)
    if t is None:
        return np.arange(length) / (length - 1.0)
    return (t - t[0]) / (t[-1] - t[0])


# --------------------------------------------------------------------------------------------
# Time normalisation
# --------------------------------------------------------------------------------------------


def resample_positions(pos: ArrayLike, n: int, t: ArrayLike | None = None) -> np.ndarray:
    """Resample a position sequence on ``n`` uniform values of normalised time.

    Normalised time is ``s_k = k / (T - 1)`` (by sample index) or, when ``t`` is given,
    ``s_k = (t_k - t_0) / (t_{T-1} - t_0)``. The output is the piecewise-linear interpolant
    evaluated at ``s_i = i / (n - 1)``, so its first and last samples are the input's.

    Parameters
    ----------
    pos : (T, 3) array, m
        Positions, any frame.
    n : int
        Number of output samples (>= 1; ``n = 1`` gives the first sample).
    t : (T,) array, s, optional
        Strictly increasing timestamps.

    Returns
    -------
    (n, 3) array, m
    """
    return _resample_linear(pos, 3, n, t, "resample_positions", "pos")


def _resample_linear(seq, dim: int, n, t, where: str, field: str) -> np.ndarray:
    # Piecewise-linear resampling of a (T, dim) sequence on n values of normalised time.
    p = _seq(seq, dim, where, field)
    n = _check_n(n, where)
    s = _norm_time(len(p), _times(t, len(p), where, "t"))
    if len(p) == 1:
        return np.repeat(p, n, axis=0)
    grid = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    return np.stack([np.interp(grid, s, p[:, d]) for d in range(dim)], axis=1)


def resample_quats(quat_xyzw: ArrayLike, n: int, t: ArrayLike | None = None) -> np.ndarray:
    """Resample an orientation sequence on ``n`` uniform values of normalised time, by slerp.

    Same normalised time as :func:`resample_positions`; between two samples the orientation is
    interpolated along the shortest geodesic (:class:`scipy.spatial.transform.Slerp`).

    Parameters
    ----------
    quat_xyzw : (T, 4) array
        Orientations, scalar-last (renormalised here).
    n : int
        Number of output samples.
    t : (T,) array, s, optional
        Strictly increasing timestamps.

    Returns
    -------
    (n, 4) array, xyzw, unit and sign-continuous.
    """
    where = "resample_quats"
    q = _unit_quats(_seq(quat_xyzw, 4, where, "quat_xyzw"), where, "quat_xyzw")
    n = _check_n(n, where)
    s = _norm_time(len(q), _times(t, len(q), where, "t"))
    if len(q) == 1:
        return np.repeat(q, n, axis=0)
    grid = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    out = Slerp(s, Rotation.from_quat(q))(grid).as_quat()
    return fix_quat_signs(out)[0]


# Batched resampling over a ragged batch stored as CSR: ``flat (sum T_k, D)`` and
# ``offsets (N + 1,)``. The interval search is a numba kernel; the interpolation is one array op.


@nb.njit(cache=True)
def _interval_search(s, offsets, grid):
    """For each sequence k and grid value g: global index i of the interval s[i] <= g <= s[i+1]
    (clamped inside the sequence) and the fraction along it.

    ``s`` (sum T_k,) float64: normalised time of every sample of a CSR batch (increasing within
    each sequence); ``offsets`` (N + 1,) int64: sequence k is ``s[offsets[k]:offsets[k + 1]]``;
    ``grid`` (G,) float64: normalised times to look up. Returns ``idx0, idx1`` (N, G) int64
    (global sample indices, equal for a one-sample sequence) and ``frac`` (N, G) float64 in [0, 1].
    """
    nseq = offsets.shape[0] - 1
    ng = grid.shape[0]
    idx0 = np.empty((nseq, ng), np.int64)
    idx1 = np.empty((nseq, ng), np.int64)
    frac = np.zeros((nseq, ng))
    for k in range(nseq):
        lo = offsets[k]
        hi = offsets[k + 1] - 1  # last sample
        i = lo
        for g in range(ng):
            if hi == lo:
                idx0[k, g] = lo
                idx1[k, g] = lo
                continue
            while i < hi - 1 and s[i + 1] < grid[g]:
                i += 1
            idx0[k, g] = i
            idx1[k, g] = i + 1
            f = (grid[g] - s[i]) / (s[i + 1] - s[i])
            frac[k, g] = min(max(f, 0.0), 1.0)
    return idx0, idx1, frac


def _flat_norm_time(lens: np.ndarray, offsets: np.ndarray, t_flat: np.ndarray | None) -> np.ndarray:
    starts = np.repeat(offsets[:-1], lens)
    if t_flat is None:
        local = np.arange(offsets[-1]) - starts
        denom = np.repeat(np.maximum(lens - 1, 1), lens).astype(np.float64)
        return local / denom
    t0 = t_flat[offsets[:-1]]
    t1 = t_flat[offsets[1:] - 1]
    span = np.where(lens > 1, t1 - t0, 1.0)
    return (t_flat - np.repeat(t0, lens)) / np.repeat(span, lens)


def _resample_batch(flat: np.ndarray, offsets: np.ndarray, s: np.ndarray, n: int, quats: bool) -> np.ndarray:
    """Resample every sequence of a CSR batch on ``n`` uniform normalised times -> (N, n, D)."""
    grid = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    i0, i1, f = _interval_search(s, offsets, grid)
    nseq = len(offsets) - 1
    if not quats:
        return flat[i0] * (1.0 - f[..., None]) + flat[i1] * f[..., None]
    # The slerp of scipy's Slerp, vectorised over all sequences: q0 exp(f log(q0^-1 q1)).
    r0 = Rotation.from_quat(flat[i0.ravel()])
    r1 = Rotation.from_quat(flat[i1.ravel()])
    delta = (r0.inv() * r1).as_rotvec()
    q = (r0 * Rotation.from_rotvec(delta * f.reshape(-1, 1))).as_quat().reshape(nseq, len(grid), 4)
    dots = np.einsum("ntj,ntj->nt", q[:, 1:], q[:, :-1])
    sign = np.where(np.cumsum(dots < 0, axis=1) % 2 == 1, -1.0, 1.0)
    q[:, 1:] *= sign[..., None]
    return q


def _prepare_batch(seqs, t, dim, n_samples, where, field, quats):
    """Validate, (optionally) resample, and return a CSR batch."""
    flat, offsets = _to_csr(seqs, dim, where, field)
    if quats:
        flat = _unit_quats(flat, where, field)
    t_flat = _times_csr(t, offsets, where, "t_demos")
    if n_samples is None:
        return flat, offsets
    lens = np.diff(offsets)
    s = _flat_norm_time(lens, offsets, t_flat)
    out = _resample_batch(flat, offsets, s, n_samples, quats)
    nseq = len(offsets) - 1
    return np.ascontiguousarray(out.reshape(nseq * n_samples, dim)), np.arange(nseq + 1, dtype=np.int64) * n_samples


# --------------------------------------------------------------------------------------------
# DTW kernels
# --------------------------------------------------------------------------------------------


@nb.njit(cache=True, inline="always")
def _ground_cost(a, i, b, j, kind):
    """Ground cost ``c(i, j)`` between ``a[i]`` and ``b[j]`` (module docstring).

    ``a`` (n, D), ``b`` (m, D) float64: positions (m, any common frame) for ``kind = 0``
    (Euclidean distance, m) or unit xyzw quaternions (D = 4) for ``kind = 1`` (geodesic angle,
    rad).
    """
    if kind == 0:
        acc = 0.0
        for d in range(a.shape[1]):
            x = a[i, d] - b[j, d]
            acc += x * x
        return np.sqrt(acc)
    # 2 arccos|q1.q2| = 4 asin(|q1 - s q2| / 2), s = sign(q1.q2): exact for unit quaternions
    # and well conditioned near 0, where arccos loses half the digits (|q1 - s q2| <= sqrt 2).
    dot = 0.0
    for d in range(4):
        dot += a[i, d] * b[j, d]
    sg = 1.0 if dot >= 0.0 else -1.0
    dm = 0.0
    for d in range(4):
        x = a[i, d] - sg * b[j, d]
        dm += x * x
    return 4.0 * np.arcsin(min(0.5 * np.sqrt(dm), 1.0))


@nb.njit(cache=True)
def _band_width(n, m, frac):
    """Half-width ``w`` of the Sakoe-Chiba band (|i - j| <= w), -1 when unconstrained.

    ``n, m`` the sequence lengths; ``frac`` the band as a fraction of ``max(n, m)`` (< 0: none).
    """
    if frac < 0.0:
        return -1
    w = int(np.ceil(frac * max(n, m)))
    return max(w, abs(n - m))


@nb.njit(cache=True)
def _dtw_core(a, b, kind, w):
    """Optimal (cost, steps) of the lexicographic DTW; two rolling rows, O(m) memory.

    ``a`` (n, D), ``b`` (m, D) float64 as in :func:`_ground_cost`; ``kind`` the ground cost;
    ``w`` the band half-width (-1: none). Returns the accumulated cost ``C(p*)`` (m or rad) and
    the number of steps ``K(p*)`` of the optimal path.
    """
    n = a.shape[0]
    m = b.shape[0]
    inf = np.inf
    prev_d = np.full(m, inf)
    cur_d = np.full(m, inf)
    prev_l = np.zeros(m, np.int64)
    cur_l = np.zeros(m, np.int64)
    for i in range(n):
        if w < 0:
            jlo = 0
            jhi = m - 1
        else:
            jlo = max(0, i - w)
            jhi = min(m - 1, i + w)
        cur_d[:] = inf
        for j in range(jlo, jhi + 1):
            c = _ground_cost(a, i, b, j, kind)
            if i == 0 and j == 0:
                cur_d[j] = c
                cur_l[j] = 1
                continue
            best = inf
            bl = 0
            if i > 0 and j > 0:
                best = prev_d[j - 1]
                bl = prev_l[j - 1]
            if i > 0:
                d = prev_d[j]
                if d < best or (d == best and prev_l[j] < bl):
                    best = d
                    bl = prev_l[j]
            if j > 0:
                d = cur_d[j - 1]
                if d < best or (d == best and cur_l[j - 1] < bl):
                    best = d
                    bl = cur_l[j - 1]
            cur_d[j] = best + c
            cur_l[j] = bl + 1
        prev_d, cur_d = cur_d, prev_d
        prev_l, cur_l = cur_l, prev_l
    return prev_d[m - 1], prev_l[m - 1]


@nb.njit(cache=True)
def _dtw_single(a, b, kind, frac):
    """DTW value ``C(p*) / K(p*)`` (m or rad) of two sequences; arguments as :func:`_dtw_core`,
    with the band given as a fraction ``frac`` (:func:`_band_width`)."""
    w = _band_width(a.shape[0], b.shape[0], frac)
    cost, steps = _dtw_core(a, b, kind, w)
    return cost / steps


@nb.njit(parallel=True, cache=True)
def _dtw_batch_kernel(a, flat, offsets, kind, frac):
    """DTW value of ``a`` against every sequence of a CSR batch, in parallel.

    ``a`` (n, D) float64 the expert (positions m or unit xyzw quaternions); ``flat``
    (sum T_k, D) float64 the demos' samples, same kind; ``offsets`` (N + 1,) int64: demo k is
    ``flat[offsets[k]:offsets[k + 1]]``; ``kind``, ``frac`` as in :func:`_dtw_single`.
    Returns (N,) float64, m or rad.
    """
    nseq = offsets.shape[0] - 1
    out = np.empty(nseq)
    for k in nb.prange(nseq):
        b = flat[offsets[k]:offsets[k + 1]]
        w = _band_width(a.shape[0], b.shape[0], frac)
        cost, steps = _dtw_core(a, b, kind, w)
        out[k] = cost / steps
    return out


@nb.njit(cache=True)
def _dtw_path_kernel(a, b, kind, w):
    """Full (D, L) tables with back-pointers (0 diag, 1 up = i-1, 2 left = j-1); the path.

    Arguments as :func:`_dtw_core`. Returns ``path`` (K, 2) int64, the index pairs ``(i, j)``
    from (0, 0) to (n - 1, m - 1), and the DTW value ``C / K`` (m or rad).
    """
    n = a.shape[0]
    m = b.shape[0]
    inf = np.inf
    dd = np.full((n, m), inf)
    ll = np.zeros((n, m), np.int64)
    ptr = np.full((n, m), -1, np.int8)
    for i in range(n):
        if w < 0:
            jlo = 0
            jhi = m - 1
        else:
            jlo = max(0, i - w)
            jhi = min(m - 1, i + w)
        for j in range(jlo, jhi + 1):
            c = _ground_cost(a, i, b, j, kind)
            if i == 0 and j == 0:
                dd[i, j] = c
                ll[i, j] = 1
                continue
            best = inf
            bl = 0
            bp = -1
            if i > 0 and j > 0:
                best = dd[i - 1, j - 1]
                bl = ll[i - 1, j - 1]
                bp = 0
            if i > 0:
                d = dd[i - 1, j]
                if d < best or (d == best and ll[i - 1, j] < bl):
                    best = d
                    bl = ll[i - 1, j]
                    bp = 1
            if j > 0:
                d = dd[i, j - 1]
                if d < best or (d == best and ll[i, j - 1] < bl):
                    best = d
                    bl = ll[i, j - 1]
                    bp = 2
            dd[i, j] = best + c
            ll[i, j] = bl + 1
            ptr[i, j] = bp
    steps = ll[n - 1, m - 1]
    path = np.empty((steps, 2), np.int64)
    i = n - 1
    j = m - 1
    for k in range(steps - 1, -1, -1):
        path[k, 0] = i
        path[k, 1] = j
        p = ptr[i, j]
        if p == 0:
            i -= 1
            j -= 1
        elif p == 1:
            i -= 1
        elif p == 2:
            j -= 1
    return path, dd[n - 1, m - 1] / steps


# --------------------------------------------------------------------------------------------
# DTW public API
# --------------------------------------------------------------------------------------------


def _prep_pair(a, b, kind, n_samples, t_a, t_b, where):
    n = _check_n(n_samples, where)
    if kind == _EUCLIDEAN:
        x = _seq(a, 3, where, "a")
        y = _seq(b, 3, where, "b")
        ta = _times(t_a, len(x), where, "t_a")
        tb = _times(t_b, len(y), where, "t_b")
        if n is not None:
            x = resample_positions(x, n, ta)
            y = resample_positions(y, n, tb)
    else:
        x = _unit_quats(_seq(a, 4, where, "qa_xyzw"), where, "qa_xyzw")
        y = _unit_quats(_seq(b, 4, where, "qb_xyzw"), where, "qb_xyzw")
        ta = _times(t_a, len(x), where, "t_a")
        tb = _times(t_b, len(y), where, "t_b")
        if n is not None:
            x = resample_quats(x, n, ta)
            y = resample_quats(y, n, tb)
    return np.ascontiguousarray(x), np.ascontiguousarray(y)


def dtw_position(
    a: ArrayLike,
    b: ArrayLike,
    *,
    n_samples: int | None = 200,
    band: float | None = None,
    t_a: ArrayLike | None = None,
    t_b: ArrayLike | None = None,
) -> float:
    """DTW between two position trajectories: mean Euclidean distance along the optimal path.

    Both are first resampled on ``n_samples`` uniform values of normalised time (see
    :func:`resample_positions`); then the value is ``C(p*) / K(p*)`` of the module docstring
    with ``c(i, j) = |a_i - b_j|``.

    Parameters
    ----------
    a, b : (T, 3) and (T', 3) arrays, m, same frame
    n_samples : int or None
        Resample both to this many samples; None compares the samples as given.
    band : float in [0, 1] or None
        Sakoe-Chiba half-width as a fraction of ``max(n, m)``, widened to ``|n - m|``.
    t_a, t_b : (T,) and (T',) arrays, s, optional
        Timestamps for time normalisation (else by sample index). Ignored if ``n_samples`` is None.

    Returns
    -------
    float, m
    """
    x, y = _prep_pair(a, b, _EUCLIDEAN, n_samples, t_a, t_b, "dtw_position")
    return float(_dtw_single(x, y, _EUCLIDEAN, _band_frac(band, "dtw_position")))


def dtw_orientation(
    qa_xyzw: ArrayLike,
    qb_xyzw: ArrayLike,
    *,
    n_samples: int | None = 200,
    band: float | None = None,
    t_a: ArrayLike | None = None,
    t_b: ArrayLike | None = None,
) -> float:
    """DTW between two orientation trajectories: mean geodesic angle along the optimal path.

    As :func:`dtw_position` with ``c(i, j) = 2 arccos |q_i . q_j|`` (rad), the rotation angle of
    ``q_i^-1 q_j`` (insensitive to quaternion sign). Resampling is by slerp (:func:`resample_quats`).

    Parameters
    ----------
    qa_xyzw, qb_xyzw : (T, 4) and (T', 4) arrays, scalar-last (renormalised here)
    n_samples, band, t_a, t_b
        As in :func:`dtw_position`.

    Returns
    -------
    float, rad
    """
    x, y = _prep_pair(qa_xyzw, qb_xyzw, _GEODESIC, n_samples, t_a, t_b, "dtw_orientation")
    return float(_dtw_single(x, y, _GEODESIC, _band_frac(band, "dtw_orientation")))


def _dtw_batch(expert, demos, kind, n_samples, band, t_expert, t_demos, where, dim=None):
    # dim: columns of a Euclidean sequence (3 for positions, J for joints); quaternions have 4.
    n = _check_n(n_samples, where)
    frac = _band_frac(band, where)
    quats = kind == _GEODESIC
    dim = 4 if quats else (3 if dim is None else dim)
    e = _seq(expert, dim, where, "expert")
    if quats:
        e = _unit_quats(e, where, "expert")
    te = _times(t_expert, len(e), where, "t_expert")
    if n is not None:
        e = resample_quats(e, n, te) if quats else _resample_linear(e, dim, n, te, where, "expert")
    flat, offsets = _prepare_batch(demos, t_demos, dim, n, where, "demos", quats)
    return _dtw_batch_kernel(np.ascontiguousarray(e), flat, offsets, kind, frac)


def dtw_position_batch(
    expert: ArrayLike,
    demos: np.ndarray | Sequence[ArrayLike],
    *,
    n_samples: int | None = 200,
    band: float | None = None,
    t_expert: ArrayLike | None = None,
    t_demos: np.ndarray | Sequence[ArrayLike] | None = None,
) -> np.ndarray:
    """:func:`dtw_position` of every demo against the expert, in one parallel numba kernel.

    Parameters
    ----------
    expert : (T, 3) array, m
    demos : (N, T', 3) array or list of N (T_k, 3) arrays, m
        Ragged lists are fine, with or without resampling.
    n_samples, band
        As in :func:`dtw_position`.
    t_expert : (T,) array, s, optional
    t_demos : (N, T') array or list of N (T_k,) arrays, s, optional

    Returns
    -------
    (N,) array, m
    """
    return _dtw_batch(expert, demos, _EUCLIDEAN, n_samples, band, t_expert, t_demos, "dtw_position_batch")


def dtw_joints_batch(
    expert: ArrayLike,
    demos: np.ndarray | Sequence[ArrayLike],
    *,
    n_samples: int | None = 200,
    band: float | None = None,
    t_expert: ArrayLike | None = None,
    t_demos: np.ndarray | Sequence[ArrayLike] | None = None,
) -> np.ndarray:
    """DTW in joint space: as :func:`dtw_position_batch`, the ground cost the Euclidean distance
    between joint vectors.

    Parameters
    ----------
    expert : (T, J) array, rad (m for prismatic joints)
    demos : (N, T', J) array or list of N (T_k, J) arrays
    n_samples, band, t_expert, t_demos
        As in :func:`dtw_position_batch` (resampling by linear interpolation per joint).

    Returns
    -------
    (N,) array, rad
    """
    e = np.asarray(expert, dtype=np.float64)
    return _dtw_batch(e, demos, _EUCLIDEAN, n_samples, band, t_expert, t_demos, "dtw_joints_batch",
                      dim=e.shape[1] if e.ndim == 2 else -1)


def dtw_orientation_batch(
    expert_xyzw: ArrayLike,
    demos_xyzw: np.ndarray | Sequence[ArrayLike],
    *,
    n_samples: int | None = 200,
    band: float | None = None,
    t_expert: ArrayLike | None = None,
    t_demos: np.ndarray | Sequence[ArrayLike] | None = None,
) -> np.ndarray:
    """:func:`dtw_orientation` of every demo against the expert, in one parallel numba kernel.

    Parameters
    ----------
    expert_xyzw : (T, 4) array, scalar-last
    demos_xyzw : (N, T', 4) array or list of N (T_k, 4) arrays, scalar-last
    n_samples, band, t_expert, t_demos
        As in :func:`dtw_position_batch`.

    Returns
    -------
    (N,) array, rad
    """
    return _dtw_batch(expert_xyzw, demos_xyzw, _GEODESIC, n_samples, band, t_expert, t_demos,
                      "dtw_orientation_batch")


def dtw_path(
    a: ArrayLike,
    b: ArrayLike,
    *,
    kind: str = "position",
    n_samples: int | None = 200,
    band: float | None = None,
    t_a: ArrayLike | None = None,
    t_b: ArrayLike | None = None,
) -> tuple[np.ndarray, float]:
    """The optimal warping path ``p*`` itself, for plots (O(n m) memory).

    Parameters
    ----------
    a, b : (T, 3) positions (m) or (T, 4) xyzw quaternions
    kind : {"position", "orientation"}
    n_samples, band, t_a, t_b
        As in :func:`dtw_position`.

    Returns
    -------
    path : (K, 2) int64 array
        Index pairs ``(i, j)`` into the (resampled) sequences, from (0, 0) to (n-1, m-1).
    value : float
        The DTW value, equal to :func:`dtw_position` / :func:`dtw_orientation`.
    """
    where = "dtw_path"
    if kind not in _KINDS:
        raise input_error(where, "kind", f"expected one of {sorted(_KINDS)}, got {kind!r}")
    k = _KINDS[kind]
    x, y = _prep_pair(a, b, k, n_samples, t_a, t_b, where)
    w = _band_width(len(x), len(y), _band_frac(band, where))
    path, value = _dtw_path_kernel(x, y, k, w)
    return path, float(value)
