"""Real spherical harmonics in the 3D Gaussian Splatting basis: evaluation and rotation.

The basis, its order and its signs are those of the reference 3DGS code (INRIA
``utils/sh_utils.py`` ``eval_sh``; gsplat's ``spherical_harmonics``): for a unit view
direction ``d = (x, y, z)`` (from the camera centre towards the Gaussian, in the scene frame),

- band 0: ``C0``
- band 1: ``-C1 y, C1 z, -C1 x``
- band 2: ``C2[0] xy, C2[1] yz, C2[2] (2zz - xx - yy), C2[3] xz, C2[4] (xx - yy)``
- band 3: ``C3[0] y(3xx - yy), C3[1] xyz, C3[2] y(4zz - xx - yy), C3[3] z(2zz - 3xx - 3yy),
  C3[4] x(4zz - xx - yy), C3[5] z(xx - yy), C3[6] x(xx - 3yy)``

and the colour is ``0.5 + sum_k sh[:, k] * Y_k(d)`` (renderers then clip at 0).

Rotating a Gaussian by ``R`` must rotate its view-dependent colour with it: the rotated
Gaussian seen from ``R d`` looks like the original seen from ``d``. Each band ``l`` spans a
space closed under rotations (and reflections), so ``Y_l(R^T e) = D_l(R) Y_l(e)`` for a
``(2l+1) x (2l+1)`` matrix ``D_l`` (a real Wigner-D matrix in this basis). We get ``D_l``
numerically and exactly: evaluate the band at a fixed set of well-spread directions ``E``
and at ``E`` rotated, and solve the (over-determined, consistent) linear system with a
precomputed pseudo-inverse. This avoids hand-written Wigner recursions and their sign
conventions, and matches whatever basis :func:`sh_basis` defines.
"""

from __future__ import annotations

import numpy as np

from .errors import FteError

__all__ = ["SH_C0", "SH_C1", "SH_C2", "SH_C3", "sh_basis", "eval_sh", "rotate_sh", "sh_band_matrices"]

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396)
SH_C3 = (
    -0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
    -0.4570457994644658, 1.445305721320277, -0.5900435899266435,
)

# Gaussians per block when every Gaussian has its own rotation (bounds temporary memory).
_CHUNK = 32768


def _degree_of(k: int) -> int:
    for d in range(4):
        if (d + 1) ** 2 == k:
            return d
    raise FteError(f"sh: {k} coefficients per channel is not (degree+1)^2 for a degree 0..3")


