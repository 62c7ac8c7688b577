"""Render many frames of one scene in which only a few rigid parts move, reusing work (exact).

A demo's frames show the same static Gaussians (table, background, fixed objects) every frame,
plus a few *parts* that may move: the movable objects and the gripper. :class:`IncrementalRenderer`
gives, frame by frame, the image the CPU renderer (:func:`fte.scene.render.cpu.render`) gives
for ``concat([static] + parts)``, bit for bit, doing less work:

* **No full-scene copy per frame.** The static scene is converted (float32, SH padded) once; the
  parts are projected on their own.
* **Static cameras** (``reuse=True``): the static Gaussians are projected, depth-sorted and binned
  into tiles once per camera pose and kept. Each frame only the parts are projected, sorted and
  binned; a tile is composited again only if a part whose *key* changed since the cached frame
  touches it now or touched it then (a part with an unchanged key has the same Gaussians, so the
  same records). Every other tile keeps its cached pixels. A recomposited tile's list is the merge
  of its static and part lists by (depth, index in the concatenated scene): the order of the full
  render's stable sort, so the result is the full render's.
* **Moving cameras** (``reuse=False``, e.g. a wrist camera): nothing of the previous frame is
  valid; the frame is rendered by the full pipeline over the static Gaussians and the parts,
  projected into one record buffer (same indices as the concatenated scene, so the same sort), with
  no concatenation of the scene and the projection's early frustum test.

Both paths composite with their own tile kernel, :func:`_composite_tile_lanes`: the arithmetic of
:func:`fte.scene.render.cpu._composite_tile` per pixel, in the same order, but with each
Gaussian's pixels done by one branch-free loop over a channel-major tile state, which LLVM turns
into vector instructions (the scalar loop's per-pixel branches cost more than its arithmetic). The
images are the same bit for bit; :func:`fte.scene.render.cpu.render` keeps the scalar kernel, the
reference the tests and ``benchmarks/bench_render_demo.py`` compare with.

Part keys are any hashable values with "equal keys => identical Gaussians" (e.g. the bytes of the
part's pose); the caller chooses them (:mod:`fte.scene.render.demos` uses object poses and the
gripper's pose and opening).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Hashable, Sequence

import numba
import numpy as np
from numba import njit, prange

from ...errors import input_error
from ...gaussians import GaussianScene
from .cpu import (
    _BOX_MARGIN,
    _FOV_CLAMP_EXTRA,
    _GRAIN,
    _MAX_SIZE,
    _NO_KEEP,
    _NO_MAP,
    _NREC,
    _POW_SAFE,
    _R_B,
    _R_BX,
    _R_BY,
    _R_CA,
    _R_CB,
    _R_CC,
    _R_G,
    _R_OP,
    _R_QX,
    _R_QXY,
    _R_QY,
    _R_R,
    _R_U,
    _R_V,
    _R_Z,
    ALPHA_MAX,
    ALPHA_MIN,
    EPS2D,
    FAR_PLANE,
    NEAR_PLANE,
    TILE_SIZE,
    T_MIN,
    RenderResult,
    _fetch_add,
    _gather_sorted,
    _power,
    _preprocess,
    camera_model_args,
    _unpack_box,
)

__all__ = ["Part", "IncrementalRenderer"]

#: Parts beyond this many share the last change bit (still exact, only less selective).
_MAX_BITS = 62
#: Static Gaussians per frustum-culling block (consecutive in a Morton order of the centres).
CULL_GRAIN = 256


def _morton_order(means: np.ndarray) -> np.ndarray:
    """A stable order of points along a 3D Morton (Z-order) curve over their bounding box (10 bits
    per axis), so consecutive points are near each other."""
    if len(means) == 0:
        return np.zeros(0, np.int64)
    m = np.asarray(means, np.float64)
    lo, hi = m.min(0), m.max(0)
    q = np.clip(((m - lo) / np.maximum(hi - lo, 1e-12) * 1023.0).astype(np.int64), 0, 1023)
    code = np.zeros(len(m), np.int64)
    for b in range(10):
        for a in range(3):
            code |= ((q[:, a] >> b) & 1) << (3 * b + a)
    return np.argsort(code, kind="stable")


@dataclass(frozen=True, eq=False)
class _Blocks:
    """Bounds of consecutive runs of ``grain`` Gaussians: centre (B, 3), radius of the centres
    (B,), largest scale (B,) and opacity (B,)."""

    centre: np.ndarray
    radius: np.ndarray
    smax: np.ndarray
    opmax: np.ndarray

    @staticmethod
    def of(means, scales, opacities, grain: int) -> "_Blocks":
        n = len(means)
        starts = np.arange(0, n, grain)
        m = np.asarray(means, np.float64)
        lo = np.minimum.reduceat(m, starts, axis=0)
        hi = np.maximum.reduceat(m, starts, axis=0)
        c = 0.5 * (lo + hi)
        d = np.linalg.norm(m - np.repeat(c, np.diff(np.r_[starts, n]), axis=0), axis=1)
        return _Blocks(c, np.maximum.reduceat(d, starts), np.maximum.reduceat(np.asarray(scales, np.float64).max(1), starts),
                       np.maximum.reduceat(np.asarray(opacities, np.float64), starts))

    def keep(self, viewmat, K, width, height, near, far, eps2d) -> np.ndarray:
        """(B,) bool: False only for blocks of which no Gaussian can pass the projection's
        cheap tests (depth in (near, far), opacity-aware box overlapping the image).

        Each test of ``_preprocess`` implies a half-space on the Gaussian's view-space centre
        ``t`` (the box half-width is at most ``fx a / t_z + b``, ``a = s sqrt(k2 (1 + xz_lim^2))``,
        ``b = sqrt(k2 eps2d) + margins``, multiplied through by ``t_z > 0``); a block is dropped
        when its ball of centres lies outside one of them."""
        if len(self.radius) == 0:
            return np.zeros(0, np.bool_)
        r, tv = viewmat[:3, :3], viewmat[:3, 3]
        t = self.centre @ r.T + tv
        rad = self.radius * (1 + 1e-6) + 1e-6
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        lim_x = max((width - cx) / fx, cx / fx) + _FOV_CLAMP_EXTRA * 0.5 * width / fx
        lim_y = max((height - cy) / fy, cy / fy) + _FOV_CLAMP_EXTRA * 0.5 * height / fy
        k2 = 2.0 * np.log(np.maximum(self.opmax, ALPHA_MIN) / ALPHA_MIN)
        ax = self.smax * np.sqrt(k2 * (1.0 + lim_x * lim_x)) * (1 + 1e-6)
        ay = self.smax * np.sqrt(k2 * (1.0 + lim_y * lim_y)) * (1 + 1e-6)
        b = np.sqrt(k2 * eps2d) + 2 * _BOX_MARGIN + 1e-3
        ok = (t[:, 2] + rad > near) & (t[:, 2] - rad < far)
        for nx, ny, nz, a, f in ((fx, 0.0, cx + b - 0.5, ax, fx), (-fx, 0.0, width - 0.5 + b - cx, ax, fx),
                                 (0.0, fy, cy + b - 0.5, ay, fy), (0.0, -fy, height - 0.5 + b - cy, ay, fy)):
            ok &= nx * t[:, 0] + ny * t[:, 1] + nz * t[:, 2] + rad * np.sqrt(nx * nx + ny * ny + nz * nz) + f * a >= 0
        return ok


@dataclass(frozen=True, eq=False)
class Part:
    """One rigid moving part of a frame.

    Attributes
    ----------
    key : hashable
        Equal keys mean identical Gaussians (e.g. the pose the part was placed at).
    scene : GaussianScene
        The part's Gaussians in the world frame, at this frame's pose.
    """

    key: Hashable
    scene: GaussianScene


@dataclass(eq=False)
class _StaticView:
    """The static scene projected, sorted and binned for one camera pose, and the last frame."""

    viewmat: np.ndarray
    K: np.ndarray
    width: int
    height: int
    cam_model: tuple  # (fisheye, k1..k4 bytes): the projection the records were made with
    m_s: int  # visible static Gaussians
    srec_all: np.ndarray  # (m_s + capacity, NREC) int32: static sorted records, then the parts'
    ts_s: np.ndarray
    lists_s: np.ndarray
    zs_s: np.ndarray  # (len(lists_s),) float32: view depth of each list entry, for the merge
    rgb: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    keys: tuple | None = None
    mask: np.ndarray | None = None  # (n_tiles,) int64: change bits of the parts in each tile
    # per tile, the compositing state after its first ck_pos static entries (-1: none), see
    # _composite_tile_ckpt; (n_tiles,), (n_tiles, 7 * 256), (n_tiles, 16), (n_tiles,)
    ck_pos: np.ndarray | None = None
    ck_st: np.ndarray | None = None
    ck_live: np.ndarray | None = None
    ck_rem: np.ndarray | None = None


# ----------------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _plan_tiles(ts_s, lists_s, zs_s, ts_d, lists_d, bits_d, z_d, m_s, prev_mask, changed, all_dirty):
    """The tiles to composite again and their merged (depth, index) lists.

    ``zs_s``: the view depth of each static list entry; ``bits_d``, ``z_d`` (m_d,): the change
    bit and depth of each depth-sorted part record. Returns the tiles' bit masks this frame, the
    dirty tiles, (tile_start (n_tiles + 1,), lists) over the records (static at 0..m_s, the
    parts' after), empty for clean tiles, and ``first`` (n_tiles,): how many of a dirty tile's
    entries come before its first part entry (they are its first static entries, in order).
    """
    n_tiles = ts_s.shape[0] - 1
    cur = np.zeros(n_tiles, np.int64)
    for t in range(n_tiles):
        m = np.int64(0)
        for k in range(ts_d[t], ts_d[t + 1]):
            m |= bits_d[lists_d[k]]
        cur[t] = m
    dirty = np.empty(n_tiles, np.int64)
    nd = 0
    for t in range(n_tiles):
        if all_dirty or ((cur[t] | prev_mask[t]) & changed) != 0:
            dirty[nd] = t
            nd += 1
    tile_start = np.zeros(n_tiles + 1, np.int64)
    for i in range(nd):
        t = dirty[i]
        tile_start[t + 1] = (ts_s[t + 1] - ts_s[t]) + (ts_d[t + 1] - ts_d[t])
    for t in range(n_tiles):
        tile_start[t + 1] += tile_start[t]
    lists = np.empty(tile_start[n_tiles], np.int32)
    first = np.zeros(n_tiles, np.int64)
    for i in range(nd):
        t = dirty[i]
        a, ae = ts_s[t], ts_s[t + 1]
        b, be = ts_d[t], ts_d[t + 1]
        o = tile_start[t]
        if b == be:  # no part here: every entry is static
            first[t] = ae - a
        else:
            while a < ae and zs_s[a] <= z_d[lists_d[b]]:  # the static entries in front of every part's
                lists[o] = lists_s[a]
                a += 1
                o += 1
            first[t] = o - tile_start[t]
        while a < ae and b < be:
            ja = lists_s[a]
            jb = lists_d[b] + m_s
            # ties: the static Gaussian comes first (it precedes the parts in the scene)
            if zs_s[a] <= z_d[jb - m_s]:
                lists[o] = ja
                a += 1
            else:
                lists[o] = jb
                b += 1
            o += 1
        while a < ae:
            lists[o] = lists_s[a]
            a += 1
            o += 1
        while b < be:
            lists[o] = lists_d[b] + m_s
            b += 1
            o += 1
    return cur, dirty[:nd], tile_start, lists, first


@njit(cache=True, nogil=True)
def _argsort_u32(keys):
    """Stable argsort (int32) of uint32 ``keys`` (the permutation of
    :func:`fte.scene.render.cpu._radix_argsort_u32`): LSD radix in one thread, three passes of
    11, 11 and 10 bits, a pass skipped where every key has the same digit. For the few ten
    thousand Gaussians of a frame the parallel sort's eight thread launches cost more than the
    sorting."""
    n = keys.shape[0]
    k_a = keys.copy()
    k_b = np.empty_like(keys)
    i_a = np.arange(n).astype(np.int32)
    i_b = np.empty(n, np.int32)
    for p in range(3):
        shift = np.uint32(11 * p)
        mask = np.uint32(2047)
        count = np.zeros(2049, np.int64)
        for j in range(n):
            count[((k_a[j] >> shift) & mask) + 1] += 1
        if count.max() == n:
            continue
        for d in range(2048):
            count[d + 1] += count[d]
        for j in range(n):
            d = (k_a[j] >> shift) & mask
            pos = count[d]
            count[d] = pos + 1
            k_b[pos] = k_a[j]
            i_b[pos] = i_a[j]
        k_a, k_b = k_b, k_a
        i_a, i_b = i_b, i_a
    return i_a


@njit(cache=True, nogil=True)
def _bin_tiles16(boxes, tiles_x, n_tiles):
    """:func:`fte.scene.render.cpu._bin_tiles` for 16-pixel tiles (the same ``tile_start`` and
    ``lists``), in one thread, with tile indices by shifts instead of divisions by a run-time tile
    size (about half the cost)."""
    m = boxes.shape[0]
    tile_start = np.zeros(n_tiles + 1, np.int64)
    for j in range(m):
        bx, by = boxes[j, 0], boxes[j, 1]
        tx0, tx1 = (bx & 0xFFFF) >> 4, bx >> 20
        for ty in range((by & 0xFFFF) >> 4, (by >> 20) + 1):
            for t in range(ty * tiles_x + tx0, ty * tiles_x + tx1 + 1):
                tile_start[t + 1] += 1
    for t in range(n_tiles):
        tile_start[t + 1] += tile_start[t]
    fill = tile_start[:-1].copy()
    lists = np.empty(tile_start[n_tiles], np.int32)
    for j in range(m):
        bx, by = boxes[j, 0], boxes[j, 1]
        tx0, tx1 = (bx & 0xFFFF) >> 4, bx >> 20
        for ty in range((by & 0xFFFF) >> 4, (by >> 20) + 1):
            for t in range(ty * tiles_x + tx0, ty * tiles_x + tx1 + 1):
                lists[fill[t]] = j
                fill[t] += 1
    return tile_start, lists


# A tile's compositing state, channel after channel, each channel the tile's 256 pixels row-major:
# transmittance, r, g, b, depth sum, the Gaussian factor exp(power) of the Gaussian being added,
# and a live flag (1 while the pixel composites; 0 once stopped, and for pixels off the image).
# A Gaussian's rows are then one contiguous range of every channel, at fixed distances from one
# another, which LLVM vectorises without alias checks.
_L = TILE_SIZE
_P = _L * _L
_S_T, _S_R, _S_G, _S_B, _S_Z, _S_E, _S_V = (c * _P for c in range(7))
if _L != 16:  # live rows are int64 bit sets, lanes are found as q & 15
    raise ImportError("incremental compositor expects 16-pixel tiles")


@njit(cache=True, inline="always")
def _add_gaussian(st, q0, q1, lx0, lx1, op, cr, cg, cb, z):
    """Add one Gaussian to the tile pixels ``q0 .. q1 - 1`` (row-major, a multiple of 4 long)
    that lie in its columns ``lx0 .. lx1`` and are live; the Gaussian factor is in ``_S_E``.

    Per pixel this is exactly the scalar compositor's arithmetic
    (:func:`fte.scene.render.cpu._composite_tile`), written without branches (other pixels keep
    their state), so it runs as vector instructions. Returns how many pixels stopped
    (``T (1 - alpha) < T_MIN``: not added, done).
    """
    nstop = 0
    span = lx1 - lx0
    sq = st[q0:]
    for i in range(q1 - q0):
        alpha = min(ALPHA_MAX, op * sq[_S_E + i])
        t_old = sq[_S_T + i]
        t_new = t_old * (1.0 - alpha)
        d = ((q0 + i) & (_L - 1)) - lx0
        hit = (d >= 0) & (d <= span) & (sq[_S_V + i] != 0.0) & (alpha >= ALPHA_MIN)
        add = hit & (t_new >= T_MIN)
        stop = hit & (t_new < T_MIN)
        nstop += np.int64(stop)
        w = alpha * t_old
        r0 = sq[_S_R + i]
        g0 = sq[_S_G + i]
        b0 = sq[_S_B + i]
        z0 = sq[_S_Z + i]
        v0 = sq[_S_V + i]
        sq[_S_R + i] = r0 + w * cr if add else r0
        sq[_S_G + i] = g0 + w * cg if add else g0
        sq[_S_B + i] = b0 + w * cb if add else b0
        sq[_S_Z + i] = z0 + w * z if add else z0
        sq[_S_T + i] = t_new if add else t_old
        sq[_S_V + i] = 0.0 if stop else v0
    return nstop


@njit(cache=True, inline="always")
def _tile_frame(t, width, height, tiles_x):
    """Pixel rectangle of tile ``t``: x0, y0, x1, y1 (exclusive), width, height."""
    ty, tx = t // tiles_x, t % tiles_x
    x0, y0 = tx * _L, ty * _L
    x1, y1 = min(x0 + _L, width), min(y0 + _L, height)
    return x0, y0, x1, y1, x1 - x0, y1 - y0


@njit(cache=True, inline="always")
def _tile_start_state(tw, th):
    """A fresh tile state (nothing composited): ``st``, ``live`` (bit ``x - x0`` of ``live[row]``
    set while that pixel still composites) and the number of live pixels."""
    st = np.zeros(7 * _P)
    st[_S_T:_S_T + _P] = 1.0
    for r in range(th):
        st[_S_V + r * _L:_S_V + r * _L + tw] = 1.0
    live = np.full(_L, (np.int64(1) << tw) - 1)
    return st, live, tw * th


@njit(cache=True, inline="always")
def _composite_entries(st, live, remaining, k0, k1, lists, srec, sreci, x0, y0, x1, y1, tw):
    """Composite the Gaussians ``lists[k0:k1]`` into a tile's state (front to back), the
    per-Gaussian step of :func:`_composite_tile_lanes`; returns the pixels still live.

    The Gaussian factors of a row are formed by the same recurrence, in the same order, from the
    same starting values (the first row with a live pixel in the box, as there), so every pixel
    sees the same numbers; pixels of the box's rows outside its columns, or already stopped, are
    computed and thrown away instead of skipped.
    """
    if remaining == 0:
        return remaining
    for k in range(k0, k1):
        j = lists[k]
        bx0, bx1, by0, by1 = _unpack_box(sreci[j, _R_BX], sreci[j, _R_BY])
        gy0, gy1 = max(by0, y0), min(by1, y1 - 1)
        gx0, gx1 = max(bx0, x0), min(bx1, x1 - 1)
        if gx0 > gx1 or gy0 > gy1:
            continue
        lx0, lx1 = gx0 - x0, gx1 - x0
        boxspan = ((np.int64(1) << (lx1 - lx0 + 1)) - 1) << lx0
        while gy0 <= gy1 and (live[gy0 - y0] & boxspan) == 0:
            gy0 += 1
        if gy0 > gy1:
            continue
        while (live[gy1 - y0] & boxspan) == 0:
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
        pmin = min(min(_power(dx0, dy0, ca, cb, cc), _power(dx1, dy0, ca, cb, cc)),
                   min(_power(dx0, dy1, ca, cb, cc), _power(dx1, dy1, ca, cb, cc)))
        if pmin < -_POW_SAFE:  # exp per pixel (see cpu._composite_tile)
            for py in range(gy0, gy1 + 1):
                dy = py + 0.5 - v
                b = _S_E + (py - y0) * _L
                for lx in range(lx0, lx1 + 1):
                    st[b + lx] = math.exp(_power(x0 + lx + 0.5 - u, dy, ca, cb, cc))
        else:
            e_row = math.exp(-0.5 * (ca * dx0 * dx0 + cc * dy0 * dy0) - cb * dx0 * dy0)
            # the steps along a row and down a column (not needed, so not formed, for a box one
            # pixel wide or one row high: the values used are the same)
            s_row = math.exp(-ca * (dx0 + 0.5) - cb * dy0) if lx1 > lx0 else 1.0
            s_col = math.exp(-cc * (dy0 + 0.5) - cb * dx0) if gy1 > gy0 else 1.0
            qx = np.float64(srec[j, _R_QX])
            qy = np.float64(srec[j, _R_QY])
            qxy = np.float64(srec[j, _R_QXY])
            for py in range(gy0, gy1 + 1):
                if (live[py - y0] & boxspan) != 0:
                    e = e_row
                    s = s_row
                    b = _S_E + (py - y0) * _L
                    for lx in range(lx0, lx1 + 1):
                        st[b + lx] = e
                        e *= s
                        s *= qx
                e_row *= s_col
                s_col *= qy
                s_row *= qxy
        cr, cg, cbl, z = (np.float64(srec[j, _R_R]), np.float64(srec[j, _R_G]), np.float64(srec[j, _R_B]),
                          np.float64(srec[j, _R_Z]))
        # the box's columns rounded out to whole groups of 4 pixels (rows are 16 long): row by row
        # if that is narrower than a row, else the box's rows in one run
        a0, a1 = lx0 & ~3, (lx1 + 4) & ~3
        if a1 - a0 < _L and gy1 > gy0:
            nstop = 0
            for r in range(gy0 - y0, gy1 - y0 + 1):
                nstop += _add_gaussian(st, r * _L + a0, r * _L + a1, lx0, lx1, op, cr, cg, cbl, z)
        else:
            nstop = _add_gaussian(st, (gy0 - y0) * _L + a0, (gy1 - y0) * _L + a1, lx0, lx1, op, cr, cg, cbl, z)
        if nstop != 0:
            remaining -= nstop
            for r in range(gy0 - y0, gy1 - y0 + 1):
                lv = np.int64(0)
                for lx in range(tw):
                    lv |= np.int64(st[_S_V + r * _L + lx] != 0.0) << lx
                live[r] = lv
            if remaining == 0:
                break
    return remaining


@njit(cache=True, inline="always")
def _tile_write(st, x0, y0, x1, y1, bg, out_rgb, out_alpha, out_depth):
    """A tile's pixels from its state: colour over the background, alpha, expected depth."""
    for py in range(y0, y1):
        for px in range(x0, x1):
            p = (py - y0) * _L + (px - x0)
            tt = st[_S_T + p]
            a = 1.0 - tt
            out_rgb[py, px, 0] = st[_S_R + p] + tt * bg[0]
            out_rgb[py, px, 1] = st[_S_G + p] + tt * bg[1]
            out_rgb[py, px, 2] = st[_S_B + p] + tt * bg[2]
            out_alpha[py, px] = a
            out_depth[py, px] = st[_S_Z + p] / a if a > 0.0 else 0.0


@njit(cache=True)
def _composite_tile_lanes(t, tile_start, lists, srec, sreci, width, height, tiles_x, bg,
                          out_rgb, out_alpha, out_depth):
    """:func:`fte.scene.render.cpu._composite_tile`, bit for bit, with the per-pixel work of each
    Gaussian done by :func:`_add_gaussian` (vectorised) instead of a branchy scalar loop
    (:func:`_composite_entries`)."""
    x0, y0, x1, y1, tw, th = _tile_frame(t, width, height, tiles_x)
    st, live, remaining = _tile_start_state(tw, th)
    _composite_entries(st, live, remaining, tile_start[t], tile_start[t + 1], lists, srec, sreci, x0, y0, x1, y1, tw)
    _tile_write(st, x0, y0, x1, y1, bg, out_rgb, out_alpha, out_depth)


@njit(cache=True, nogil=True, parallel=True)
def _composite_some(tiles, tile_start, lists, srec, sreci, width, height, tiles_x, bg,
                    out_rgb, out_alpha, out_depth, nthreads, ctr):
    """:func:`fte.scene.render.cpu._composite` (same pixels, bit for bit) over the listed tiles,
    by :func:`_composite_tile_lanes`."""
    n = tiles.shape[0]
    cost = np.empty(n, np.int64)
    for i in range(n):
        t = tiles[i]
        cost[i] = tile_start[t + 1] - tile_start[t]
    order = np.argsort(-cost, kind="mergesort")
    for _w in prange(max(1, min(nthreads, n))):
        while True:
            i = _fetch_add(ctr, 0, 1)
            if i >= n:
                break
            _composite_tile_lanes(tiles[order[i]], tile_start, lists, srec, sreci, width, height, tiles_x,
                                  bg, out_rgb, out_alpha, out_depth)


#: A tile keeps a checkpoint of its state only after this many static entries (a shorter prefix
#: costs less to composite again than to copy).
_CK_MIN = 64


@njit(cache=True)
def _composite_tile_ckpt(t, tile_start, lists, first, srec, sreci, width, height, tiles_x, bg,
                         out_rgb, out_alpha, out_depth, ck_pos, ck_st, ck_live, ck_rem):
    """:func:`_composite_tile_lanes` of a static camera's tile, resuming from the tile's checkpoint.

    The first ``first[t]`` entries of the tile's merged list are its first static entries, in
    the static list's order (nothing of a part comes before them), so the state after the first
    ``c <= first[t]`` of them is the same in every frame of this camera pose: the checkpoint
    (``ck_pos[t] = c``, the state ``ck_st[t]``, ``ck_live[t]``, ``ck_rem[t]``; ``c = -1``: none)
    holds it, and compositing continues from it, with the same arithmetic on the same values as
    from the start (same pixels, bit for bit). The checkpoint is (re)taken on the way, at
    ``first - first // 8`` (slack for the part moving forward next frame), when there is none
    usable or it lies more than a quarter of the prefix back.
    """
    x0, y0, x1, y1, tw, th = _tile_frame(t, width, height, tiles_x)
    f = first[t]
    k0 = tile_start[t]
    c = ck_pos[t]
    if 0 <= c <= f:
        st = ck_st[t].copy()
        live = ck_live[t].copy()
        remaining = ck_rem[t]
        take = f - c > max(_CK_MIN, f >> 2)
    else:
        st, live, remaining = _tile_start_state(tw, th)
        c = 0
        take = True
    rec = f - (f >> 3)
    if take and rec >= _CK_MIN:
        remaining = _composite_entries(st, live, remaining, k0 + c, k0 + rec, lists, srec, sreci, x0, y0, x1, y1, tw)
        ck_st[t, :] = st
        ck_live[t, :] = live
        ck_rem[t] = remaining
        ck_pos[t] = rec
        c = rec
    _composite_entries(st, live, remaining, k0 + c, tile_start[t + 1], lists, srec, sreci, x0, y0, x1, y1, tw)
    _tile_write(st, x0, y0, x1, y1, bg, out_rgb, out_alpha, out_depth)


@njit(cache=True, nogil=True, parallel=True)
def _composite_some_ckpt(tiles, tile_start, lists, first, srec, sreci, width, height, tiles_x, bg,
                         out_rgb, out_alpha, out_depth, nthreads, ctr, ck_pos, ck_st, ck_live, ck_rem):
    """:func:`_composite_some` by :func:`_composite_tile_ckpt` (each tile resumes from its checkpoint)."""
    n = tiles.shape[0]
    cost = np.empty(n, np.int64)
    for i in range(n):
        t = tiles[i]
        c = ck_pos[t]
        cost[i] = tile_start[t + 1] - tile_start[t] - (c if 0 <= c <= first[t] else 0)
    order = np.argsort(-cost, kind="mergesort")
    for _w in prange(max(1, min(nthreads, n))):
        while True:
            i = _fetch_add(ctr, 0, 1)
            if i >= n:
                break
            _composite_tile_ckpt(tiles[order[i]], tile_start, lists, first, srec, sreci, width, height, tiles_x,
                                 bg, out_rgb, out_alpha, out_depth, ck_pos, ck_st, ck_live, ck_rem)


# ----------------------------------------------------------------------------------------------
# the renderer
# ----------------------------------------------------------------------------------------------
def _f32(a):
    return np.ascontiguousarray(a, dtype=np.float32)


class IncrementalRenderer:
    """Frames of ``static`` plus moving parts, equal to the CPU renderer's full render.

    Parameters
    ----------
    static : GaussianScene
        The Gaussians that never move (world frame). In the scene a frame stands for, they come
        first, then the parts in the order given to :meth:`render`.
    sh_degree : int, optional
        SH degree evaluated (as ``render(sh_degree=...)``); default: ``static``'s. Parts with
        fewer coefficients are padded with zeros, as ``GaussianScene.concat`` does.
    background : (3,) RGB behind the Gaussians.
    near, far : float
        Clipping planes, m (defaults as :func:`fte.scene.render.cpu.render`).
    antialiased : bool
        gsplat's antialiased mode (see :func:`fte.scene.render.cpu.render`).

    Notes
    -----
    Each camera (``camera``, any hashable) keeps its own cache: one static projection and the
    last frame's tiles, about ``64 * visible static Gaussians`` bytes plus three images.
    """

    def __init__(self, static: GaussianScene, *, sh_degree: int | None = None,
                 background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0), near: float = NEAR_PLANE,
                 far: float = FAR_PLANE, antialiased: bool = False):
        deg = static.sh_degree if sh_degree is None else int(sh_degree)
        if not 0 <= deg <= 3:
            raise input_error("IncrementalRenderer", "sh_degree", f"expected 0..3, got {sh_degree}")
        if not (0.0 < near < far):
            raise input_error("IncrementalRenderer", "near/far", f"expected 0 < near < far, got {near}, {far}")
        self.sh_degree = deg
        self.k_sh = max((deg + 1) ** 2, static.sh.shape[1])
        self.background = np.asarray(background, dtype=np.float64).reshape(3)
        self.near, self.far, self.antialiased = float(near), float(far), bool(antialiased)
        # the static Gaussians in a Morton order, in blocks that the projection can skip whole;
        # their records still go to their own index (outmap), so sorting and ties are unchanged
        perm = _morton_order(static.means)
        self._perm = perm.astype(np.int32)
        self._static = tuple(np.ascontiguousarray(a[perm]) for a in self._arrays([static]))
        self._blocks = _Blocks.of(self._static[0], self._static[2], self._static[3], CULL_GRAIN)
        self.n_static = static.n
        self._views: dict = {}
        self._buf = None
        self._parts_keys: tuple | None = None
        self._parts_arrays = None
        self._parts_deg = deg

    # -- data ------------------------------------------------------------------------------
    def _arrays(self, scenes: Sequence[GaussianScene], k_sh: int | None = None):
        """(means, quats, scales, opacities, sh padded to ``k_sh`` (default :attr:`k_sh`)) float32
        of the joined scenes."""
        k_sh = self.k_sh if k_sh is None else k_sh
        if not scenes:
            z = np.zeros
            return (z((0, 3), np.float32), z((0, 4), np.float32), z((0, 3), np.float32), z(0, np.float32),
                    z((0, k_sh, 3), np.float32))
        sh = [np.pad(np.asarray(s.sh, np.float32), ((0, 0), (0, k_sh - s.sh.shape[1]), (0, 0))) for s in scenes]
        return (_f32(np.concatenate([s.means for s in scenes])), _f32(np.concatenate([s.quats_wxyz for s in scenes])),
                _f32(np.concatenate([s.scales for s in scenes])), _f32(np.concatenate([s.opacities for s in scenes])),
                _f32(np.concatenate(sh)))

    def _parts(self, parts: Sequence[Part]):
        keys = tuple(p.key for p in parts)
        if keys != self._parts_keys:  # shared by every camera of a frame
            # The parts' SH is evaluated to their own degree (the arm and objects: 0), not padded
            # with zeros to the static scene's: the terms dropped are products with those zeros,
            # whose sum adds exactly 0 to the colour, so the records are the same.
            k_p = max([p.scene.sh.shape[1] for p in parts] + [1])
            deg = min(self.sh_degree, math.isqrt(k_p - 1))  # the lowest degree using every coefficient
            arrays = self._arrays([p.scene for p in parts], k_sh=max(k_p, (deg + 1) ** 2))
            bits = np.concatenate([np.full(p.scene.n, np.int64(1) << min(i, _MAX_BITS), np.int64)
                                   for i, p in enumerate(parts)]) if parts else np.zeros(0, np.int64)
            self._parts_arrays, self._parts_bits, self._parts_keys = arrays, bits, keys
            self._parts_deg = deg
        return self._parts_arrays, self._parts_bits, keys

    def _project(self, arrays, viewmat, K, width, height, rec, reci, depth, valid, ctr, cam=(False, None)):
        """Records of ``arrays`` (the static scene: frustum-culled by blocks, into the original
        slots; ``valid`` must be False on entry). ``cam``: ``(fisheye, dist (4,))``."""
        means, quats, scales, opac, sh = arrays
        if not len(means):
            return
        fisheye, dist = cam[0], (np.zeros(4) if cam[1] is None else cam[1])
        if arrays is self._static:
            outmap, grain = self._perm, CULL_GRAIN
            # the block test's half-spaces are the pinhole frustum's: a fisheye keeps every block
            keep = (np.ones(len(self._blocks.radius), np.bool_) if fisheye
                    else self._blocks.keep(viewmat, K, width, height, self.near, self.far, EPS2D))
        else:
            outmap, keep, grain = _NO_MAP, _NO_KEEP, _GRAIN
        deg = self.sh_degree if arrays is self._static else self._parts_deg
        _preprocess(means, quats, scales, opac, sh, deg, viewmat, K, width, height,
                    self.near, self.far, EPS2D, self.antialiased, rec, reci, depth, valid,
                    numba.get_num_threads(), ctr, outmap, keep, grain, bool(fisheye), dist)

    def _sorted(self, arrays, viewmat, K, width, height, cam=(False, None)):
        """Project, depth-sort and gather: (ids (m,), sorted records (m, NREC) int32, boxes (m, 2))."""
        n = len(arrays[0])
        rec = np.empty((n, _NREC), np.float32)
        reci = rec.view(np.int32)
        depth = np.empty(n, np.float32)
        valid = np.zeros(n, np.bool_)
        ctr = np.zeros(16, np.int64)
        nt = numba.get_num_threads()
        self._project(arrays, viewmat, K, width, height, rec, reci, depth, valid, ctr[0:1], cam)
        ids = np.flatnonzero(valid).astype(np.int32)
        order = _argsort_u32(depth[ids].view(np.uint32))
        sreci, boxes = _gather_sorted(ids[order], reci, nt, ctr[9:10])
        return ids[order], sreci, boxes

    # -- rendering -------------------------------------------------------------------------
    def render(self, camera: Hashable, viewmat: np.ndarray, K: np.ndarray, width: int, height: int,
               parts: Sequence[Part] = (), *, reuse: bool = True, camera_model: str = "pinhole",
               distortion=None) -> RenderResult:
        """One frame: the static scene and ``parts`` seen by a pinhole or fisheye camera.

        Parameters
        ----------
        camera : hashable
            Which camera (each keeps its own cache).
        viewmat : (4, 4) world-to-camera, OpenCV axes.
        K : (3, 3) intrinsics, pixels.
        width, height : int, pixels.
        parts : sequence of Part
            The moving parts of this frame, in scene order.
        reuse : bool
            Keep and reuse the static projection and the last frame for this camera (for a camera
            that stays put across frames). ``False`` for a camera that moves every frame.
        camera_model, distortion : as :func:`fte.scene.render.cpu.render`.

        Returns
        -------
        RenderResult
            Equal to ``render(concat([static, *parts]), ...)`` of :mod:`fte.scene.render.cpu`.
        """
        viewmat = np.ascontiguousarray(viewmat, dtype=np.float64)
        K = np.ascontiguousarray(K, dtype=np.float64)
        width, height = int(width), int(height)
        if viewmat.shape != (4, 4) or K.shape != (3, 3) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise input_error("IncrementalRenderer.render", "viewmat/K", "expected (4, 4) and (3, 3) with fx, fy > 0")
        if not (0 < width <= _MAX_SIZE and 0 < height <= _MAX_SIZE):
            raise input_error("IncrementalRenderer.render", "width/height", f"expected 1..{_MAX_SIZE}, got {width}x{height}")
        cam = camera_model_args(camera_model, distortion)
        arrays, bits, keys = self._parts(parts)
        if not reuse:
            self._views.pop(camera, None)
            return self._render_full(arrays, viewmat, K, width, height, cam)
        view = self._views.get(camera)
        ckey = (cam[0], cam[1].tobytes())
        if view is None or not (np.array_equal(view.viewmat, viewmat) and np.array_equal(view.K, K)
                                and view.width == width and view.height == height and view.cam_model == ckey):
            view = self._views[camera] = self._static_view(viewmat, K, width, height, cam)
        return self._render_cached(view, arrays, bits, keys)

    def _render_full(self, arrays, viewmat, K, width, height, cam=(False, None)) -> RenderResult:
        """The full pipeline over static + parts in one record buffer (the concatenated scene's
        indices), without concatenating the scene."""
        n_s, n_d = self.n_static, len(arrays[0])
        n = n_s + n_d
        tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        n_tiles = tiles_x * ((height + TILE_SIZE - 1) // TILE_SIZE)
        if self._buf is None or len(self._buf[0]) < n:  # kept across frames (only valid slots are read)
            self._buf = (np.empty((n, _NREC), np.float32), np.empty(n, np.float32), np.empty(n, np.bool_))
        rec, depth, valid = self._buf[0][:n], self._buf[1][:n], self._buf[2][:n]
        reci = rec.view(np.int32)
        valid[:] = False
        ctr = np.zeros(16, np.int64)
        nt = numba.get_num_threads()
        self._project(self._static, viewmat, K, width, height, rec[:n_s], reci[:n_s], depth[:n_s], valid[:n_s],
                      ctr[0:1], cam)
        self._project(arrays, viewmat, K, width, height, rec[n_s:], reci[n_s:], depth[n_s:], valid[n_s:],
                      ctr[13:14], cam)
        ids = np.flatnonzero(valid).astype(np.int32)
        order = _argsort_u32(depth[ids].view(np.uint32))
        sreci, boxes = _gather_sorted(ids[order], reci, nt, ctr[9:10])
        tile_start, lists = _bin_tiles16(boxes, tiles_x, n_tiles)
        rgb = np.empty((height, width, 3), np.float32)
        alpha = np.empty((height, width), np.float32)
        dimg = np.empty((height, width), np.float32)
        _composite_some(np.arange(n_tiles), tile_start, lists, sreci.view(np.float32), sreci, width, height,
                        tiles_x, self.background, rgb, alpha, dimg, nt, ctr[12:13])
        return RenderResult(rgb=rgb, alpha=alpha, depth=dimg)

    def _static_view(self, viewmat, K, width, height, cam=(False, None)) -> _StaticView:
        tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        n_tiles = tiles_x * ((height + TILE_SIZE - 1) // TILE_SIZE)
        _, sreci, boxes = self._sorted(self._static, viewmat, K, width, height, cam)
        ts_s, lists_s = _bin_tiles16(boxes, tiles_x, n_tiles)
        return _StaticView(viewmat=viewmat.copy(), K=K.copy(), width=width, height=height,
                           cam_model=(bool(cam[0]), (np.zeros(4) if cam[1] is None else cam[1]).tobytes()),
                           m_s=len(sreci),
                           srec_all=sreci, ts_s=ts_s, lists_s=lists_s,
                           zs_s=np.ascontiguousarray(sreci.view(np.float32)[lists_s, _R_Z]),
                           rgb=np.empty((height, width, 3), np.float32),
                           alpha=np.empty((height, width), np.float32),
                           depth=np.empty((height, width), np.float32),
                           ck_pos=np.full(n_tiles, -1, np.int64), ck_st=np.empty((n_tiles, 7 * _P)),
                           ck_live=np.empty((n_tiles, _L), np.int64), ck_rem=np.zeros(n_tiles, np.int64))

    def _render_cached(self, view: _StaticView, arrays, bits, keys) -> RenderResult:
        width, height = view.width, view.height
        tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
        n_tiles = tiles_x * ((height + TILE_SIZE - 1) // TILE_SIZE)
        nt = numba.get_num_threads()
        ids_d, sreci_d, boxes_d = self._sorted(arrays, view.viewmat, view.K, width, height,
                                               (view.cam_model[0], np.frombuffer(view.cam_model[1])))
        m_s, m_d = view.m_s, len(sreci_d)
        if len(view.srec_all) < m_s + m_d:  # room for the parts' records after the static ones
            grown = np.empty((m_s + max(m_d, 2 * (len(view.srec_all) - m_s)), _NREC), np.int32)
            grown[:m_s] = view.srec_all[:m_s]
            view.srec_all = grown
        view.srec_all[m_s:m_s + m_d] = sreci_d
        ctr = np.zeros(4, np.int64)
        ts_d, lists_d = _bin_tiles16(boxes_d, tiles_x, n_tiles)
        first = view.keys is None or len(view.keys) != len(keys)
        changed = np.int64(0)
        if not first:
            for i, (a, b) in enumerate(zip(view.keys, keys)):
                if a != b:
                    changed |= np.int64(1) << min(i, _MAX_BITS)
        prev = view.mask if view.mask is not None else np.zeros(n_tiles, np.int64)
        srec_all = view.srec_all
        cur, dirty, tile_start, lists, n_front = _plan_tiles(
            view.ts_s, view.lists_s, view.zs_s, ts_d, lists_d, bits[ids_d],
            np.ascontiguousarray(sreci_d.view(np.float32)[:, _R_Z]), m_s, prev, changed, first)
        ck = view.ck_pos[dirty]
        # diagnostics: share of the dirty tiles' entries a checkpoint spares compositing again
        self.last_resumed = float(np.where((ck >= 0) & (ck <= n_front[dirty]), ck, 0).sum()
                                  / max(1, tile_start[-1]))
        if len(dirty):
            _composite_some_ckpt(dirty, tile_start, lists, n_front, srec_all.view(np.float32), srec_all, width,
                                 height, tiles_x, self.background, view.rgb, view.alpha, view.depth, nt, ctr[2:3],
                                 view.ck_pos, view.ck_st, view.ck_live, view.ck_rem)
        view.keys, view.mask = keys, cur
        self.last_dirty = len(dirty) / n_tiles  # share of tiles composited (diagnostics)
        return RenderResult(rgb=view.rgb.copy(), alpha=view.alpha.copy(), depth=view.depth.copy())
