"""A CPU 3D Gaussian Splatting rasterizer in numba (forward pass of the reference).

It follows the forward pass of INRIA's diff-gaussian-rasterization and gsplat's ``rasterization()``:

1. **Project** (one parallel kernel over Gaussians): view-space mean ``t = R p + T``; Gaussians with
   ``not (near < t_z < far)`` or opacity ``< 1/255`` are culled. The 3D covariance
   ``R_g diag(s^2) R_g^T`` goes to the image with the EWA approximation ``J W Sigma W^T J^T``, where
   ``J`` is the Jacobian of the perspective projection at the mean with ``t_x / t_z`` (``t_y / t_z``)
   clamped to the field of view plus 30 % on each side (gsplat's asymmetric form; with a centred
   principal point this is INRIA's ``1.3 tan(fov/2)``). ``eps2d = 0.3`` px^2 is added to the
   diagonal (the reference low-pass filter) and the result inverted (the *conic*). Colour is SH
   degree 0-3 at the unit direction ``mean - camera centre``, ``+ 0.5``, clamped at 0 from below.
2. **Extent**: the tight, opacity-aware box where ``opacity * exp(-0.5 d^T conic d) >= 1/255``,
   i.e. half-widths ``sqrt(2 ln(255 opacity) * Sigma2d_xx)`` and likewise in y (the exact bounding
   box of that ellipse; it lies inside the circle ``sqrt(2 ln(255 o) lambda_max)`` and replaces the
   reference's 3-sigma radius). Pixels outside it are exactly those the reference skips as
   ``alpha < 1/255``, so the image is the reference's.
3. **Sort** all visible Gaussians once by view depth (a stable parallel LSD radix sort of the float
   bits) and **bin** them, in that order, into 16 x 16 tiles (counting sort, parallel over chunks,
   order kept) -- the same per-tile depth order as the reference's global sort of (tile, depth) keys.
4. **Composite** front to back, in parallel over tiles, per pixel:
   ``alpha = min(0.99, opacity * exp(-0.5 d^T conic d))``, skipped if ``alpha < 1/255``; the pixel
   stops, before adding, when ``T (1 - alpha) < 1e-4``; the colour is
   ``sum_i alpha_i T_i c_i + T_final * background``. (The reference's ``power > 0`` skip never fires
   for a positive-definite conic and is not tested for.) Within a tile, each Gaussian visits only
   its box, rows whose pixels have all stopped are skipped (a bit mask per row), and the Gaussian
   factor ``exp(-0.5 d^T conic d)`` is stepped from pixel to pixel by exact second-order
   recurrences (the exponent is quadratic), three ``exp`` per Gaussian and tile instead of one per
   pixel (relative error ~1e-6, from the float32 per-Gaussian record).

Work is split across threads dynamically (chunks taken from an atomic counter), since the CPUs
are shared and a static split waits for the slowest thread.

Conventions
-----------
* Cameras: OpenCV (x right, y down, z forward), ``viewmat`` world-to-camera (4, 4), ``K`` (3, 3).
* Pixel centres: pixel ``(row i, col j)`` is sampled at ``(j + 0.5, i + 0.5)`` in the continuous
  coordinates ``u = fx x/z + cx`` (gsplat's convention; INRIA's is equivalent).
* Depth: ``depth`` is the *expected* view-space z, ``sum_i w_i z_i / sum_i w_i`` with
  ``w_i = alpha_i T_i`` (gsplat render mode "ED"), and 0 where nothing was drawn. gsplat's
  accumulated "D" is ``depth * alpha``.
* ``alpha`` is ``1 - T_final``.

The output matches gsplat's ``rasterization(..., packed=False, rasterize_mode="classic")`` up to two
constants: gsplat clamps alpha at 0.999 and stops at ``T <= 1e-4``, where INRIA (and this module)
uses 0.99 and ``T < 1e-4``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numba
import numpy as np
from numba import njit, prange
from numba.core import cgutils, types
from numba.extending import intrinsic

from ...errors import input_error

# libgomp's default wait policy (spin, then sleep) costs ~8 ms per parallel launch on our 2-vCPU
# VMs (measured: 8 ms vs 40 us with PASSIVE); a frame makes ~10 launches. libgomp reads this when
# numba first loads its OpenMP layer, so it only helps if set before the first parallel kernel runs.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

if TYPE_CHECKING:  # pragma: no cover
    from ...gaussians import GaussianScene
    from ..cameras import Camera

__all__ = [
    "RenderResult",
    "render",
    "render_scene",
    "eval_sh_numba",
    "TILE_SIZE",
    "EPS2D",
    "ALPHA_MIN",
    "ALPHA_MAX",
    "T_MIN",
    "NEAR_PLANE",
    "FAR_PLANE",
    "camera_model_args",
]

#: Tile edge in pixels (as the reference).
TILE_SIZE = 16
#: Low-pass dilation added to the 2D covariance diagonal, px^2 (gsplat ``eps2d``).
EPS2D = 0.3
#: Contributions below this alpha are skipped (the reference's 1/255).
ALPHA_MIN = 1.0 / 255.0
#: Per-Gaussian alpha clamp (INRIA's 0.99; gsplat uses 0.999).
ALPHA_MAX = 0.99
#: A pixel stops when its transmittance would fall below this.
T_MIN = 1e-4
#: Half field of view is widened by this fraction when clamping the projection Jacobian.
_FOV_CLAMP_EXTRA = 0.3
#: Margin (px) on the per-Gaussian pixel box, so float rounding can never drop a pixel.
_BOX_MARGIN = 1e-2

# Real SH constants of the reference (Condon-Shortley phase, INRIA / gsplat basis order).
_C0 = 0.28209479177387814
_C1 = 0.4886025119029199
_C2_0 = 1.0925484305920792
_C2_1 = -1.0925484305920792
_C2_2 = 0.31539156525252005
_C2_3 = -1.0925484305920792
_C2_4 = 0.5462742152960396
_C3_0 = -0.5900435899266435
_C3_1 = 2.890611442640554
_C3_2 = -0.4570457994644658
_C3_3 = 0.3731763325901154
_C3_4 = -0.4570457994644658
_C3_5 = 1.445305721320277
_C3_6 = -0.5900435899266435

# Per-Gaussian record layout (float32), one row per Gaussian, read by the compositor.
# (QX, QY, QXY = exp(-conic_a), exp(-conic_c), exp(-conic_b): second differences of the exponent
# along x, y and across, for the compositor's recurrence.)
# BX, BY (read through an int32 view of the same buffer): the pixel box, x0 | x1 << 16 and
# y0 | y1 << 16, inclusive, so one 64-byte line per Gaussian holds all the compositor reads.
(_R_U, _R_V, _R_CA, _R_CB, _R_CC, _R_OP, _R_R, _R_G, _R_B, _R_Z,
 _R_QX, _R_QY, _R_QXY, _R_BX, _R_BY) = range(15)
_NREC = 16  # padded to 64 bytes, one cache line
_MAX_SIZE = 32767  # image sides, so a box side fits 15 bits
#: The compositor's recurrence is used where the exponent stays above -_POW_SAFE over the box
#: (exp(-700) is a normal double; below that it can underflow to 0).
_POW_SAFE = 700.0
#: Default clipping planes (view-space z, m): gsplat's ``near_plane`` and ``far_plane``.
NEAR_PLANE = 0.01
FAR_PLANE = 1e10


@njit(cache=True, nogil=True)
def _to_uint8(rgb, out):
    """``(clip(rgb, 0, 1) * 255 + 0.5).astype(uint8)`` in float32 as numpy does it, in one pass
    (numpy's four passes and temporaries cost about as much as compositing a cached frame)."""
    for i in range(rgb.shape[0]):
        x = min(max(rgb[i], np.float32(0.0)), np.float32(1.0))
        out[i] = np.uint8(x * np.float32(255.0) + np.float32(0.5))


@dataclass(frozen=True, eq=False)
class RenderResult:
    """One rendered view.

    Attributes
    ----------
    rgb : (H, W, 3) float32
        Colour, background composited (``sum w_i c_i + T * bg``); not clipped (SH colours may
        exceed 1).
    alpha : (H, W) float32
        Accumulated opacity ``1 - T``, 0..1.
    depth : (H, W) float32
        Expected view-space z (gsplat "ED"), m; 0 where ``alpha == 0``.
    """

    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray

    @property
    def rgb_uint8(self) -> np.ndarray:
        """(H, W, 3) uint8: ``round(clip(rgb, 0, 1) * 255)``."""
        rgb = self.rgb
        if isinstance(rgb, np.ndarray) and rgb.dtype == np.float32:
            out = np.empty(rgb.shape, np.uint8)
            _to_uint8(np.ascontiguousarray(rgb).reshape(-1), out.reshape(-1))
            return out
        return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


# ----------------------------------------------------------------------------------------------
# work sharing
# ----------------------------------------------------------------------------------------------
@intrinsic
def _fetch_add(typingctx, arr, idx, val):
    """Atomic ``old = arr[idx]; arr[idx] += val; return old`` on an int64 array."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.int64):
        return None
    sig = types.int64(arr, types.intp, types.int64)

    def codegen(context, builder, signature, args):
        ary, i, v = args
        a = context.make_array(signature.args[0])(context, builder, ary)
        ptr = cgutils.get_item_pointer(context, builder, signature.args[0], a, [i])
        return builder.atomic_rmw("add", ptr, v, "monotonic")

    return sig, codegen


# numba's prange splits its range statically, so a thread that loses its core (the machines are
# shared) holds everyone up. Every parallel loop below is instead ``prange`` over the workers,
# each taking chunks from an atomic counter (``ctr[slot]``, zeroed by the caller) until none is
# left. Chunk ranges are fixed, so results do not depend on which thread ran which chunk.
_GRAIN = 2048  # Gaussians per chunk in the per-Gaussian kernels
_NO_MAP = np.zeros(0, np.int32)  # _preprocess: record slot = Gaussian index
_NO_KEEP = np.zeros(0, np.bool_)  # _preprocess: every chunk


# ----------------------------------------------------------------------------------------------
# SH
# ----------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _sh_rgb(sh, i, deg, x, y, z):
    """SH value (r, g, b) of Gaussian ``i`` (``sh`` (N, K, 3)) at the unit direction (x, y, z)."""
    r = _C0 * np.float64(sh[i, 0, 0])
    g = _C0 * np.float64(sh[i, 0, 1])
    b = _C0 * np.float64(sh[i, 0, 2])
    if deg > 0:
        b1, b2, b3 = -_C1 * y, _C1 * z, -_C1 * x
        r += b1 * sh[i, 1, 0] + b2 * sh[i, 2, 0] + b3 * sh[i, 3, 0]
        g += b1 * sh[i, 1, 1] + b2 * sh[i, 2, 1] + b3 * sh[i, 3, 1]
        b += b1 * sh[i, 1, 2] + b2 * sh[i, 2, 2] + b3 * sh[i, 3, 2]
        if deg > 1:
            xx, yy, zz = x * x, y * y, z * z
            xy, yz, xz = x * y, y * z, x * z
            b4 = _C2_0 * xy
            b5 = _C2_1 * yz
            b6 = _C2_2 * (2.0 * zz - xx - yy)
            b7 = _C2_3 * xz
            b8 = _C2_4 * (xx - yy)
            r += b4 * sh[i, 4, 0] + b5 * sh[i, 5, 0] + b6 * sh[i, 6, 0] + b7 * sh[i, 7, 0] + b8 * sh[i, 8, 0]
            g += b4 * sh[i, 4, 1] + b5 * sh[i, 5, 1] + b6 * sh[i, 6, 1] + b7 * sh[i, 7, 1] + b8 * sh[i, 8, 1]
            b += b4 * sh[i, 4, 2] + b5 * sh[i, 5, 2] + b6 * sh[i, 6, 2] + b7 * sh[i, 7, 2] + b8 * sh[i, 8, 2]
            if deg > 2:
                b9 = _C3_0 * y * (3.0 * xx - yy)
                b10 = _C3_1 * xy * z
                b11 = _C3_2 * y * (4.0 * zz - xx - yy)
                b12 = _C3_3 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy)
                b13 = _C3_4 * x * (4.0 * zz - xx - yy)
                b14 = _C3_5 * z * (xx - yy)
                b15 = _C3_6 * x * (xx - 3.0 * yy)
                r += (b9 * sh[i, 9, 0] + b10 * sh[i, 10, 0] + b11 * sh[i, 11, 0] + b12 * sh[i, 12, 0]
                      + b13 * sh[i, 13, 0] + b14 * sh[i, 14, 0] + b15 * sh[i, 15, 0])
                g += (b9 * sh[i, 9, 1] + b10 * sh[i, 10, 1] + b11 * sh[i, 11, 1] + b12 * sh[i, 12, 1]
                      + b13 * sh[i, 13, 1] + b14 * sh[i, 14, 1] + b15 * sh[i, 15, 1])
                b += (b9 * sh[i, 9, 2] + b10 * sh[i, 10, 2] + b11 * sh[i, 11, 2] + b12 * sh[i, 12, 2]
                      + b13 * sh[i, 13, 2] + b14 * sh[i, 14, 2] + b15 * sh[i, 15, 2])
    return r, g, b


@njit(cache=True, parallel=True)
def _eval_sh_kernel(sh, dirs, deg, out):
    n = dirs.shape[0]
    for i in prange(n):
        x, y, z = dirs[i, 0], dirs[i, 1], dirs[i, 2]
        nrm = math.sqrt(x * x + y * y + z * z)
        if nrm > 0.0:
            x, y, z = x / nrm, y / nrm, z / nrm
        r, g, b = _sh_rgb(sh, i, deg, x, y, z)
        out[i, 0] = r
        out[i, 1] = g
        out[i, 2] = b


def eval_sh_numba(sh: np.ndarray, dirs: np.ndarray, degree: int) -> np.ndarray:
    """Raw SH value (no ``+0.5``, no clamp) per Gaussian, the renderer's own kernel.

    Parameters
    ----------
    sh : (N, K, 3) coefficients, ``K >= (degree + 1)^2``
    dirs : (N, 3) view directions (normalised inside)
    degree : int, 0..3

    Returns
    -------
    (N, 3) float64
    """
    sh = np.ascontiguousarray(sh, dtype=np.float32)
    dirs = np.ascontiguousarray(dirs, dtype=np.float64)
    out = np.empty((len(dirs), 3))
    _eval_sh_kernel(sh, dirs, int(degree), out)
    return out


# ----------------------------------------------------------------------------------------------
# 1-2. projection, colour and extent, per Gaussian
# ----------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True, parallel=True)
def _preprocess(means, quats, scales, opacities, sh, deg, viewmat, K, width, height, near, far,
                eps2d, antialiased, rec, reci, depth, valid, nthreads, ctr, outmap, keep, grain,
                fisheye, dist):
    """Records of Gaussians ``k`` written to slot ``outmap[k]`` (``outmap`` empty: slot ``k``),
    in chunks of ``grain``; chunk ``c`` is skipped (its slots left as they are, so ``valid``
    must start False) where ``keep`` is not empty and ``keep[c]`` is False. ``fisheye``: the
    Kannala-Brandt projection with ``dist`` (4,) = k1..k4 instead of the pinhole one."""
    n = means.shape[0]
    nchunks = (n + grain - 1) // grain
    remap = outmap.shape[0] > 0
    some = keep.shape[0] > 0
    r00, r01, r02, t0 = viewmat[0, 0], viewmat[0, 1], viewmat[0, 2], viewmat[0, 3]
    r10, r11, r12, t1 = viewmat[1, 0], viewmat[1, 1], viewmat[1, 2], viewmat[1, 3]
    r20, r21, r22, t2 = viewmat[2, 0], viewmat[2, 1], viewmat[2, 2], viewmat[2, 3]
    # camera centre -R^T t
    cx_w = -(r00 * t0 + r10 * t1 + r20 * t2)
    cy_w = -(r01 * t0 + r11 * t1 + r21 * t2)
    cz_w = -(r02 * t0 + r12 * t1 + r22 * t2)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    tan_x = 0.5 * width / fx
    tan_y = 0.5 * height / fy
    lim_x_pos = (width - cx) / fx + _FOV_CLAMP_EXTRA * tan_x
    lim_x_neg = cx / fx + _FOV_CLAMP_EXTRA * tan_x
    lim_y_pos = (height - cy) / fy + _FOV_CLAMP_EXTRA * tan_y
    lim_y_neg = cy / fy + _FOV_CLAMP_EXTRA * tan_y
    log_amin = math.log(ALPHA_MIN)
    k1, k2d, k3, k4 = dist[0], dist[1], dist[2], dist[3]
    for _w in prange(nthreads):
        while True:
            c = _fetch_add(ctr, 0, 1)
            if c >= nchunks:
                break
            if some and not keep[c]:
                continue
            for k in range(c * grain, min(n, (c + 1) * grain)):
                i = outmap[k] if remap else k
                valid[i] = False
                px, py, pz = np.float64(means[k, 0]), np.float64(means[k, 1]), np.float64(means[k, 2])
                tx = r00 * px + r01 * py + r02 * pz + t0
                ty = r10 * px + r11 * py + r12 * pz + t1
                tz = r20 * px + r21 * py + r22 * pz + t2
                if not (tz > near and tz < far):
                    continue
                op = np.float64(opacities[k])
                if not (op >= ALPHA_MIN):
                    continue
                # opacity-aware extent: o exp(-q/2) >= 1/255  <=>  q <= k2 = 2 ln(255 o)
                k2 = 2.0 * (math.log(op) - log_amin)
                inv_z = 1.0 / tz
                s0, s1, s2 = np.float64(scales[k, 0]), np.float64(scales[k, 1]), np.float64(scales[k, 2])
                smax2 = max(s0 * s0, s1 * s1, s2 * s2)
                if fisheye:
                    # Kannala-Brandt: u = fx sc x + cx with sc = theta_d / r; the EWA Jacobian is
                    # that map's exact derivative at the mean (as gsplat's fisheye path, with
                    # the k1..k4 terms; no field-of-view clamp, as there)
                    rr2 = tx * tx + ty * ty
                    rr = math.sqrt(rr2)
                    q2 = rr2 + tz * tz
                    th = math.atan2(rr, tz)
                    th2 = th * th
                    thd = th * (1.0 + th2 * (k1 + th2 * (k2d + th2 * (k3 + th2 * k4))))
                    dthd = 1.0 + th2 * (3.0 * k1 + th2 * (5.0 * k2d + th2 * (7.0 * k3 + th2 * 9.0 * k4)))
                    if rr > 1e-4 * tz:
                        sc = thd / rr
                        dsr = (dthd * tz / q2 - sc) / rr2  # (d sc / d r) / r
                    else:  # near the axis: the series of theta_d / r in r (no cancellation)
                        sc = inv_z * (1.0 + (k1 - 1.0 / 3.0) * rr2 * inv_z * inv_z)
                        dsr = 2.0 * (k1 - 1.0 / 3.0) * inv_z * inv_z * inv_z
                    dsz = -dthd / q2  # d sc / d z
                    u = fx * sc * tx + cx
                    v = fy * sc * ty + cy
                    j00 = fx * (sc + tx * tx * dsr)
                    j01 = fx * tx * ty * dsr
                    j02 = fx * tx * dsz
                    j10 = fy * tx * ty * dsr
                    j11 = fy * (sc + ty * ty * dsr)
                    j12 = fy * ty * dsz
                    # off-screen test: Sigma2d_xx <= |j_x|^2 max(s)^2 (likewise y)
                    rxb = math.sqrt(k2 * (smax2 * (j00 * j00 + j01 * j01 + j02 * j02) + eps2d)) + 2 * _BOX_MARGIN
                    ryb = math.sqrt(k2 * (smax2 * (j10 * j10 + j11 * j11 + j12 * j12) + eps2d)) + 2 * _BOX_MARGIN
                else:
                    u = fx * tx * inv_z + cx
                    v = fy * ty * inv_z + cy
                    xz = min(lim_x_pos, max(-lim_x_neg, tx * inv_z))
                    yz = min(lim_y_pos, max(-lim_y_neg, ty * inv_z))
                    # cheap, conservative off-screen test before the covariance: the Jacobian row
                    # j_x = (fx/z, 0, -fx xz/z) gives Sigma2d_xx <= |j_x|^2 max(s)^2 (likewise y)
                    rxb = math.sqrt(k2 * (smax2 * (fx * inv_z) * (fx * inv_z) * (1.0 + xz * xz) + eps2d)) + 2 * _BOX_MARGIN
                    ryb = math.sqrt(k2 * (smax2 * (fy * inv_z) * (fy * inv_z) * (1.0 + yz * yz) + eps2d)) + 2 * _BOX_MARGIN
                    # Jacobian at the (clamped) mean
                    xc = tz * xz
                    yc = tz * yz
                    j00 = fx * inv_z
                    j01 = 0.0
                    j02 = -fx * xc * inv_z * inv_z
                    j10 = 0.0
                    j11 = fy * inv_z
                    j12 = -fy * yc * inv_z * inv_z
                if u + rxb - 0.5 < 0.0 or v + ryb - 0.5 < 0.0 or u - rxb - 0.5 > width - 1.0 or v - ryb - 0.5 > height - 1.0:
                    continue
                # quaternion (w, x, y, z) -> rotation
                qw, qx, qy, qz = (np.float64(quats[k, 0]), np.float64(quats[k, 1]),
                                  np.float64(quats[k, 2]), np.float64(quats[k, 3]))
                qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
                if not (qn > 0.0):
                    continue
                qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
                g00 = 1.0 - 2.0 * (qy * qy + qz * qz)
                g01 = 2.0 * (qx * qy - qw * qz)
                g02 = 2.0 * (qx * qz + qw * qy)
                g10 = 2.0 * (qx * qy + qw * qz)
                g11 = 1.0 - 2.0 * (qx * qx + qz * qz)
                g12 = 2.0 * (qy * qz - qw * qx)
                g20 = 2.0 * (qx * qz - qw * qy)
                g21 = 2.0 * (qy * qz + qw * qx)
                g22 = 1.0 - 2.0 * (qx * qx + qy * qy)
                # M = R_g diag(s): Sigma = M M^T
                m00, m01, m02 = g00 * s0, g01 * s1, g02 * s2
                m10, m11, m12 = g10 * s0, g11 * s1, g12 * s2
                m20, m21, m22 = g20 * s0, g21 * s1, g22 * s2
                # A = J W (2x3), W the view rotation (the pinhole's zero j01, j10 add exact zeros)
                a00 = j00 * r00 + j01 * r10 + j02 * r20
                a01 = j00 * r01 + j01 * r11 + j02 * r21
                a02 = j00 * r02 + j01 * r12 + j02 * r22
                a10 = j10 * r00 + j11 * r10 + j12 * r20
                a11 = j10 * r01 + j11 * r11 + j12 * r21
                a12 = j10 * r02 + j11 * r12 + j12 * r22
                # B = A M (2x3); Sigma2d = B B^T
                b00 = a00 * m00 + a01 * m10 + a02 * m20
                b01 = a00 * m01 + a01 * m11 + a02 * m21
                b02 = a00 * m02 + a01 * m12 + a02 * m22
                b10 = a10 * m00 + a11 * m10 + a12 * m20
                b11 = a10 * m01 + a11 * m11 + a12 * m21
                b12 = a10 * m02 + a11 * m12 + a12 * m22
                sxx = b00 * b00 + b01 * b01 + b02 * b02
                cxy = b00 * b10 + b01 * b11 + b02 * b12
                syy = b10 * b10 + b11 * b11 + b12 * b12
                cxx = sxx + eps2d
                cyy = syy + eps2d
                det = cxx * cyy - cxy * cxy
                if not (det > 0.0):
                    continue
                if antialiased:
                    # gsplat "antialiased": opacity * sqrt(det(Sigma2d) / det(Sigma2d + eps2d I))
                    op = op * math.sqrt(max(0.0, (sxx * syy - cxy * cxy) / max(det, 1e-10)))
                    if not (op >= ALPHA_MIN):
                        continue
                    k2 = 2.0 * (math.log(op) - log_amin)
                inv_det = 1.0 / det
                rx = math.sqrt(k2 * cxx) + _BOX_MARGIN
                ry = math.sqrt(k2 * cyy) + _BOX_MARGIN
                # pixel j is sampled at j + 0.5
                fx0 = math.ceil(u - rx - 0.5)
                fx1 = math.floor(u + rx - 0.5)
                fy0 = math.ceil(v - ry - 0.5)
                fy1 = math.floor(v + ry - 0.5)
                if fx1 < 0.0 or fy1 < 0.0 or fx0 > width - 1.0 or fy0 > height - 1.0 or fx0 > fx1 or fy0 > fy1:
                    continue
                reci[i, _R_BX] = np.int32(max(fx0, 0.0)) | (np.int32(min(fx1, width - 1.0)) << 16)
                reci[i, _R_BY] = np.int32(max(fy0, 0.0)) | (np.int32(min(fy1, height - 1.0)) << 16)
                # view-dependent colour
                dx, dy, dz = px - cx_w, py - cy_w, pz - cz_w
                dn = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dn > 0.0:
                    dx, dy, dz = dx / dn, dy / dn, dz / dn
                cr, cg, cb = _sh_rgb(sh, k, deg, dx, dy, dz)
                rec[i, _R_U] = u
                rec[i, _R_V] = v
                rec[i, _R_CA] = cyy * inv_det
                rec[i, _R_CB] = -cxy * inv_det
                rec[i, _R_CC] = cxx * inv_det
                rec[i, _R_OP] = op
                rec[i, _R_R] = max(cr + 0.5, 0.0)
                rec[i, _R_G] = max(cg + 0.5, 0.0)
                rec[i, _R_B] = max(cb + 0.5, 0.0)
                rec[i, _R_Z] = tz
                # stored as float32 anyway, so single-precision exp (about twice as fast)
                rec[i, _R_QX] = math.exp(np.float32(-cyy * inv_det))
                rec[i, _R_QY] = math.exp(np.float32(-cxx * inv_det))
                rec[i, _R_QXY] = math.exp(np.float32(cxy * inv_det))
                depth[i] = np.float32(tz)
                valid[i] = True


# ----------------------------------------------------------------------------------------------
# 3. sort and bin
# ----------------------------------------------------------------------------------------------
@njit(cache=True)
def _n_chunks(n, nthreads):
    return max(1, min(8 * nthreads, n // 4096 + 1))


@njit(cache=True, parallel=True)
def _radix_argsort_u32(keys, nthreads, ctr):
    """Stable argsort (int32) of uint32 ``keys``: LSD radix, 8-bit digits, parallel over chunks.

    ``ctr`` (8,) int64 zeros: the work counters (two per pass).
    """
    n = keys.shape[0]
    nch = _n_chunks(n, nthreads)
    step = (n + nch - 1) // nch
    nw = min(nthreads, nch)
    k_a = keys.copy()
    k_b = np.empty_like(keys)
    i_a = np.arange(n).astype(np.int32)
    i_b = np.empty(n, np.int32)
    for p in range(4):
        shift = np.uint32(8 * p)
        hist = np.zeros((nch, 256), np.int64)
        for _w in prange(nw):
            while True:
                c = _fetch_add(ctr, 2 * p, 1)
                if c >= nch:
                    break
                for j in range(c * step, min(n, (c + 1) * step)):
                    hist[c, (k_a[j] >> shift) & np.uint32(255)] += 1
        # skip a pass whose digit is the same for every key
        skip = False
        for d in range(256):
            tot = 0
            for c in range(nch):
                tot += hist[c, d]
            if tot == n:
                skip = True
                break
        if skip:
            continue
        offs = np.empty((nch, 256), np.int64)
        run = 0
        for d in range(256):
            for c in range(nch):
                offs[c, d] = run
                run += hist[c, d]
        for _w in prange(nw):
            while True:
                c = _fetch_add(ctr, 2 * p + 1, 1)
                if c >= nch:
                    break
                for j in range(c * step, min(n, (c + 1) * step)):
                    d = (k_a[j] >> shift) & np.uint32(255)
                    pos = offs[c, d]
                    offs[c, d] = pos + 1
                    k_b[pos] = k_a[j]
                    i_b[pos] = i_a[j]
        k_a, k_b = k_b, k_a
        i_a, i_b = i_b, i_a
    return i_a


@njit(cache=True, nogil=True, parallel=True)
def _gather_sorted(sorted_ids, reci, nthreads, ctr):
    """Records (int32 view) in depth order, so the compositor reads them front to back, and
    their packed boxes (M, 2) alone, for the binning passes."""
    m = sorted_ids.shape[0]
    nrec = reci.shape[1]
    out = np.empty((m, nrec), np.int32)
    boxes = np.empty((m, 2), np.int32)
    nchunks = (m + _GRAIN - 1) // _GRAIN
    for _w in prange(nthreads):
        while True:
            c = _fetch_add(ctr, 0, 1)
            if c >= nchunks:
                break
            for j in range(c * _GRAIN, min(m, (c + 1) * _GRAIN)):
                g = sorted_ids[j]
                for q in range(nrec):
                    out[j, q] = reci[g, q]
                boxes[j, 0] = reci[g, _R_BX]
                boxes[j, 1] = reci[g, _R_BY]
    return out, boxes


@njit(cache=True, inline="always")
def _unpack_box(bx, by):
    """Pixel box (x0, x1, y0, y1), inclusive, from its packed form."""
    return bx & 0xFFFF, bx >> 16, by & 0xFFFF, by >> 16


@njit(cache=True, parallel=True)
def _bin_tiles(boxes, tiles_x, n_tiles, tile, nthreads, ctr):
    """Counting sort of (tile, depth) pairs over depth-sorted packed boxes ``boxes`` (M, 2).

    Returns ``tile_start`` (n_tiles + 1,) int64 and ``lists`` (n_isect,) int32 of positions in
    depth order, each tile's run ascending (front to back).
    """
    m = boxes.shape[0]
    nch = _n_chunks(m, nthreads)
    step = (m + nch - 1) // nch
    nw = min(nthreads, nch)
    counts = np.zeros((nch, n_tiles), np.int64)
    for _w in prange(nw):
        while True:
            c = _fetch_add(ctr, 0, 1)
            if c >= nch:
                break
            for j in range(c * step, min(m, (c + 1) * step)):
                bx0, bx1, by0, by1 = _unpack_box(boxes[j, 0], boxes[j, 1])
                tx0, tx1 = bx0 // tile, bx1 // tile
                ty0, ty1 = by0 // tile, by1 // tile
                for ty in range(ty0, ty1 + 1):
                    for tx in range(tx0, tx1 + 1):
                        counts[c, ty * tiles_x + tx] += 1
    tile_start = np.zeros(n_tiles + 1, np.int64)
    offs = np.empty((nch, n_tiles), np.int64)
    run = 0
    for t in range(n_tiles):
        tile_start[t] = run
        for c in range(nch):
            offs[c, t] = run
            run += counts[c, t]
    tile_start[n_tiles] = run
    lists = np.empty(run, np.int32)
    for _w in prange(nw):
        while True:
            c = _fetch_add(ctr, 1, 1)
            if c >= nch:
                break
            for j in range(c * step, min(m, (c + 1) * step)):
                bx0, bx1, by0, by1 = _unpack_box(boxes[j, 0], boxes[j, 1])
                tx0, tx1 = bx0 // tile, bx1 // tile
                ty0, ty1 = by0 // tile, by1 // tile
                for ty in range(ty0, ty1 + 1):
                    for tx in range(tx0, tx1 + 1):
                        t = ty * tiles_x + tx
                        lists[offs[c, t]] = j
                        offs[c, t] += 1
    return tile_start, lists


# ----------------------------------------------------------------------------------------------
# 4. composite
# ----------------------------------------------------------------------------------------------
@njit(cache=True, inline="always")
def _power(dx, dy, ca, cb, cc):
    """The Gaussian's exponent ``-0.5 d^T conic d`` at the offset (dx, dy) from its centre."""
    return -0.5 * (ca * dx * dx + cc * dy * dy) - cb * dx * dy


@njit(cache=True, inline="always")
def _blend(acc, trans, p, alpha, cr, cg, cb, z):
    """Composite one Gaussian into pixel ``p`` front to back; True where the pixel stops.

    ``acc`` (P, 4): accumulated colour and depth; ``trans`` (P,): transmittance. As the reference,
    a Gaussian that would take the transmittance below ``T_MIN`` is not added and the pixel stops.
    """
    t_old = trans[p]
    t_new = t_old * (1.0 - alpha)
    if t_new < T_MIN:
        return True
    w = alpha * t_old
    acc[p, 0] += w * cr
    acc[p, 1] += w * cg
    acc[p, 2] += w * cb
    acc[p, 3] += w * z
    trans[p] = t_new
    return False


@njit(cache=True)
def _composite_tile(t, tile_start, lists, srec, sreci, width, height, tiles_x, tile, bg,
                    out_rgb, out_alpha, out_depth):
    ty, tx = t // tiles_x, t % tiles_x
    x0, y0 = tx * tile, ty * tile
    x1, y1 = min(x0 + tile, width), min(y0 + tile, height)
    tw, th = x1 - x0, y1 - y0
    npix = tw * th
    trans = np.ones(npix)
    acc = np.zeros((npix, 4))  # r, g, b, depth
    # bit (x - x0) of live[row] is set while that pixel is still compositing
    live = np.full(th, (np.int64(1) << tw) - 1)
    remaining = npix
    for k in range(tile_start[t], tile_start[t + 1]):
        j = lists[k]
        bx0, bx1, by0, by1 = _unpack_box(sreci[j, _R_BX], sreci[j, _R_BY])
        gy0, gy1 = max(by0, y0), min(by1, y1 - 1)
        gx0, gx1 = max(bx0, x0), min(bx1, x1 - 1)
        if gx0 > gx1 or gy0 > gy1:
            continue
        lx0, lx1 = gx0 - x0, gx1 - x0
        boxspan = ((np.int64(1) << (lx1 - lx0 + 1)) - 1) << lx0
        # first row of the box with a pixel still compositing (none: nothing to do, no exp)
        while gy0 <= gy1 and (live[gy0 - y0] & boxspan) == 0:
            gy0 += 1
        if gy0 > gy1:
            continue
        while (live[gy1 - y0] & boxspan) == 0:  # and the last (gy0's row is live)
            gy1 -= 1
        u = np.float64(srec[j, _R_U])
        v = np.float64(srec[j, _R_V])
        ca = np.float64(srec[j, _R_CA])
        cb = np.float64(srec[j, _R_CB])
        cc = np.float64(srec[j, _R_CC])
        op = np.float64(srec[j, _R_OP])
        dx0 = gx0 + 0.5 - u
        dy0 = gy0 + 0.5 - v
        dx1 = gx1 + 0.5 - u
        dy1 = gy1 + 0.5 - v
        # The exponent is measured from the Gaussian's centre, which can lie far outside this
        # tile (a long thin Gaussian's box spans many tiles), so it can be below exp's range
        # at one corner of the box while the Gaussian crosses the tile. The power is concave,
        # so its minimum over the box is at a corner: if every corner is above -_POW_SAFE, every
        # factor the recurrence below forms (pixel values, and the per-step ratios, whose
        # exponent is the bounded gradient) is a normal double; otherwise exp per pixel.
        pmin = min(min(_power(dx0, dy0, ca, cb, cc), _power(dx1, dy0, ca, cb, cc)),
                   min(_power(dx0, dy1, ca, cb, cc), _power(dx1, dy1, ca, cb, cc)))
        cr = np.float64(srec[j, _R_R])
        cg = np.float64(srec[j, _R_G])
        cbl = np.float64(srec[j, _R_B])
        z = np.float64(srec[j, _R_Z])
        if pmin < -_POW_SAFE:
            for py in range(gy0, gy1 + 1):
                r = py - y0
                lv = live[r]
                if (lv & boxspan) != 0:
                    base = r * tw
                    dy = py + 0.5 - v
                    for lx in range(lx0, lx1 + 1):
                        if ((lv >> lx) & 1) != 0:
                            dx = x0 + lx + 0.5 - u
                            alpha = min(ALPHA_MAX, op * math.exp(_power(dx, dy, ca, cb, cc)))
                            if alpha >= ALPHA_MIN and _blend(acc, trans, base + lx, alpha, cr, cg, cbl, z):
                                lv &= ~(np.int64(1) << lx)
                                remaining -= 1
                    live[r] = lv
            if remaining == 0:
                break
            continue
        # exp(power) over the box by second-order recurrences along x and y (the exponent is
        # quadratic): 3 exps per Gaussian and tile, 2 products per pixel.
        e_row = math.exp(-0.5 * (ca * dx0 * dx0 + cc * dy0 * dy0) - cb * dx0 * dy0)
        s_row = math.exp(-ca * (dx0 + 0.5) - cb * dy0)
        s_col = math.exp(-cc * (dy0 + 0.5) - cb * dx0)
        qx = np.float64(srec[j, _R_QX])
        qy = np.float64(srec[j, _R_QY])
        qxy = np.float64(srec[j, _R_QXY])
        for py in range(gy0, gy1 + 1):
            r = py - y0
            lv = live[r]
            if (lv & boxspan) != 0:
                base = r * tw
                e = e_row
                s = s_row
                for lx in range(lx0, lx1 + 1):
                    if ((lv >> lx) & 1) != 0:
                        alpha = min(ALPHA_MAX, op * e)
                        if alpha >= ALPHA_MIN and _blend(acc, trans, base + lx, alpha, cr, cg, cbl, z):
                            lv &= ~(np.int64(1) << lx)
                            remaining -= 1
                    e *= s
                    s *= qx
                live[r] = lv
            e_row *= s_col
            s_col *= qy
            s_row *= qxy
        if remaining == 0:
            break
    for py in range(y0, y1):
        for px in range(x0, x1):
            p = (py - y0) * tw + (px - x0)
            tt = trans[p]
            a = 1.0 - tt
            out_rgb[py, px, 0] = acc[p, 0] + tt * bg[0]
            out_rgb[py, px, 1] = acc[p, 1] + tt * bg[1]
            out_rgb[py, px, 2] = acc[p, 2] + tt * bg[2]
            out_alpha[py, px] = a
            out_depth[py, px] = acc[p, 3] / a if a > 0.0 else 0.0


@njit(cache=True, parallel=True)
def _composite(tile_start, lists, srec, sreci, width, height, tiles_x, n_tiles, tile, bg,
               out_rgb, out_alpha, out_depth, nthreads, ctr):
    # tiles with the most intersections first, handed out one at a time
    cost = np.empty(n_tiles, np.int64)
    for t in range(n_tiles):
        cost[t] = tile_start[t + 1] - tile_start[t]
    order = np.argsort(-cost, kind="mergesort")
    for _w in prange(max(1, min(nthreads, n_tiles))):
        while True:
            i = _fetch_add(ctr, 0, 1)
            if i >= n_tiles:
                break
            _composite_tile(order[i], tile_start, lists, srec, sreci, width, height, tiles_x, tile,
                            bg, out_rgb, out_alpha, out_depth)


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------
def _as_f32(name: str, a: np.ndarray, shape: tuple) -> np.ndarray:
    a = np.asarray(a)
    if a.shape != shape:
        raise input_error("render", name, f"expected shape {shape}, got {a.shape}")
    return np.ascontiguousarray(a, dtype=np.float32)


def _check_args(means, quats_wxyz, scales, opacities, sh, viewmat, K, width, height, background,
                near, far, sh_degree):
    means = np.asarray(means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise input_error("render", "means", f"expected (N, 3), got {means.shape}")
    n = means.shape[0]
    means = _as_f32("means", means, (n, 3))
    quats = _as_f32("quats_wxyz", quats_wxyz, (n, 4))
    scales = _as_f32("scales", scales, (n, 3))
    opacities = _as_f32("opacities", opacities, (n,))
    sh = np.asarray(sh)
    if sh.ndim != 3 or sh.shape[0] != n or sh.shape[2] != 3:
        raise input_error("render", "sh", f"expected (N={n}, K, 3), got {sh.shape}")
    k = sh.shape[1]
    if sh_degree is None:
        deg = next((d for d in range(4) if (d + 1) ** 2 == k), None)
        if deg is None:
            raise input_error("render", "sh", f"K={k} coefficients is not (degree+1)^2 for degree 0..3")
    else:
        deg = int(sh_degree)
        if not 0 <= deg <= 3 or (deg + 1) ** 2 > k:
            raise input_error("render", "sh_degree", f"expected 0..3 with (degree+1)^2 <= K={k}, got {sh_degree}")
    sh = np.ascontiguousarray(sh, dtype=np.float32)
    viewmat = np.ascontiguousarray(viewmat, dtype=np.float64)
    if viewmat.shape != (4, 4):
        raise input_error("render", "viewmat", f"expected (4, 4) world-to-camera, got {viewmat.shape}")
    K = np.ascontiguousarray(K, dtype=np.float64)
    if K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise input_error("render", "K", f"expected (3, 3) intrinsics with fx, fy > 0, got {K}")
    width, height = int(width), int(height)
    if not (0 < width <= _MAX_SIZE and 0 < height <= _MAX_SIZE):
        raise input_error("render", "width/height", f"expected image sides in 1..{_MAX_SIZE}, got {width}x{height}")
    bg = np.asarray(background, dtype=np.float64).reshape(-1)
    if bg.shape != (3,):
        raise input_error("render", "background", f"expected 3 values, got {np.shape(background)}")
    if not (0.0 < near < far):
        raise input_error("render", "near/far", f"expected 0 < near < far, got {near}, {far}")
    return means, quats, scales, opacities, sh, deg, viewmat, K, width, height, bg


def camera_model_args(camera_model: str = "pinhole", distortion=None) -> tuple[bool, np.ndarray]:
    """``(fisheye, dist (4,) float64)`` of a camera model and its k1..k4 (checked)."""
    if camera_model not in ("pinhole", "fisheye"):
        raise input_error("render", "camera_model", f"expected 'pinhole' or 'fisheye', got {camera_model!r}")
    d = np.zeros(4) if distortion is None else np.asarray(distortion, dtype=np.float64).reshape(-1)
    if d.shape != (4,) or not np.all(np.isfinite(d)):
        raise input_error("render", "distortion", f"expected 4 finite coefficients k1..k4, got {distortion}")
    if camera_model == "pinhole" and np.any(d != 0):
        raise input_error("render", "distortion", "a pinhole camera takes no distortion")
    return camera_model == "fisheye", np.ascontiguousarray(d)


def render(
    means: np.ndarray,
    quats_wxyz: np.ndarray,
    scales: np.ndarray,
    opacities: np.ndarray,
    sh: np.ndarray,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    sh_degree: int | None = None,
    antialiased: bool = False,
    camera_model: str = "pinhole",
    distortion: Sequence[float] | np.ndarray | None = None,
) -> RenderResult:
    """Render 3D Gaussians into one pinhole or fisheye camera on the CPU (numba, all cores).

    Args:
        means: (N, 3) Gaussian centres, world frame, m.
        quats_wxyz: (N, 4) orientations, scalar first (normalised here, as gsplat does).
        scales: (N, 3) linear (activated) standard deviations along the local axes, m.
        opacities: (N,) activated opacities in 0..1.
        sh: (N, K, 3) SH colour coefficients, ``K = (degree+1)^2`` (``sh[:, 0]`` the DC term).
        viewmat: (4, 4) world-to-camera transform, OpenCV axes (x right, y down, z forward).
        K: (3, 3) intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (skew ignored), pixels.
        width: image width W, pixels (any size; need not be a multiple of 16).
        height: image height H, pixels.
        background: (3,) RGB composited behind the Gaussians as ``rgb + T * background``.
        near: Gaussians whose view-space z is not in ``(near, far)`` are culled, m
            (defaults: gsplat's 0.01 and 1e10).
        far: see ``near``, m.
        sh_degree: SH degree to evaluate (0..3, ``(sh_degree+1)^2 <= K``); default: the degree
            of ``sh``.
        antialiased: gsplat's ``rasterize_mode="antialiased"`` (Mip-Splatting's compensation):
            each opacity is multiplied by ``sqrt(det(S) / det(S + eps2d I))``, ``S`` the 2D
            covariance before the 0.3 px^2 dilation, so the dilation does not add energy. Scenes
            trained that way (spz flag ``antialiased``) need it.
        camera_model: ``"pinhole"`` or ``"fisheye"`` (Kannala-Brandt, see
            :mod:`fte.scene.cameras`): each Gaussian's mean goes through the model and its
            covariance through the model's Jacobian at the mean (EWA, as gsplat's fisheye path).
        distortion: (4,) fisheye k1..k4 (default zeros, the equidistant model).

    Returns:
        RenderResult with ``rgb`` (H, W, 3) float32, ``alpha`` (H, W) float32 (``1 - T``), and
        ``depth`` (H, W) float32, the expected view z (gsplat "ED"; 0 where alpha is 0);
        ``rgb_uint8`` gives the 8-bit image.

    Pixel ``(i, j)`` is sampled at ``(j + 0.5, i + 0.5)`` (gsplat's convention). Float arrays are
    converted to float32 (projection is computed in float64).
    """
    (means, quats, scales, opacities, sh, deg, viewmat, K, width, height, bg) = _check_args(
        means, quats_wxyz, scales, opacities, sh, viewmat, K, width, height, background, near, far,
        sh_degree)
    fisheye, dist = camera_model_args(camera_model, distortion)
    n = means.shape[0]
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    n_tiles = tiles_x * tiles_y
    rgb = np.empty((height, width, 3), np.float32)
    alpha = np.empty((height, width), np.float32)
    depth_img = np.empty((height, width), np.float32)

    rec = np.empty((n, _NREC), np.float32)
    reci = rec.view(np.int32)  # the same buffer: the pixel boxes are stored as int32
    depth = np.empty(n, np.float32)
    valid = np.empty(n, np.bool_)
    nthreads = numba.get_num_threads()
    ctr = np.zeros(16, np.int64)  # the kernels' work counters (see "work sharing")
    if n:
        _preprocess(means, quats, scales, opacities, sh, deg, viewmat, K, width, height,
                    float(near), float(far), EPS2D, bool(antialiased), rec, reci, depth, valid, nthreads,
                    ctr[0:1], _NO_MAP, _NO_KEEP, _GRAIN, fisheye, dist)
    ids = np.flatnonzero(valid).astype(np.int32)
    # depths are > near > 0, so their IEEE bits sort like the values
    order = _radix_argsort_u32(depth[ids].view(np.uint32), nthreads, ctr[1:9])
    sreci, boxes = _gather_sorted(ids[order], reci, nthreads, ctr[9:10])
    srec = sreci.view(np.float32)
    tile_start, lists = _bin_tiles(boxes, tiles_x, n_tiles, TILE_SIZE, nthreads, ctr[10:12])
    _composite(tile_start, lists, srec, sreci, width, height, tiles_x, n_tiles, TILE_SIZE, bg,
               rgb, alpha, depth_img, nthreads, ctr[12:13])
    return RenderResult(rgb=rgb, alpha=alpha, depth=depth_img)


def render_scene(scene: "GaussianScene", camera: "Camera", **kw) -> RenderResult:
    """Render a :class:`~fte.gaussians.GaussianScene` into a :class:`~fte.scene.cameras.Camera`.

    Keyword arguments go to :func:`render` (``background``, ``near``, ``far``, ``sh_degree``,
    ``antialiased``; the latter defaults to the scene's own ``antialiased`` flag).
    """
    kw.setdefault("antialiased", scene_antialiased(scene))
    kw.setdefault("camera_model", getattr(camera, "model", "pinhole"))
    kw.setdefault("distortion", getattr(camera, "distortion", None))
    return render(scene.means, scene.quats_wxyz, scene.scales, scene.opacities, scene.sh,
                  camera.viewmat, camera.K, camera.width, camera.height, **kw)


def scene_antialiased(scene) -> bool:
    """Whether ``scene`` was trained with antialiasing (its ``antialiased`` flag; False if absent)."""
    return bool(getattr(scene, "antialiased", False))