def sh_basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """The 3DGS real SH basis functions at unit directions.

    Parameters
    ----------
    dirs : (..., 3) array
        Unit directions (not normalised here).
    degree : int, 0..3

    Returns
    -------
    (..., (degree+1)^2) float64
        ``Y_k(d)`` in the 3DGS coefficient order.
    """
    if not 0 <= degree <= 3:
        raise FteError(f"sh_basis: degree {degree}, expected 0..3")
    d = np.asarray(dirs, dtype=np.float64)
    if d.shape[-1] != 3:
        raise FteError(f"sh_basis: dirs has shape {d.shape}, expected (..., 3)")
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    out = [np.full(x.shape, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    return np.stack(out, axis=-1)


def eval_sh(sh: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """View-dependent colour of Gaussians, as the 3DGS renderers compute it before clipping.

    Parameters
    ----------
    sh : (N, K, 3) array
        SH coefficients, ``K = (degree+1)^2``, 3DGS order.
    dirs : (N, 3) or (3,) array
        Unit view directions (camera centre -> Gaussian), scene frame.

    Returns
    -------
    (N, 3) float64
        ``0.5 + sum_k sh[:, k] Y_k(dirs)``, unclipped.
    """
    sh = np.asarray(sh)
    if sh.ndim != 3 or sh.shape[2] != 3:
        raise FteError(f"eval_sh: sh has shape {sh.shape}, expected (N, K, 3)")
    deg = _degree_of(sh.shape[1])
    dirs = np.asarray(dirs, dtype=np.float64)
    if dirs.shape not in ((3,), (sh.shape[0], 3)):
        raise FteError(f"eval_sh: dirs has shape {dirs.shape}, expected ({sh.shape[0]}, 3) or (3,)")
    basis = np.broadcast_to(sh_basis(dirs, deg), (sh.shape[0], sh.shape[1]))
    return 0.5 + np.einsum("nk,nkc->nc", basis, sh.astype(np.float64, copy=False))


def _fibonacci_sphere(m: int) -> np.ndarray:
    i = np.arange(m) + 0.5
    z = 1.0 - 2.0 * i / m
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


# Fixed sample directions (more than 2l+1 = 7 so every band's system is well conditioned)
# and, per band, the pseudo-inverse of the basis evaluated there.
_DIRS = _fibonacci_sphere(24)
_BASIS_AT_DIRS = sh_basis(_DIRS, 3)
_BANDS = [slice(l * l, (l + 1) ** 2) for l in range(4)]
_PINV = [np.linalg.pinv(_BASIS_AT_DIRS[:, b]) for b in _BANDS]


def _check_orthogonal(r: np.ndarray, where: str) -> None:
    err = np.abs(np.einsum("...ij,...kj->...ik", r, r) - np.eye(3)).max() if r.size else 0.0
    if not np.isfinite(err) or err > 1e-4:
        raise FteError(f"{where}: R is not orthogonal (max |R R^T - I| = {err:.3g})")


def sh_band_matrices(rot: np.ndarray, degree: int = 3) -> list[np.ndarray]:
    """Per-band coefficient maps for a rotation (or any orthogonal matrix).

    Parameters
    ----------
    rot : (3, 3) or (M, 3, 3) array
        Orthogonal matrices (proper rotations, or reflections: each band is closed under both).
    degree : int, 0..3

    Returns
    -------
    list of ``degree + 1`` arrays, shapes (2l+1, 2l+1) or (M, 2l+1, 2l+1)
        ``X_l`` such that band ``l``'s coefficients ``c`` become ``X_l @ c``; then
        ``sum_m (X_l c)_m Y_lm(R d) == sum_m c_m Y_lm(d)`` for every direction ``d``.
    """
    r = np.asarray(rot, dtype=np.float64)
    if r.shape[-2:] != (3, 3) or r.ndim not in (2, 3):
        raise FteError(f"sh_band_matrices: rotation has shape {r.shape}, expected (3, 3) or (M, 3, 3)")
    _check_orthogonal(r, "sh_band_matrices")
    # Rows of E @ R are (R^T e)^T, where the original basis must be sampled.
    rotated = np.einsum("mi,...ij->...mj", _DIRS, r)
    b = sh_basis(rotated, degree)
    return [np.einsum("km,...mj->...kj", _PINV[l], b[..., _BANDS[l]]) for l in range(degree + 1)]


def rotate_sh(sh: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Rotate SH colour coefficients with their Gaussians.

    Parameters
    ----------
    sh : (N, K, 3) array
        SH coefficients in the 3DGS order, ``K = (degree+1)^2``, degree 0..3.
    rot : (3, 3) or (N, 3, 3) array
        One rotation for all Gaussians (the common case: a whole object) or one each.
        Orthogonal matrices with determinant -1 (reflections, e.g. axis-convention
        changes) are handled the same way.

    Returns
    -------
    (N, K, 3) array, float32 for float32 ``sh`` (computed in float32), else float64
        Coefficients with ``eval_sh(out, R d) == eval_sh(sh, d)`` for every unit ``d``.
        Band 0 (the DC term) is unchanged.
    """
    sh = np.asarray(sh)
    if sh.ndim != 3 or sh.shape[2] != 3:
        raise FteError(f"rotate_sh: sh has shape {sh.shape}, expected (N, K, 3)")
    k = sh.shape[1]
    deg = _degree_of(k)
    r = np.asarray(rot, dtype=np.float64)
    n = sh.shape[0]
    if r.shape != (3, 3) and r.shape != (n, 3, 3):
        raise FteError(f"rotate_sh: rotation has shape {r.shape}, expected (3, 3) or ({n}, 3, 3)")
    dt = np.float32 if sh.dtype == np.float32 else np.float64
    if deg == 0 or n == 0:
        return np.array(sh, dtype=dt, copy=True)
    # Work in (N*3, K) rows: one GEMM with the block-diagonal (K, K) map per rotation.
    # float32 input stays float32 (errors ~1e-7 relative); anything else runs in float64.
    rows = np.ascontiguousarray(sh.transpose(0, 2, 1), dtype=dt)  # (N, 3, K)
    if r.ndim == 2:
        d = _block_diag(sh_band_matrices(r, deg), k).astype(dt)
        out = rows.reshape(-1, k) @ d.T
        return np.ascontiguousarray(out.reshape(n, 3, k).transpose(0, 2, 1))
    _check_orthogonal(r, "rotate_sh")
    out = np.empty_like(rows)
    for start in range(0, n, _CHUNK):  # blocks of Gaussians, each block one vectorised pass
        sl = slice(start, min(start + _CHUNK, n))
        d = _block_diag(sh_band_matrices(r[sl], deg), k).astype(dt)
        out[sl] = rows[sl] @ d.transpose(0, 2, 1)
    return np.ascontiguousarray(out.transpose(0, 2, 1))


def _block_diag(mats: list[np.ndarray], k: int) -> np.ndarray:
    """Per-band maps -> one (..., K, K) block-diagonal matrix (band 0 is the identity)."""
    lead = mats[0].shape[:-2]
    d = np.zeros(lead + (k, k))
    d[..., 0, 0] = 1.0
    for l in range(1, len(mats)):
        b = _BANDS[l]
        d[..., b, b] = mats[l]
    return d
