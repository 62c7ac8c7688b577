"""Thin, vectorised helpers over :class:`scipy.spatial.transform.Rotation`.

Quaternion order is always stated in the name: ``xyzw`` is scipy's (and the teleop HDF5's)
scalar-last order, ``wxyz`` is the 3DGS / gsplat scalar-first order.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "xyzw_to_wxyz",
    "wxyz_to_xyzw",
    "fix_quat_signs",
    "quat_log_chart",
    "quat_exp_chart",
    "unwrap_rotvec",
    "geodesic_angle",
    "rot6d_from_matrix",
    "matrix_from_rot6d",
    "right_jacobian_so3",
    "minimal_rotation",
]


def xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    """Reorder quaternions ``(..., 4)`` from scalar-last to scalar-first."""
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., 0:3]], axis=-1)


def wxyz_to_xyzw(q: np.ndarray) -> np.ndarray:
    """Reorder quaternions ``(..., 4)`` from scalar-first to scalar-last."""
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., 0:1]], axis=-1)


def fix_quat_signs(quats: np.ndarray) -> tuple[np.ndarray, int]:
    """Make a quaternion sequence sign-continuous (q and -q are the same rotation).

    Parameters
    ----------
    quats : (T, 4) array, any order
        Unit quaternions along a trajectory.

    Returns
    -------
    fixed : (T, 4) array
        Copy in which each quaternion has a non-negative dot product with its predecessor.
    n_flips : int
        How many sign flips were undone.
    """
    q = np.array(quats, dtype=np.float64, copy=True)
    if len(q) < 2:
        return q, 0
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips = dots < 0
    # Each flip toggles the sign of everything after it.
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * sign[:, None], int(flips.sum())


def unwrap_rotvec(r: np.ndarray) -> np.ndarray:
    """Make a rotation-vector sequence continuous across the |r| = pi wrap.

    A rotation vector r and r - 2*pi*r/|r| describe the same rotation; for each step the
    representative closest to the previous one is kept (for an identity sample, the multiple
    of 2 pi along the previous sample's axis closest to it).

    Parameters
    ----------
    r : (T, 3) array, rad

    Returns
    -------
    (T, 3) array, rad
    """
    r = np.array(r, dtype=np.float64, copy=True)
    if r.ndim != 2 or r.shape[1] != 3:
        raise ValueError(f"unwrap_rotvec: expected a (T, 3) array, got shape {r.shape}")
    _unwrap_kernel(r)
    return r


@nb.njit(cache=True)
def _unwrap_kernel(r):
    # Sequential by nature (each step picks the representative nearest the unwrapped previous
    # one); compiled, it is negligible next to the fit. Candidates r + j 2 pi r/|r|, j = -2..2.
    # Norms as sqrt(dot(v, v)), which is how numpy evaluates np.linalg.norm of a vector (the
    # same BLAS dot), so the result is bit-identical to the former Python loop.
    v = np.empty(3)
    dv = np.empty(3)
    c = np.empty(3)
    for k in range(1, r.shape[0]):
        v[:] = r[k]
        n = np.sqrt(np.dot(v, v))
        if n < 1e-12:
            # The identity has no axis of its own: after a whole turn it is 2 pi j along the
            # previous sample's axis (the former loop left it at 0, a jump of 2 pi j).
            for i in range(3):
                dv[i] = r[k - 1, i]
            pn = np.sqrt(np.dot(dv, dv))
            j = np.floor(pn / (2.0 * np.pi) + 0.5)
            if j > 0.0:
                for i in range(3):
                    r[k, i] = v[i] + j * 2.0 * np.pi * (dv[i] / pn)
            continue
        best = np.inf
        for j in range(-2, 3):
            f = j * 2.0 * np.pi
            for i in range(3):
                dv[i] = (v[i] + f * (v[i] / n)) - r[k - 1, i]
            dist = np.sqrt(np.dot(dv, dv))
            if dist < best:  # the first minimum wins, as argmin
                best = dist
                for i in range(3):
                    c[i] = v[i] + f * (v[i] / n)
        r[k] = c


@nb.njit(cache=True)
def _log_chart_kernel(q0, q, out):
    """``out[t] = log(q0^-1 q[t])`` as rotation vectors (rad), as scipy's ``as_rotvec``.

    q0 : (4,) xyzw, q : (T, 4) xyzw (any norm), out : (T, 3). The relative rotation is taken with
    a non-negative scalar part, so angles lie in [0, pi].
    """
    n0 = np.sqrt(q0[0] * q0[0] + q0[1] * q0[1] + q0[2] * q0[2] + q0[3] * q0[3])
    ax, ay, az, aw = -q0[0] / n0, -q0[1] / n0, -q0[2] / n0, q0[3] / n0  # conjugate = inverse
    for t in range(q.shape[0]):
        n = np.sqrt(q[t, 0] * q[t, 0] + q[t, 1] * q[t, 1] + q[t, 2] * q[t, 2] + q[t, 3] * q[t, 3])
        bx, by, bz, bw = q[t, 0] / n, q[t, 1] / n, q[t, 2] / n, q[t, 3] / n
        # Hamilton product a * b, scalar last.
        x = aw * bx + ax * bw + ay * bz - az * by
        y = aw * by - ax * bz + ay * bw + az * bx
        z = aw * bz + ax * by - ay * bx + az * bw
        w = aw * bw - ax * bx - ay * by - az * bz
        if w < 0.0:
            x, y, z, w = -x, -y, -z, -w
        s = np.sqrt(x * x + y * y + z * z)
        angle = 2.0 * np.arctan2(s, w)
        if angle <= 1e-3:
            # angle / sin(angle / 2) by its series (scipy uses the same one below 1e-3)
            a2 = angle * angle
            scale = 2.0 + a2 / 12.0 + 7.0 * a2 * a2 / 2880.0
        else:
            scale = angle / np.sin(angle / 2.0)
        out[t, 0] = scale * x
        out[t, 1] = scale * y
        out[t, 2] = scale * z


def quat_log_chart(q0_xyzw: np.ndarray, quats_xyzw: np.ndarray, unwrap: bool = True) -> np.ndarray:
    """The chart of the paper: ``r_t = log(q0^-1 q_t)`` as rotation vectors.

    Parameters
    ----------
    q0_xyzw : (4,) or (N, 4) array
        Chart origin(s).
    quats_xyzw : (T, 4) or (N, T, 4) array
        Orientations to map.
    unwrap : bool
        Apply :func:`unwrap_rotvec` along time (only for a single (T, 4) sequence).

    Returns
    -------
    (T, 3) or (N, T, 3) array, rad, in the body frame of q0.
    """
    q0 = np.asarray(q0_xyzw, dtype=np.float64)
    q = np.asarray(quats_xyzw, dtype=np.float64)
    if q.ndim == 2 and q0.shape == (4,):
        # One sequence (every segment fit): compiled, without scipy's per-call overhead.
        r = np.empty((len(q), 3))
        _log_chart_kernel(np.ascontiguousarray(q0), np.ascontiguousarray(q), r)
        if unwrap:
            _unwrap_kernel(r)
        return r
    if q.ndim == 2:
        rel = Rotation.from_quat(q0).inv() * Rotation.from_quat(q)
        r = rel.as_rotvec()
        return unwrap_rotvec(r) if unwrap else r
    # scipy >= 1.17 broadcasts N-D rotations, which is several times faster than flat arrays.
    rel = Rotation.from_quat(q0.reshape(-1, 1, 4)).inv() * Rotation.from_quat(q)
    return rel.as_rotvec()


def quat_exp_chart(q0_xyzw: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Inverse of :func:`quat_log_chart`: ``q = q0 exp(r)``.

    Parameters
    ----------
    q0_xyzw : (4,) or (N, 4) array
    r : (T, 3) or (N, T, 3) array, rad

    Returns
    -------
    (T, 4) or (N, T, 4) array, xyzw, sign-continuous along time (for (N, T, 3) input the first
    sample also takes the sign nearest to ``q0``).
    """
    q0 = np.asarray(q0_xyzw, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if r.ndim == 2:
        q = (Rotation.from_quat(q0) * Rotation.from_rotvec(r)).as_quat()
        return fix_quat_signs(q)[0]
    return _chart_exp_kernel(np.ascontiguousarray(q0.reshape(-1, 4)), np.ascontiguousarray(r))


@nb.njit(cache=True, parallel=True)
def _chart_exp_kernel(q0, r):
    # q_nt = q0_n (x) exp(r_nt), Hamilton product in xyzw, sign-continuous along t. The batched
    # rollout's hot path: the same maths as scipy's Rotation composition (checked in the tests),
    # without building Rotation objects for every sample.
    n, t_n = r.shape[0], r.shape[1]
    out = np.empty((n, t_n, 4))
    for i in nb.prange(n):
        ax, ay, az, aw = q0[i, 0], q0[i, 1], q0[i, 2], q0[i, 3]
        nrm = np.sqrt(ax * ax + ay * ay + az * az + aw * aw)
        ax, ay, az, aw = ax / nrm, ay / nrm, az / nrm, aw / nrm
        px, py, pz, pw = ax, ay, az, aw
        for k in range(t_n):
            rx, ry, rz = r[i, k, 0], r[i, k, 1], r[i, k, 2]
            th = np.sqrt(rx * rx + ry * ry + rz * rz)
            if th < 1e-8:
                sc = 0.5 - th * th / 48.0
            else:
                sc = np.sin(0.5 * th) / th
            bx, by, bz, bw = rx * sc, ry * sc, rz * sc, np.cos(0.5 * th)
            qx = aw * bx + ax * bw + ay * bz - az * by
            qy = aw * by - ax * bz + ay * bw + az * bx
            qz = aw * bz + ax * by - ay * bx + az * bw
            qw = aw * bw - ax * bx - ay * by - az * bz
            if qx * px + qy * py + qz * pz + qw * pw < 0.0:
                qx, qy, qz, qw = -qx, -qy, -qz, -qw
            out[i, k, 0] = qx
            out[i, k, 1] = qy
            out[i, k, 2] = qz
            out[i, k, 3] = qw
            px, py, pz, pw = qx, qy, qz, qw
    return out


def fix_quat_signs_batch(q: np.ndarray) -> np.ndarray:
    """:func:`fix_quat_signs` for ``(N, T, 4)`` arrays, vectorised over N."""
    q = np.array(q, dtype=np.float64, copy=True)
    if q.shape[1] < 2:
        return q
    dots = np.einsum("ntj,ntj->nt", q[:, 1:], q[:, :-1])
    sign = np.where(np.cumsum(dots < 0, axis=1) % 2 == 1, -1.0, 1.0)
    q[:, 1:] *= sign[..., None]
    return q


def geodesic_angle(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Geodesic distance ``2 arccos(|q1 . q2|)`` between quaternions, rad.

    Evaluated as the equal but well-conditioned ``4 arcsin(|q1 - s q2| / 2)``, ``s = sign(q1 . q2)``
    (arccos loses half its digits near 0: float32 rounding alone would read as 5e-4 rad).
    Inputs are normalised first.

    Parameters
    ----------
    q1, q2 : (..., 4) arrays of the same order (either order works, as long as it is the same).
    """
    a = np.asarray(q1, dtype=np.float64)
    b = np.asarray(q2, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    s = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return 4.0 * np.arcsin(np.clip(np.linalg.norm(a - s * b, axis=-1) / 2.0, 0.0, 1.0))


def rot6d_from_matrix(mats: np.ndarray) -> np.ndarray:
    """The 6D rotation representation: first two columns of R, column-wise.

    Parameters
    ----------
    mats : (..., 3, 3) array

    Returns
    -------
    (..., 6) array ``[R00, R10, R20, R01, R11, R21]``
    """
    m = np.asarray(mats)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def matrix_from_rot6d(r6: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rot6d_from_matrix` by Gram-Schmidt (Zhou et al., CVPR 2019).

    Parameters
    ----------
    r6 : (..., 6) array

    Returns
    -------
    (..., 3, 3) rotation matrices
    """
    r6 = np.asarray(r6, dtype=np.float64)
    a1, a2 = r6[..., 0:3], r6[..., 3:6]
    b1 = a1 / np.linalg.norm(a1, axis=-1, keepdims=True)
    a2p = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2p / np.linalg.norm(a2p, axis=-1, keepdims=True)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def _skew(v: np.ndarray) -> np.ndarray:
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def right_jacobian_so3(phi: np.ndarray) -> np.ndarray:
    r"""Right Jacobian of SO(3): maps chart rates to body angular velocity.

    For ``R(t) = R0 exp(phi(t))`` the body angular velocity is ``omega = J_r(phi) phi_dot``, with

    .. math:: J_r(\phi) = I - \frac{1-\cos\theta}{\theta^2}[\phi]_\times
              + \frac{\theta-\sin\theta}{\theta^3}[\phi]_\times^2,\quad \theta=|\phi|

    (Chirikjian, Stochastic Models, Information Theory, and Lie Groups, vol. 2, eq. 10.86).

    Parameters
    ----------
    phi : (..., 3) array, rad

    Returns
    -------
    (..., 3, 3) array
    """
    phi = np.asarray(phi, dtype=np.float64)
    th = np.linalg.norm(phi, axis=-1)[..., None, None]
    small = th < 1e-6
    ths = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    b = np.where(small, 1.0 / 6.0 - th**2 / 120.0, (ths - np.sin(ths)) / ths**3)
    k = _skew(phi)
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye - a * k + b * (k @ k)


def minimal_rotation(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``u`` to direction ``v``, as matrices.

    Parameters
    ----------
    u, v : (..., 3) arrays (need not be unit; zero vectors give the identity)

    Returns
    -------
    (..., 3, 3) rotation matrices. For antiparallel vectors the rotation is a half turn
    about an axis perpendicular to ``u``, chosen as the one closest to world z, so a
    stroke in a horizontal plane turns within that plane.
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    shape = np.broadcast_shapes(u.shape, v.shape)
    u = np.broadcast_to(u, shape).reshape(-1, 3)
    v = np.broadcast_to(v, shape).reshape(-1, 3)
    nu = np.linalg.norm(u, axis=1)
    nv = np.linalg.norm(v, axis=1)
    ok = (nu > 1e-15) & (nv > 1e-15)
    uh = np.where(ok[:, None], u / np.where(ok, nu, 1.0)[:, None], 0.0)
    vh = np.where(ok[:, None], v / np.where(ok, nv, 1.0)[:, None], 0.0)
    axis = np.cross(uh, vh)
    s = np.linalg.norm(axis, axis=1)
    c = np.einsum("ij,ij->i", uh, vh)
    ang = np.arctan2(s, c)
    rotvec = np.where((s > 1e-12)[:, None], axis / np.where(s > 1e-12, s, 1.0)[:, None], 0.0) * ang[:, None]
    anti = ok & (s <= 1e-12) & (c < 0)
    if np.any(anti):
        # Half turn about the axis perpendicular to u that is closest to world z.
        z = np.array([0.0, 0.0, 1.0])
        ua = uh[anti]
        ax = z - (ua @ z)[:, None] * ua
        bad = np.linalg.norm(ax, axis=1) < 1e-9
        ax[bad] = np.cross(ua[bad], np.array([1.0, 0.0, 0.0]))
        ax /= np.linalg.norm(ax, axis=1, keepdims=True)
        rotvec[anti] = ax * np.pi
    rotvec[~ok] = 0.0
    return Rotation.from_rotvec(rotvec).as_matrix().reshape(shape[:-1] + (3, 3))
