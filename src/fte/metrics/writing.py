r"""The paper's writing error: the shape of what was written, compared as stroke images.

Pen-down samples are projected into the writing plane, both paths are normalised by one common
bounding box (the union of theirs; or each by its own), drawn as thick polylines into binary
images, and the images ``A`` (expert) and ``B`` (demo) are compared by
``sum |A - B| / (sum A + sum B)`` (:func:`writing_error`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from ..errors import input_error
from ._checks import _seq, _to_csr, _vec3

__all__ = [
    "writing_plane_basis",
    "pen_down_from_plane",
    "rasterize_path",
    "writing_error",
    "writing_error_batch",
]

#: Squared-distance slack (px^2) of the stroke test, so that pixel centres lying exactly on the
#: stroke boundary (common: the image centre is a half-integer) do not flip with rounding noise.
_STROKE_EPS = 1e-6


def writing_plane_basis(plane_normal: ArrayLike) -> np.ndarray:
    """In-plane image axes of the writing plane, chosen deterministically.

    With ``n = plane_normal / |plane_normal|`` and ``P = I - n n^T``: ``up = P e_z / |P e_z|``
    (world z projected into the plane), or ``P e_x / |P e_x|`` when the plane is horizontal
    (``|P e_z| < 1e-6``); ``right = up x n``. ``(right, up, n)`` is right-handed, so the image
    is the writing as seen from the side the normal points to (point the normal at the writer).
    For a table (``n = +z``): ``up = +x``, ``right = -y``.

    Parameters
    ----------
    plane_normal : (3,) array, any non-zero length

    Returns
    -------
    (2, 3) array: rows ``right`` and ``up``, unit, orthogonal to each other and to ``n``.
    """
    nrm = _vec3(plane_normal, "writing_plane_basis", "plane_normal")
    if np.linalg.norm(nrm) < 1e-12:
        raise input_error("writing_plane_basis", "plane_normal", "expected a non-zero vector")
    nrm = nrm / np.linalg.norm(nrm)
    up = np.array([0.0, 0.0, 1.0]) - nrm[2] * nrm
    if np.linalg.norm(up) < 1e-6:
        up = np.array([1.0, 0.0, 0.0]) - nrm[0] * nrm
    up /= np.linalg.norm(up)
    right = np.cross(up, nrm)
    right /= np.linalg.norm(right)
    return np.stack([right, up])


def pen_down_from_plane(
    pos: ArrayLike, plane_origin: ArrayLike, plane_normal: ArrayLike, contact_tol_m: float = 0.004
) -> np.ndarray:
    """Pen contact from geometry: ``|(p_k - o) . n| <= contact_tol_m`` with ``n`` unit.

    The distance is unsigned, so a tip pressed slightly through the surface counts as down.

    Parameters
    ----------
    pos : (T, 3) array, m
        Pen-tip positions (the caller applies any tool offset).
    plane_origin : (3,) array, m
        A point of the writing plane.
    plane_normal : (3,) array
        Plane normal, any non-zero length.
    contact_tol_m : float, m

    Returns
    -------
    (T,) bool array
    """
    where = "pen_down_from_plane"
    p = _seq(pos, 3, where, "pos")
    o = _vec3(plane_origin, where, "plane_origin")
    nrm = _vec3(plane_normal, where, "plane_normal")
    ln = np.linalg.norm(nrm)
    if ln < 1e-12:
        raise input_error(where, "plane_normal", "expected a non-zero vector")
    if not contact_tol_m >= 0:
        raise input_error(where, "contact_tol_m", f"expected a non-negative distance (m), got {contact_tol_m!r}")
    return np.abs((p - o) @ (nrm / ln)) <= contact_tol_m


@nb.njit(cache=True)
def _pen_bbox(uv, pen):
    """(u_min, u_max, v_min, v_max) of the pen-down samples (inf/-inf when there are none).

    ``uv`` (T, 2) float64: in-plane coordinates ``(right, up)`` of the samples, m
    (:func:`writing_plane_basis`); ``pen`` (T,) bool: pen contact. Returns a (4,) float64 array, m.
    """
    b = np.array([np.inf, -np.inf, np.inf, -np.inf])
    for k in range(uv.shape[0]):
        if pen[k]:
            b[0] = min(b[0], uv[k, 0])
            b[1] = max(b[1], uv[k, 0])
            b[2] = min(b[2], uv[k, 1])
            b[3] = max(b[3], uv[k, 1])
    return b


@nb.njit(cache=True)
def _raster_into(uv, pen, res, radius, margin, img, bbox):
    """Map the bounding box ``bbox`` into the image and draw the path's pen-down strokes.

    ``uv`` (T, 2) float64 in-plane coordinates, m; ``pen`` (T,) bool; ``res`` the image side R,
    px; ``radius`` half the stroke width, px; ``margin`` the border left free, px; ``img``
    (R, R) bool, in/out, indexed ``[row, col]`` with row 0 at the top; ``bbox`` (4,) float64
    ``(u_min, u_max, v_min, v_max)``, m, the box mapped onto the image (see :func:`rasterize_path`).
    """
    t_n = uv.shape[0]
    umin, umax, vmin, vmax = bbox[0], bbox[1], bbox[2], bbox[3]
    if umin > umax:
        return  # nothing pen-down
    side = max(umax - umin, vmax - vmin)
    scale = (res - 1.0 - 2.0 * margin) / side if side > 1e-12 else 0.0
    cu = 0.5 * (umin + umax)
    cv = 0.5 * (vmin + vmax)
    c0 = 0.5 * (res - 1.0)
    xy = np.empty((t_n, 2))
    for k in range(t_n):
        xy[k, 0] = c0 + (uv[k, 0] - cu) * scale  # column
        xy[k, 1] = c0 - (uv[k, 1] - cv) * scale  # row (image rows grow downwards)
    r2 = radius * radius + _STROKE_EPS
    for k in range(t_n):
        if not pen[k]:
            continue
        # A segment to the next sample only if the pen stays down; else a dot.
        e = k + 1 if (k + 1 < t_n and pen[k + 1]) else k
        _stamp_segment(img, xy[k, 0], xy[k, 1], xy[e, 0], xy[e, 1], radius, r2)


@nb.njit(cache=True)
def _union(a, b):
    """The (4,) bounding box ``(u_min, u_max, v_min, v_max)`` (m) covering boxes ``a`` and ``b``."""
    return np.array([min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])])


@nb.njit(cache=True, inline="always")
def _stamp_segment(img, x0, y0, x1, y1, radius, r2):
    """Set every pixel of ``img`` (R, R) bool within ``sqrt(r2)`` px of the segment (x0, y0)-(x1, y1).

    Coordinates are in pixels, ``x`` the column and ``y`` the row (pixel centres at integers);
    ``radius`` (px) bounds the pixels visited, ``r2 = radius^2 + _STROKE_EPS`` (px^2) is the test.
    """
    res = img.shape[0]
    c_lo = max(0, int(np.floor(min(x0, x1) - radius)))
    c_hi = min(res - 1, int(np.ceil(max(x0, x1) + radius)))
    r_lo = max(0, int(np.floor(min(y0, y1) - radius)))
    r_hi = min(res - 1, int(np.ceil(max(y0, y1) + radius)))
    dx = x1 - x0
    dy = y1 - y0
    l2 = dx * dx + dy * dy
    for r in range(r_lo, r_hi + 1):
        for c in range(c_lo, c_hi + 1):
            t = 0.0
            if l2 > 0.0:
                t = ((c - x0) * dx + (r - y0) * dy) / l2
                t = min(max(t, 0.0), 1.0)
            ex = x0 + t * dx - c
            ey = y0 + t * dy - r
            if ex * ex + ey * ey <= r2:
                img[r, c] = True


@nb.njit(parallel=True, cache=True)
def _writing_error_kernel(ref_uv, ref_pen, uv, pen, offsets, res, radius, margin, common):
    """Writing error of every demo of a CSR batch against the expert, in parallel.

    ``ref_uv`` (T, 2) float64 and ``ref_pen`` (T,) bool: the expert's in-plane coordinates (m)
    and pen contact; ``uv`` (sum T_k, 2) float64 and ``pen`` (sum T_k,) bool: the demos',
    demo k at ``offsets[k]:offsets[k + 1]`` (``offsets`` (N + 1,) int64); ``res``, ``radius``,
    ``margin`` as in :func:`_raster_into` (px); ``common``: one bounding box (the union) for
    both images, else each its own. Returns (N,) float64 in [0, 1].
    """
    nseq = offsets.shape[0] - 1
    ref_box = _pen_bbox(ref_uv, ref_pen)
    out = np.empty(nseq)
    for k in nb.prange(nseq):
        duv = uv[offsets[k]:offsets[k + 1]]
        dpen = pen[offsets[k]:offsets[k + 1]]
        box = _pen_bbox(duv, dpen)
        a = np.zeros((res, res), np.bool_)
        b = np.zeros((res, res), np.bool_)
        if common:
            u = _union(ref_box, box)
            _raster_into(ref_uv, ref_pen, res, radius, margin, a, u)
            _raster_into(duv, dpen, res, radius, margin, b, u)
        else:
            _raster_into(ref_uv, ref_pen, res, radius, margin, a, ref_box)
            _raster_into(duv, dpen, res, radius, margin, b, box)
        diff = 0
        tot = 0
        for i in range(res):
            for j in range(res):
                tot += a[i, j] + b[i, j]
                diff += a[i, j] != b[i, j]
        out[k] = diff / tot if tot > 0 else 0.0
    return out


def _raster_params(resolution: int, stroke_px: float, where: str) -> tuple[int, float, float]:
    if not stroke_px > 0:
        raise input_error(where, "stroke_px", f"expected a positive stroke width (px), got {stroke_px!r}")
    radius = 0.5 * float(stroke_px)
    margin = radius + 1.0
    if int(resolution) != resolution or resolution - 1 - 2 * margin <= 0:
        raise input_error(where, "resolution", f"expected an integer > stroke_px + 3, got {resolution!r}")
    return int(resolution), radius, margin


def _project(pos: np.ndarray, plane_normal: ArrayLike, plane_origin: ArrayLike | None, where: str) -> np.ndarray:
    basis = writing_plane_basis(plane_normal)
    o = np.zeros(3) if plane_origin is None else _vec3(plane_origin, where, "plane_origin")
    return np.ascontiguousarray((pos - o) @ basis.T)


def _pen(pen: ArrayLike, length: int, where: str, field: str) -> np.ndarray:
    p = np.asarray(pen).reshape(-1)
    if p.shape[0] != length:
        raise input_error(where, field, f"expected {length} pen flags (one per sample), got {p.shape[0]}")
    return np.ascontiguousarray(p.astype(bool))


def rasterize_path(
    pos: ArrayLike,
    pen: ArrayLike,
    *,
    plane_normal: ArrayLike,
    plane_origin: ArrayLike | None = None,
    resolution: int = 64,
    stroke_px: float = 3,
    bbox: ArrayLike | None = None,
) -> np.ndarray:
    r"""Draw a path's pen-down strokes into a binary image, normalised by a bounding box.

    1. Project into the plane: ``(u_k, v_k) = ((p_k - o) . right, (p_k - o) . up)``
       (:func:`writing_plane_basis`).
    2. Normalise by the bounding box ``[u_min, u_max] x [v_min, v_max]`` (default: that of the
       path's own pen-down samples): with ``R = resolution``, margin ``m = stroke_px / 2 + 1`` px,
       ``side = max(du, dv)`` and ``s = (R - 1 - 2 m) / side`` (0 when ``side`` is 0), a sample
       goes to pixel coordinates ``col = (R - 1)/2 + (u - u_c) s``, ``row = (R - 1)/2 - (v - v_c) s``,
       ``(u_c, v_c)`` the box centre.
    3. Draw: pixel ``(row, col)`` (its centre at integer coordinates) is set when its distance to
       a stroke is ``<= stroke_px / 2``. Strokes are the segments between consecutive samples
       that are both pen-down (a pen lift breaks the line) and a dot at each isolated pen-down
       sample.

    Parameters
    ----------
    pos : (T, 3) array, m
    pen : (T,) bool array
        Pen contact per sample (e.g. from :func:`pen_down_from_plane`).
    plane_normal : (3,) array
    plane_origin : (3,) array, m, optional (only shifts the in-plane coordinates)
    resolution : int
        Image side ``R`` in pixels.
    stroke_px : float
        Stroke width in pixels.
    bbox : (4,) array ``(u_min, u_max, v_min, v_max)``, m, optional
        In-plane box mapped onto the image.

    Returns
    -------
    (R, R) bool array, indexed ``[row, col]``, row 0 at the top (``up`` points to row 0).
    """
    where = "rasterize_path"
    res, radius, margin = _raster_params(resolution, stroke_px, where)
    p = _seq(pos, 3, where, "pos")
    pn = _pen(pen, len(p), where, "pen")
    uv = _project(p, plane_normal, plane_origin, where)
    box = _pen_bbox(uv, pn) if bbox is None else np.asarray(bbox, dtype=np.float64)
    img = np.zeros((res, res), dtype=bool)
    _raster_into(uv, pn, res, radius, margin, img, box)
    return img


_NORMALIZATIONS = ("common", "each")


def writing_error(
    expert_pos: ArrayLike,
    expert_pen: ArrayLike,
    demo_pos: ArrayLike,
    demo_pen: ArrayLike,
    *,
    plane_normal: ArrayLike,
    plane_origin: ArrayLike | None = None,
    resolution: int = 64,
    stroke_px: float = 3,
    normalization: str = "common",
) -> float:
    r"""Shape difference of what was written: normalised l1 difference of the two stroke images.

    Both paths' pen-down strokes are drawn by :func:`rasterize_path` into ``A`` (expert) and
    ``B`` (demo) after a bounding-box normalisation, and

    .. math:: E = \frac{\sum |A - B|}{\sum A + \sum B} \in [0, 1],

    0 for identical images, 1 for disjoint ones (and 0 when both are empty).

    ``normalization="common"`` (default) maps the union of both paths' pen-down bounding boxes
    onto the image, one normalisation shared by both, so a misplaced stroke counts where it is;
    express both paths in the writing object's frame first when the board moves between demos
    (:func:`fte.evaluate.writing_inputs` does). ``"each"`` normalises each path by its own box,
    which also forgives translation and uniform scale of the whole letter.

    The defaults (64 px, 3 px strokes: a stroke is about 5 % of the letter's size, like a marker
    line on a 10 cm letter) make the metric about legibility rather than sub-millimetre offsets.

    Parameters
    ----------
    expert_pos, demo_pos : (T, 3) and (T', 3) arrays, m
    expert_pen, demo_pen : (T,) and (T',) bool arrays
    plane_normal, plane_origin, resolution, stroke_px
        As in :func:`rasterize_path`.
    normalization : {"common", "each"}

    Returns
    -------
    float
    """
    return float(
        writing_error_batch(expert_pos, expert_pen, [demo_pos], [demo_pen], plane_normal=plane_normal,
                            plane_origin=plane_origin, resolution=resolution, stroke_px=stroke_px,
                            normalization=normalization)[0]
    )


def writing_error_batch(
    expert_pos: ArrayLike,
    expert_pen: ArrayLike,
    demos_pos: np.ndarray | Sequence[ArrayLike],
    demos_pen: np.ndarray | Sequence[ArrayLike],
    *,
    plane_normal: ArrayLike,
    plane_origin: ArrayLike | None = None,
    resolution: int = 64,
    stroke_px: float = 3,
    normalization: str = "common",
) -> np.ndarray:
    """:func:`writing_error` of every demo against the expert, in one parallel numba kernel.

    Parameters
    ----------
    expert_pos : (T, 3) array, m
    expert_pen : (T,) bool array
    demos_pos : (N, T', 3) array or list of N (T_k, 3) arrays, m
    demos_pen : (N, T') bool array or list of N (T_k,) bool arrays
    plane_normal, plane_origin, resolution, stroke_px, normalization
        As in :func:`writing_error`.

    Returns
    -------
    (N,) array
    """
    where = "writing_error_batch"
    if normalization not in _NORMALIZATIONS:
        raise input_error(where, "normalization", f"expected one of {_NORMALIZATIONS}, got {normalization!r}")
    res, radius, margin = _raster_params(resolution, stroke_px, where)
    ep = _seq(expert_pos, 3, where, "expert_pos")
    epen = _pen(expert_pen, len(ep), where, "expert_pen")
    flat, offsets = _to_csr(demos_pos, 3, where, "demos_pos")
    lens = np.diff(offsets)
    if isinstance(demos_pen, np.ndarray) and demos_pen.ndim == 2:
        pens = [demos_pen[k] for k in range(demos_pen.shape[0])]
    else:
        pens = list(demos_pen)
    if len(pens) != len(lens):
        raise input_error(where, "demos_pen", f"expected {len(lens)} pen arrays (one per demo), got {len(pens)}")
    pen_flat = np.concatenate([_pen(p, int(n), where, f"demos_pen[{k}]") for k, (p, n) in enumerate(zip(pens, lens))])
    uv = _project(flat, plane_normal, plane_origin, where)
    ref_uv = _project(ep, plane_normal, plane_origin, where)
    return _writing_error_kernel(ref_uv, epen, uv, pen_flat, offsets, res, radius, margin, normalization == "common")
