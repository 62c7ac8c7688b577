r"""The 3DGS density field and its uniform-grid index, for obstacle queries.

The paper's density field is

.. math::

    \rho_{paper}(x) = \sum_i \alpha_i \exp\left(-\tfrac12 d_i^2(x)\right), \qquad
    d_i^2(x) = (x - \mu_i)^T \Sigma_i^{-1} (x - \mu_i).

Summing over every Gaussian for every query is too slow for a million Gaussians, and a hard cutoff
at ``k`` sigma would make ``rho`` jump. We therefore evaluate the *smoothly cut-off* field

.. math::

    \rho(x) = \sum_i \alpha_i \max\left(0,\ e^{-d_i^2/2} - e^{-k^2/2}\right),

which is the paper's field minus a constant floor ``alpha_i exp(-k^2/2)`` per Gaussian inside that
Gaussian's ``k``-sigma ellipsoid, and zero outside it. It is continuous everywhere (no jump at the
cutoff) and exactly zero beyond ``k`` sigma, so a spatial index that lists, per cell, every
Gaussian whose ``k``-sigma box touches the cell gives the exact sum. At ``k = 3`` the floor is
``exp(-4.5) = 1.1 %`` of the peak. Its gradient is

.. math::

    \nabla\rho(x) = -\sum_{i:\,d_i < k} \alpha_i e^{-d_i^2/2}\, \Sigma_i^{-1} (x - \mu_i),

(zero outside each ellipsoid). ``rho`` is C0, not C1: the gradient jumps by
``alpha_i exp(-k^2/2) |Sigma_i^-1 (x - mu_i)|`` across the shell ``d_i = k``.

Index (:class:`DensityIndex`)
    Per Gaussian the mean, the inverse covariance (6 floats, symmetric) and the opacity, packed in
    one ``(N, 10)`` float64 row. A uniform grid with cells ``[i h, (i + 1) h)`` (lattice anchored
    at the frame origin) covers the ``k``-sigma boxes of the gridded Gaussians; each Gaussian is
    listed in every cell its axis-aligned ``k``-sigma box (half-extent ``k sqrt(Sigma_jj)`` per
    axis) touches, in CSR layout. Gaussians whose box would cover more than
    ``max_cells_per_gaussian`` cells (floaters) do not flood that grid: they go to a coarser grid
    (cell at least twice as large, sized from them), and so on for up to ``max_levels`` grids; what
    is left is the oversized side list that every query evaluates by brute force
    (``max_levels=1``: one grid plus the side list). Within a grid the Gaussians are stored sorted
    by (first cell, cell extent), so every cell lists a few contiguous runs of ``params`` rows,
    and the batch queries visit their points sorted by cell, so neighbouring points reuse the
    rows in cache (both matter: a query is bound by memory traffic, not arithmetic).

Moving objects (:class:`DensityField`)
    Several layers (the static scene and one per object), each an index built in its own frame,
    plus a pose per layer (``world_from_object``). A query maps the point into each layer's frame,
    evaluates and rotates the gradient back, so moving an object rebuilds nothing; layers can be
    excluded per query (the grasped object during contact), and a layer's pose can differ per demo.

Inside other numba kernels
    :func:`density_at` (one index) and :func:`field_density_at` (all layers of a field) are plain
    ``@njit`` functions; call them with the arrays of :meth:`DensityIndex.kernel_args` /
    :meth:`DensityField.kernel_args`.

Units are metres; ``rho`` is dimensionless (a sum of opacity-weighted Gaussians), its gradient is
per metre. All evaluation is float64.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Union

import numba as nb
import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError, input_error
from ..gaussians import GaussianScene
from ..rotations import wxyz_to_xyzw, xyzw_to_wxyz

__all__ = [
    "DensityIndex",
    "DensityField",
    "build_density_index",
    "query",
    "density",
    "density_at",
    "density_value_at",
    "field_density_at",
    "field_density_value_at",
    "PARAMS_COLUMNS",
    "STATIC_LAYER",
]

#: Columns of :attr:`DensityIndex.params`: mean, upper triangle of the inverse covariance
#: (row-major: xx, xy, xz, yy, yz, zz), opacity.
PARAMS_COLUMNS = ("mx", "my", "mz", "ixx", "ixy", "ixz", "iyy", "iyz", "izz", "alpha")

#: Name of the static scene layer made by :meth:`DensityField.from_scene`.
STATIC_LAYER = "static"

# Smallest standard deviation used when inverting a covariance (m): flat 3DGS Gaussians (a scale of
# 0 on one axis) would otherwise give an infinite inverse covariance.
_MIN_STD = 1e-7
# Relative padding of each k-sigma box, so rounding in the box bound never cuts a point off that
# the (rounded) Mahalanobis test would still count.
_BOX_PAD = 1e-7

Pose = Union[np.ndarray, "tuple[np.ndarray, np.ndarray]"]


# ----------------------------------------------------------------------------------------------
# Data
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class DensityIndex:
    """Multi-level uniform-grid index of the smoothly cut-off density of Gaussians (one frame).

    Built by :func:`build_density_index`. Plain arrays, so it pickles to worker processes.

    Attributes
    ----------
    params : (N, 10) float64
        Per kept Gaussian: mean (m), inverse covariance upper triangle ``xx, xy, xz, yy, yz, zz``
        (1/m^2), opacity; see :data:`PARAMS_COLUMNS`. Rows are grouped by grid level (level 0
        first), then the oversized side list.
    cell_start : (C + 1,) int64
        CSR row pointers over the cells of all levels; cell ``c`` lists
        ``items[cell_start[c]:cell_start[c + 1]]``.
    items : (nnz,) int32
        Row indices into ``params``.
    oversized : (K,) int32
        Rows of ``params`` evaluated for every query (brute force).
    grids : (G, 7) int64
        Per grid level: ``[base, lo_x, lo_y, lo_z, n_x, n_y, n_z]``. Level cell ``(ix, iy, iz)``,
        ``0 <= i < n``, spans ``[(lo + i) h, (lo + i + 1) h)`` per axis and is CSR cell
        ``base + (ix * n_y + iy) * n_z + iz``.
    inv_cells : (G,) float64
        ``1 / h`` per level (1/m). The build and the queries both compute a cell as
        ``floor(coord * inv_cell)``, so a point on a cell border lands in the same cell in both.
    k_sigma : float
        Cutoff in standard deviations (Mahalanobis distance).
    ids : (N,) int64
        Index in the input of the Gaussian in each row (rows are the kept Gaussians, reordered).
    """

    params: np.ndarray
    cell_start: np.ndarray
    items: np.ndarray
    oversized: np.ndarray
    grids: np.ndarray
    inv_cells: np.ndarray
    k_sigma: float
    ids: np.ndarray

    @property
    def n(self) -> int:
        """Number of kept Gaussians."""
        return int(self.params.shape[0])

    @property
    def n_oversized(self) -> int:
        """Number of Gaussians in the brute-force side list."""
        return int(self.oversized.shape[0])

    @property
    def n_levels(self) -> int:
        """Number of grid levels."""
        return int(self.grids.shape[0])

    @property
    def cell_sizes(self) -> np.ndarray:
        """(G,) cell side per level (m)."""
        return 1.0 / self.inv_cells

    @property
    def cell_size(self) -> float:
        """Cell side of the finest grid (m); NaN without a grid."""
        return float(1.0 / self.inv_cells[0]) if self.n_levels else float("nan")

    @property
    def level_sizes(self) -> np.ndarray:
        """(G,) number of Gaussians gridded at each level."""
        lv = np.zeros(self.n_levels, np.int64)
        for g in range(self.n_levels):
            b = self.grids[g, 0]
            c = b + int(np.prod(self.grids[g, 4:7]))
            rows = self.items[self.cell_start[b]:self.cell_start[c]]
            lv[g] = np.unique(rows).size
        return lv

    @property
    def ncells(self) -> int:
        """Cells over all levels."""
        return int(self.cell_start.shape[0] - 1)

    @property
    def cutoff_d2(self) -> float:
        """``k_sigma ** 2``."""
        return float(self.k_sigma) ** 2

    @property
    def floor(self) -> float:
        """``exp(-k_sigma ** 2 / 2)``, subtracted from each Gaussian's kernel."""
        return float(np.exp(-0.5 * self.cutoff_d2))

    def bounds(self, level: int = 0) -> np.ndarray:
        """(2, 3) min and max corner (m) of a grid level; points outside see no Gaussian of it."""
        if not 0 <= level < self.n_levels:
            raise input_error("DensityIndex.bounds", "level",
                              f"expected 0..{self.n_levels - 1}, got {level}")
        h = 1.0 / self.inv_cells[level]
        lo = self.grids[level, 1:4]
        return np.stack([lo * h, (lo + self.grids[level, 4:7]) * h])

    @property
    def means(self) -> np.ndarray:
        """(N, 3) means (m), a view of ``params``."""
        return self.params[:, 0:3]

    @property
    def opacities(self) -> np.ndarray:
        """(N,) opacities, a view of ``params``."""
        return self.params[:, 9]

    @property
    def inv_covariances(self) -> np.ndarray:
        """(N, 3, 3) inverse covariances (1/m^2)."""
        p = self.params
        out = np.empty((self.n, 3, 3))
        for (r, c), col in zip(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)), range(3, 9)):
            out[:, r, c] = p[:, col]
            out[:, c, r] = p[:, col]
        return out

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in (self.params, self.cell_start, self.items,
                                          self.oversized, self.grids, self.inv_cells, self.ids)))

    def kernel_args(self) -> tuple:
        """Arguments for :func:`density_at` / :func:`density_value_at`, in this order:

        ``(params (N,10) float64, cell_start (C+1,) int64, items (nnz,) int32,
        oversized (K,) int32, grids (G,7) int64, inv_cells (G,) float64, cutoff_d2 float,
        floor float)``.
        """
        return (self.params, self.cell_start, self.items, self.oversized, self.grids,
                self.inv_cells, self.cutoff_d2, self.floor)


# ----------------------------------------------------------------------------------------------
# Point evaluation (numba-callable from other kernels)
# ----------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _add_gaussian(params, g, x, y, z, cutoff_d2, floor, rho, gx, gy, gz):
    """Add row ``g``'s cut-off kernel and its gradient to the running sums.

    ``params`` (N, 10) float64 is :attr:`DensityIndex.params` (mean m, inverse covariance
    upper triangle 1/m^2, opacity); ``x, y, z`` the point in the index's frame (m);
    ``cutoff_d2 = k^2`` and ``floor = exp(-k^2 / 2)``; ``rho`` (dimensionless) and
    ``gx, gy, gz`` (1/m) the running sums. Returns the updated ``(rho, gx, gy, gz)``.
    """
    dx = x - params[g, 0]
    dy = y - params[g, 1]
    dz = z - params[g, 2]
    ax = params[g, 3] * dx + params[g, 4] * dy + params[g, 5] * dz
    ay = params[g, 4] * dx + params[g, 6] * dy + params[g, 7] * dz
    az = params[g, 5] * dx + params[g, 7] * dy + params[g, 8] * dz
    q = dx * ax + dy * ay + dz * az
    if q < cutoff_d2:
        w = params[g, 9] * np.exp(-0.5 * q)
        rho += w - params[g, 9] * floor
        gx -= w * ax
        gy -= w * ay
        gz -= w * az
    return rho, gx, gy, gz


@nb.njit(cache=True)
def _add_gaussian_value(params, g, x, y, z, cutoff_d2, floor, rho):
    """Add row ``g``'s cut-off kernel to the running density ``rho``; arguments as :func:`_add_gaussian`."""
    dx = x - params[g, 0]
    dy = y - params[g, 1]
    dz = z - params[g, 2]
    q = (params[g, 3] * dx * dx + params[g, 6] * dy * dy + params[g, 8] * dz * dz
         + 2.0 * (params[g, 4] * dx * dy + params[g, 5] * dx * dz + params[g, 7] * dy * dz))
    if q < cutoff_d2:
        rho += params[g, 9] * (np.exp(-0.5 * q) - floor)
    return rho


@nb.njit(cache=True)
def _cell_of(grids, inv_cells, lev, x, y, z):
    """CSR cell of a point at one level, or -1 outside that level's grid.

    ``grids`` (G, 7) int64 and ``inv_cells`` (G,) float64 (1/m) as in :class:`DensityIndex`;
    ``lev`` the level; ``x, y, z`` the point in the index's frame (m).
    """
    inv = inv_cells[lev]
    # Same arithmetic as the build (floor(coord * inv_cell)); NaN fails every comparison.
    fx = np.floor(x * inv) - grids[lev, 1]
    fy = np.floor(y * inv) - grids[lev, 2]
    fz = np.floor(z * inv) - grids[lev, 3]
    if fx >= 0 and fx < grids[lev, 4] and fy >= 0 and fy < grids[lev, 5] \
            and fz >= 0 and fz < grids[lev, 6]:
        return grids[lev, 0] + (int(fx) * grids[lev, 5] + int(fy)) * grids[lev, 6] + int(fz)
    return -1


@nb.njit(cache=True)
def density_at(params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor, x, y, z):
    """Density and gradient of one index at one point; a plain ``@njit`` function.

    Parameters
    ----------
    params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor
        ``DensityIndex.kernel_args()``, in that order.
    x, y, z : float
        The point in the index's frame (m).

    Returns
    -------
    rho, gx, gy, gz : float
        Smoothly cut-off density and its gradient (1/m). A non-finite point gives NaNs.
    """
    if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
        return np.nan, np.nan, np.nan, np.nan
    rho = 0.0
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for lev in range(grids.shape[0]):
        c = _cell_of(grids, inv_cells, lev, x, y, z)
        if c >= 0:
            for j in range(cell_start[c], cell_start[c + 1]):
                rho, gx, gy, gz = _add_gaussian(params, items[j], x, y, z, cutoff_d2, floor,
                                                rho, gx, gy, gz)
    for j in range(oversized.shape[0]):
        rho, gx, gy, gz = _add_gaussian(params, oversized[j], x, y, z, cutoff_d2, floor,
                                        rho, gx, gy, gz)
    return rho, gx, gy, gz


@nb.njit(cache=True)
def density_value_at(params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor,
                     x, y, z):
    """Density only (no gradient) of one index at one point; same arguments as :func:`density_at`.

    Returns
    -------
    rho : float
    """
    if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
        return np.nan
    rho = 0.0
    for lev in range(grids.shape[0]):
        c = _cell_of(grids, inv_cells, lev, x, y, z)
        if c >= 0:
            for j in range(cell_start[c], cell_start[c + 1]):
                rho = _add_gaussian_value(params, items[j], x, y, z, cutoff_d2, floor, rho)
    for j in range(oversized.shape[0]):
        rho = _add_gaussian_value(params, oversized[j], x, y, z, cutoff_d2, floor, rho)
    return rho


# ----------------------------------------------------------------------------------------------
# Batch kernels (one index)
# ----------------------------------------------------------------------------------------------


# The batch kernels visit the points in ``order`` (spatially sorted, see _locality_order): each
# thread then works through neighbouring cells, whose Gaussian rows are still in cache.


@nb.njit(cache=True, parallel=True)
def _query_kernel(params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor,
                  pts, order, rho, grad):
    """Density and gradient of one index at many points, in parallel.

    Parameters
    ----------
    params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor
        ``DensityIndex.kernel_args()``: params (N, 10) float64 (mean m, inverse covariance
        upper triangle 1/m^2, opacity), CSR cell pointers (C + 1,) int64 and rows (nnz,) int32,
        oversized rows (K,) int32, grids (G, 7) int64, 1/cell (G,) float64 (1/m),
        ``k_sigma^2`` and ``exp(-k_sigma^2 / 2)``.
    pts : (M, 3) float64
        Points in the index's frame, m.
    order : (M,) int64
        Visiting order of the points (a permutation, :func:`_locality_order`).
    rho : (M,) float64, out
        Density (dimensionless).
    grad : (M, 3) float64, out
        Gradient, 1/m, index frame.
    """
    for i in nb.prange(order.shape[0]):
        p = order[i]
        r, gx, gy, gz = density_at(params, cell_start, items, oversized, grids, inv_cells,
                                   cutoff_d2, floor, pts[p, 0], pts[p, 1], pts[p, 2])
        rho[p] = r
        grad[p, 0] = gx
        grad[p, 1] = gy
        grad[p, 2] = gz


@nb.njit(cache=True, parallel=True)
def _density_kernel(params, cell_start, items, oversized, grids, inv_cells, cutoff_d2, floor,
                    pts, order, rho):
    """Density only of one index at many points, in parallel; arguments as :func:`_query_kernel`."""
    for i in nb.prange(order.shape[0]):
        p = order[i]
        rho[p] = density_value_at(params, cell_start, items, oversized, grids, inv_cells,
                                  cutoff_d2, floor, pts[p, 0], pts[p, 1], pts[p, 2])


def _points(points: Any, who: str) -> tuple[np.ndarray, tuple[int, ...]]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise input_error(who, "points", f"expected shape (..., 3), got {p.shape}")
    return np.ascontiguousarray(p.reshape(-1, 3)), p.shape[:-1]


# Below this many points the sort costs more than the cache reuse gains.
_SORT_MIN_POINTS = 512


def _locality_order(pts: np.ndarray, cell: float) -> np.ndarray:
    """Order of visiting the points: by cell of side ``cell`` (x-major), or as given.

    Random query points otherwise touch a new stretch of ``params`` at every point; sorted,
    consecutive points share cells (measured 2x faster for 10k random points over 1M Gaussians).
    """
    n = pts.shape[0]
    if n < _SORT_MIN_POINTS or not np.isfinite(cell) or cell <= 0:
        return np.arange(n, dtype=np.int64)
    with np.errstate(invalid="ignore"):
        c = np.floor(pts * (1.0 / cell))
    c = np.nan_to_num(c, nan=0.0, posinf=0.0, neginf=0.0)
    c -= c.min(axis=0)
    c = np.minimum(c, 2.0**20 - 1).astype(np.int64)
    return np.argsort((c[:, 0] << 40) | (c[:, 1] << 20) | c[:, 2], kind="stable")


def query(index: DensityIndex, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Density and gradient at many points (one parallel numba kernel).

    Parameters
    ----------
    index : DensityIndex
    points : (M, 3) or (..., 3) array, m, in the index's frame
        Points outside every grid get only the oversized Gaussians' contribution.

    Returns
    -------
    rho : (M,) or (...) float64
    grad : (M, 3) or (..., 3) float64, 1/m
    """
    pts, lead = _points(points, "density.query")
    rho = np.empty(pts.shape[0])
    grad = np.empty((pts.shape[0], 3))
    if pts.shape[0]:
        _query_kernel(*index.kernel_args(), pts, _locality_order(pts, index.cell_size), rho,
                      grad)
    return rho.reshape(lead), grad.reshape(lead + (3,))


def density(index: DensityIndex, points: np.ndarray) -> np.ndarray:
    """Density only at many points (faster than :func:`query`); shapes as in :func:`query`."""
    pts, lead = _points(points, "density.density")
    rho = np.empty(pts.shape[0])
    if pts.shape[0]:
        _density_kernel(*index.kernel_args(), pts, _locality_order(pts, index.cell_size), rho)
    return rho.reshape(lead)


# ----------------------------------------------------------------------------------------------
# Build
# ----------------------------------------------------------------------------------------------


@nb.njit(cache=True)
def _counting_sort(keys, nkeys):
    """Stable permutation sorting ``keys`` (0 <= key < nkeys).

    ``keys`` (n,) int64; returns the (n,) int64 permutation ``perm`` with ``keys[perm]`` sorted.
    """
    start = np.zeros(nkeys + 1, np.int64)
    for i in range(keys.shape[0]):
        start[keys[i] + 1] += 1
    for c in range(nkeys):
        start[c + 1] += start[c]
    perm = np.empty(keys.shape[0], np.int64)
    for i in range(keys.shape[0]):
        k = keys[i]
        perm[start[k]] = i
        start[k] += 1
    return perm


@nb.njit(cache=True)
def _count_pass(lo, hi, dims, base, counts):
    """Pass 1: how many Gaussians list each cell (cell ``c`` counted in ``counts[c + 1]``).

    ``lo, hi`` (n, 3) int64: first and last cell per axis of each Gaussian's k-sigma box,
    relative to the level's grid; ``dims`` (3,) int64 the grid's cells per axis; ``base`` the
    level's first CSR cell; ``counts`` (C + 1,) int64, in/out.
    """
    ny = dims[1]
    nz = dims[2]
    for g in range(lo.shape[0]):
        for ix in range(lo[g, 0], hi[g, 0] + 1):
            for iy in range(lo[g, 1], hi[g, 1] + 1):
                row = base + (ix * ny + iy) * nz + 1
                for iz in range(lo[g, 2], hi[g, 2] + 1):
                    counts[row + iz] += 1


@nb.njit(cache=True)
def _fill_pass(lo, hi, dims, base, rows, cursor, items):
    """Pass 2: write Gaussian ``rows[g]`` into its cells' next free slots (``cursor``).

    ``lo, hi, dims, base`` as in :func:`_count_pass`; ``rows`` (n,) int32 the ``params`` row of
    each Gaussian; ``cursor`` (C,) int64 next free slot per cell, in/out; ``items`` (nnz,) int32,
    out.
    """
    ny = dims[1]
    nz = dims[2]
    for g in range(lo.shape[0]):
        r = rows[g]
        for ix in range(lo[g, 0], hi[g, 0] + 1):
            for iy in range(lo[g, 1], hi[g, 1] + 1):
                row = base + (ix * ny + iy) * nz
                for iz in range(lo[g, 2], hi[g, 2] + 1):
                    c = row + iz
                    items[cursor[c]] = r
                    cursor[c] += 1


def _gaussian_arrays(src: Any) -> tuple[np.ndarray, ...]:
    """Means, rotations or covariances, and opacities from the accepted inputs.

    Returns ``(means (N,3), opacities (N,), quats_wxyz (N,4) | None, scales (N,3) | None,
    cov (N,3,3) | None)`` in float64.
    """
    who = "build_density_index"
    if isinstance(src, GaussianScene):
        means, quats, scales, opac, cov = src.means, src.quats_wxyz, src.scales, src.opacities, None
    elif isinstance(src, Mapping):
        if "means" not in src or "opacities" not in src:
            raise input_error(who, "scene_or_arrays", "a mapping needs 'means' and 'opacities'")
        means, opac = src["means"], src["opacities"]
        cov = src.get("covariances")
        quats, scales = src.get("quats_wxyz"), src.get("scales")
        if cov is None and (quats is None or scales is None):
            raise input_error(who, "scene_or_arrays",
                              "a mapping needs 'covariances' or both 'quats_wxyz' and 'scales'")
    elif isinstance(src, (tuple, list)) and len(src) == 4:
        means, quats, scales, opac = src
        cov = None
    else:
        raise input_error(who, "scene_or_arrays",
                          "expected a GaussianScene, a mapping (means, opacities, covariances or "
                          "quats_wxyz + scales) or a tuple (means, quats_wxyz, scales, opacities)")
    means = np.asarray(means, dtype=np.float64)
    if means.ndim != 2 or means.shape[1] != 3:
        raise input_error(who, "means", f"expected shape (N, 3), got {means.shape}")
    n = means.shape[0]
    opac = np.asarray(opac, dtype=np.float64)
    if opac.shape != (n,):
        raise input_error(who, "opacities", f"expected shape ({n},), got {opac.shape}")
    if not np.all(np.isfinite(means)):
        raise input_error(who, "means", "expected finite values")
    if not np.all((opac >= 0.0) & (opac <= 1.0)):
        raise input_error(who, "opacities", "expected activated opacities in 0..1")
    if cov is not None:
        cov = np.asarray(cov, dtype=np.float64)
        if cov.shape != (n, 3, 3):
            raise input_error(who, "covariances", f"expected shape ({n}, 3, 3), got {cov.shape}")
        if not np.all(np.isfinite(cov)):
            raise input_error(who, "covariances", "expected finite values")
        quats = scales = None
    else:
        quats = np.asarray(quats, dtype=np.float64)
        scales = np.asarray(scales, dtype=np.float64)
        if quats.shape != (n, 4):
            raise input_error(who, "quats_wxyz", f"expected shape ({n}, 4), got {quats.shape}")
        if scales.shape != (n, 3):
            raise input_error(who, "scales", f"expected shape ({n}, 3), got {scales.shape}")
        if not (np.all(np.isfinite(scales)) and np.all(scales >= 0.0)):
            raise input_error(who, "scales", "expected finite, non-negative linear std devs (m)")
        norm = np.linalg.norm(quats, axis=1)
        if not np.all(np.isfinite(norm) & (norm > 0.0)):
            raise input_error(who, "quats_wxyz", "expected finite, non-zero quaternions")
    return means, opac, quats, scales, cov


@nb.njit(cache=True, parallel=True)
def _inverse_kernel(r, s, inv, diag):
    """``inv`` = upper triangle of ``R diag(1/s^2) R^T``, ``diag`` = diagonal of ``R diag(s^2) R^T``.

    ``r`` (N, 3, 3) float64 rotations (object from Gaussian axes); ``s`` (N, 3) float64 standard
    deviations, m; ``inv`` (N, 6) float64 out, ``xx, xy, xz, yy, yz, zz`` in 1/m^2; ``diag``
    (N, 3) float64 out, variances in m^2.
    """
    for n in nb.prange(r.shape[0]):
        w0 = 1.0 / (s[n, 0] * s[n, 0])
        w1 = 1.0 / (s[n, 1] * s[n, 1])
        w2 = 1.0 / (s[n, 2] * s[n, 2])
        col = 0
        for a in range(3):
            diag[n, a] = (r[n, a, 0] ** 2 * s[n, 0] ** 2 + r[n, a, 1] ** 2 * s[n, 1] ** 2
                          + r[n, a, 2] ** 2 * s[n, 2] ** 2)
            for b in range(a, 3):
                inv[n, col] = (r[n, a, 0] * r[n, b, 0] * w0 + r[n, a, 1] * r[n, b, 1] * w1
                               + r[n, a, 2] * r[n, b, 2] * w2)
                col += 1


def _inverse_and_diag(quats: np.ndarray | None, scales: np.ndarray | None,
                      cov: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Inverse covariances (N, 6: xx, xy, xz, yy, yz, zz) and covariance diagonals (N, 3)."""
    if cov is not None:
        # Eigendecomposition instead of inv(): clamps singular (flat) covariances.
        cov = 0.5 * (cov + np.swapaxes(cov, 1, 2))
        lam, r = np.linalg.eigh(cov)
        s = np.sqrt(np.clip(lam, 0.0, None))
    else:
        r = Rotation.from_quat(wxyz_to_xyzw(quats)).as_matrix()
        s = scales
    s = np.ascontiguousarray(np.maximum(s, _MIN_STD))
    inv = np.empty((r.shape[0], 6))
    diag = np.empty((r.shape[0], 3))
    _inverse_kernel(np.ascontiguousarray(r), s, inv, diag)
    return inv, diag


def _cell_ranges(lo_box: np.ndarray, hi_box: np.ndarray, inv_cell: float):
    """First and last lattice cell per axis (float), and the cell count, of each box."""
    lo = np.floor(lo_box * inv_cell)
    hi = np.floor(hi_box * inv_cell)
    return lo, hi, np.prod(hi - lo + 1.0, axis=1)


def _plan_level(lo_box, hi_box, h, max_cells_per_gaussian, max_grid_cells):
    """Grow ``h`` until the grid over the boxes that fit (<= max cells each) has few enough cells.

    Returns ``(inv_cell, fits (n,) bool, lo (n,3), hi (n,3), glo (3,), dims (3,))`` (float cells).
    """
    for _ in range(200):
        inv_cell = 1.0 / h
        lo_f, hi_f, ncov = _cell_ranges(lo_box, hi_box, inv_cell)
        fits = ncov <= max_cells_per_gaussian
        if not fits.any():
            return inv_cell, fits, lo_f, hi_f, None, None
        glo = lo_f[fits].min(0)
        dims = hi_f[fits].max(0) - glo + 1.0
        if float(np.prod(dims)) <= max_grid_cells:
            return inv_cell, fits, lo_f, hi_f, glo, dims
        h *= max(1.05, (float(np.prod(dims)) / max_grid_cells) ** (1.0 / 3.0))
    raise FteError(f"build_density_index: could not fit a grid into {max_grid_cells} cells")


def build_density_index(scene_or_arrays: Any, *, k_sigma: float = 3.0,
                        cell_size: float | None = None, max_cells_per_gaussian: int = 64,
                        opacity_min: float = 1.0 / 255.0, max_levels: int = 3,
                        max_grid_cells: int = 4_000_000) -> DensityIndex:
    """Build the grid index of the smoothly cut-off density of a set of Gaussians.

    Parameters
    ----------
    scene_or_arrays : GaussianScene, mapping or tuple
        A :class:`GaussianScene`; or a tuple ``(means (N,3), quats_wxyz (N,4), scales (N,3),
        opacities (N,))``; or a mapping with ``means``, ``opacities`` and either ``covariances
        (N,3,3)`` or ``quats_wxyz`` + ``scales``. Means in m, scales linear std devs in m,
        opacities activated (0..1). All in one frame: the index's frame.
    k_sigma : float
        Cutoff in standard deviations; each Gaussian contributes
        ``alpha * max(0, exp(-d^2/2) - exp(-k^2/2))``.
    cell_size : float, optional
        Cell side of the finest grid (m). Default: the median side of the Gaussians'
        ``k``-sigma boxes (all axes pooled). Either way it is enlarged until that grid has at
        most ``max_grid_cells`` cells.
    max_cells_per_gaussian : int
        A Gaussian whose box touches more cells of a grid is not listed in it: it goes to the next,
        coarser grid, or after ``max_levels`` grids to the oversized side list (brute force).
    opacity_min : float
        Gaussians with a lower opacity are dropped (they are invisible in the render too).
    max_levels : int
        Number of grids at most. Level ``l > 0`` takes the Gaussians too large for level
        ``l - 1``, with a cell of half the median box side of those Gaussians, but at least twice
        the previous cell; ``1`` gives one grid plus the side list, ``0`` only the side list.
    max_grid_cells : int
        Upper bound on the cells of each grid (``cell_start`` costs 8 bytes a cell).

    Returns
    -------
    DensityIndex

    Raises
    ------
    FteError
        On arrays of the wrong shape, non-finite values, negative scales, zero quaternions,
        opacities outside 0..1 or bad parameters.
    """
    who = "build_density_index"
    if not (np.isfinite(k_sigma) and k_sigma > 0):
        raise input_error(who, "k_sigma", f"expected a positive number, got {k_sigma}")
    if cell_size is not None and not (np.isfinite(cell_size) and cell_size > 0):
        raise input_error(who, "cell_size", f"expected a positive length (m), got {cell_size}")
    for name, v in (("max_cells_per_gaussian", max_cells_per_gaussian),
                    ("max_grid_cells", max_grid_cells), ("max_levels", max_levels)):
        least = 0 if name == "max_levels" else 1
        if int(v) != v or v < least:
            raise input_error(who, name, f"expected an integer >= {least}, got {v}")
    means, opac, quats, scales, cov = _gaussian_arrays(scene_or_arrays)  # quats: wxyz
    keep = np.flatnonzero(opac >= opacity_min)
    means, opac = means[keep], opac[keep]
    quats = quats[keep] if quats is not None else None
    scales = scales[keep] if scales is not None else None
    cov = cov[keep] if cov is not None else None
    n = means.shape[0]
    k = float(k_sigma)
    if n >= 2**31 - 1:
        raise input_error(who, "means", "at most 2**31 - 2 Gaussians per index")
    if n:
        inv, diag = _inverse_and_diag(quats, scales, cov)
        half = k * np.sqrt(diag) * (1.0 + _BOX_PAD)
    else:
        inv, half = np.zeros((0, 6)), np.zeros((0, 3))
    lo_box = means - half
    hi_box = means + half
    extent = float(np.max(hi_box.max(0) - lo_box.min(0))) if n else 1.0
    h_min = 1e-9 * max(extent, 1.0)

    # Plan the levels: each takes the Gaussians that fit it, the rest go on to the next.
    remaining = np.arange(n)
    levels = []  # (rows into the kept arrays, lo, hi (int64, level cells), glo, dims, inv_cell)
    h_prev = 0.0
    for lev in range(int(max_levels)):
        if remaining.size == 0:
            break
        lb, hb = lo_box[remaining], hi_box[remaining]
        if lev == 0:
            h = float(np.median(hb - lb)) if cell_size is None else float(cell_size)
        else:
            # Coarser levels hold few Gaussians: finer cells (about 27 per median box) cost
            # little memory and cut the candidates per query.
            h = 0.5 * float(np.median(hb - lb))
        h = max(h, 2.0 * h_prev, h_min)
        inv_cell, fits, lo_f, hi_f, glo, dims = _plan_level(
            lb, hb, h, max_cells_per_gaussian, max_grid_cells)
        h_prev = 1.0 / inv_cell
        if glo is None:
            continue
        sel = np.flatnonzero(fits)
        lo = (lo_f[sel] - glo).astype(np.int64)
        hi = (hi_f[sel] - glo).astype(np.int64)
        dims = dims.astype(np.int64)
        # Sort by (first cell, extent): Gaussians with the same cell range form one contiguous
        # run of rows, and every cell they cover lists that run, so a query reads few runs.
        ext = hi - lo
        e = ext.max(axis=0) + 1
        code = (ext[:, 0] * e[1] + ext[:, 1]) * e[2] + ext[:, 2]
        ncode = int(np.prod(e))
        if ncode > 4 * code.size + 1024:  # huge max_cells_per_gaussian: compact the codes
            uniq, code = np.unique(code, return_inverse=True)
            ncode = uniq.size
        p1 = _counting_sort(code.astype(np.int64).ravel(), ncode)
        first = (lo[:, 0] * dims[1] + lo[:, 1]) * dims[2] + lo[:, 2]
        perm = p1[_counting_sort(first[p1], int(np.prod(dims)))]
        levels.append((remaining[sel[perm]], np.ascontiguousarray(lo[perm]),
                       np.ascontiguousarray(hi[perm]), glo.astype(np.int64), dims, inv_cell))
        remaining = remaining[~fits]

    # Rows: level 0, level 1, ..., then the side list.
    order = np.concatenate([lv[0] for lv in levels] + [remaining]).astype(np.int64)
    grids = np.zeros((len(levels), 7), np.int64)
    inv_cells = np.zeros(len(levels))
    base = 0
    for g, (_, _, _, glo, dims, inv_cell) in enumerate(levels):
        grids[g] = (base, *glo, *dims)
        inv_cells[g] = inv_cell
        base += int(np.prod(dims))
    counts = np.zeros(base + 1, np.int64)
    for g, (_, lo, hi, _, dims, _) in enumerate(levels):
        _count_pass(lo, hi, dims, grids[g, 0], counts)
    cell_start = np.cumsum(counts)
    items = np.empty(int(cell_start[-1]), np.int32)
    cursor = cell_start[:-1].copy()
    row0 = 0
    for g, (rows, lo, hi, _, dims, _) in enumerate(levels):
        _fill_pass(lo, hi, dims, grids[g, 0], np.arange(row0, row0 + rows.size, dtype=np.int32),
                   cursor, items)
        row0 += rows.size
    params = np.empty((n, 10))
    params[:, 0:3] = means[order]
    params[:, 3:9] = inv[order]
    params[:, 9] = opac[order]
    return DensityIndex(
        params=params, cell_start=cell_start, items=items,
        oversized=np.arange(row0, n, dtype=np.int32), grids=grids, inv_cells=inv_cells,
        k_sigma=k, ids=keep[order].astype(np.int64))


# ----------------------------------------------------------------------------------------------
# Several layers with poses
# ----------------------------------------------------------------------------------------------

# Columns of DensityField.layer_i: slice bounds into params, cell_start, items, oversized, grids.
_LI_NCOLS = 10


@nb.njit(cache=True)
def _to_object(poses, li, pi, x, y, z):
    """p_obj = R^T (p - t) for layer ``li``, demo ``pi``.

    ``poses`` (L, P, 3, 4) float64 ``[R | t]`` world_from_object (t in m); ``x, y, z`` a world
    point, m. Returns the point in the layer's frame, m.
    """
    px = x - poses[li, pi, 0, 3]
    py = y - poses[li, pi, 1, 3]
    pz = z - poses[li, pi, 2, 3]
    return (poses[li, pi, 0, 0] * px + poses[li, pi, 1, 0] * py + poses[li, pi, 2, 0] * pz,
            poses[li, pi, 0, 1] * px + poses[li, pi, 1, 1] * py + poses[li, pi, 2, 1] * pz,
            poses[li, pi, 0, 2] * px + poses[li, pi, 1, 2] * py + poses[li, pi, 2, 2] * pz)


@nb.njit(cache=True)
def field_density_at(params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f,
                     poses, active, n, x, y, z):
    """Density and gradient of all active layers of a field at one world point; ``@njit``.

    Parameters
    ----------
    params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f
        ``DensityField.kernel_args()``, in that order.
    poses : (L, P, 3, 4) float64
        ``[R | t]`` world_from_object per layer and per demo, from :meth:`DensityField.pose_array`
        (``P = 1``: one pose per layer for all demos).
    active : (L,) bool
        Layers to include, from :meth:`DensityField.active_mask`.
    n : int
        Demo index into the pose axis (ignored when ``P = 1``).
    x, y, z : float
        World point (m).

    Returns
    -------
    rho, gx, gy, gz : float
        Sum over the active layers; the gradient is in the world frame (1/m).
    """
    # int64 on both branches: a uint64 prange index unified with 0 would become float64.
    pi = np.int64(n) if poses.shape[1] > 1 else np.int64(0)
    rho = 0.0
    gx = 0.0
    gy = 0.0
    gz = 0.0
    for li in range(layer_i.shape[0]):
        if not active[li]:
            continue
        b = layer_i[li]
        ox, oy, oz = _to_object(poses, li, pi, x, y, z)
        r, ax, ay, az = density_at(
            params[b[0]:b[1]], cell_start[b[2]:b[3]], items[b[4]:b[5]], oversized[b[6]:b[7]],
            grids[b[8]:b[9]], inv_cells[b[8]:b[9]], layer_f[li, 0], layer_f[li, 1], ox, oy, oz)
        rho += r
        # grad_world = R grad_obj
        gx += poses[li, pi, 0, 0] * ax + poses[li, pi, 0, 1] * ay + poses[li, pi, 0, 2] * az
        gy += poses[li, pi, 1, 0] * ax + poses[li, pi, 1, 1] * ay + poses[li, pi, 1, 2] * az
        gz += poses[li, pi, 2, 0] * ax + poses[li, pi, 2, 1] * ay + poses[li, pi, 2, 2] * az
    return rho, gx, gy, gz


@nb.njit(cache=True)
def field_density_value_at(params, cell_start, items, oversized, grids, inv_cells, layer_i,
                           layer_f, poses, active, n, x, y, z):
    """Density only of all active layers; same arguments as :func:`field_density_at`.

    Returns
    -------
    rho : float
        Sum over the active layers (dimensionless); NaN for a non-finite point (with a layer active).
    """
    # int64 on both branches: a uint64 prange index unified with 0 would become float64.
    pi = np.int64(n) if poses.shape[1] > 1 else np.int64(0)
    rho = 0.0
    for li in range(layer_i.shape[0]):
        if not active[li]:
            continue
        b = layer_i[li]
        ox, oy, oz = _to_object(poses, li, pi, x, y, z)
        rho += density_value_at(
            params[b[0]:b[1]], cell_start[b[2]:b[3]], items[b[4]:b[5]], oversized[b[6]:b[7]],
            grids[b[8]:b[9]], inv_cells[b[8]:b[9]], layer_f[li, 0], layer_f[li, 1], ox, oy, oz)
    return rho


@nb.njit(cache=True, parallel=True)
def _field_query_kernel(params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f,
                        poses, active, pts, order, per_demo, rho, grad):
    """Density and world-frame gradient of a field at many points, in parallel.

    Parameters
    ----------
    params, cell_start, items, oversized, grids, inv_cells, layer_i, layer_f
        ``DensityField.kernel_args()`` (the layers' index arrays concatenated, ``layer_i``
        (L, 10) int64 slice bounds per layer, ``layer_f`` (L, 2) float64 cutoff and floor).
    poses : (L, P, 3, 4) float64
        ``[R | t]`` world_from_object per layer and demo (``P = 1``: shared by all points).
    active : (L,) bool
        Layers to include.
    pts : (M, 3) float64
        World points, m; point ``p`` belongs to demo ``p // per_demo``.
    order : (M,) int64
        Visiting order of the points (a permutation).
    per_demo : int
        Points per demo (the pose index of point ``p`` is ``p // per_demo``).
    rho : (M,) float64, out
        Density (dimensionless).
    grad : (M, 3) float64, out
        Gradient, 1/m, world frame.
    """
    for i in nb.prange(order.shape[0]):
        p = order[i]
        r, gx, gy, gz = field_density_at(params, cell_start, items, oversized, grids, inv_cells,
                                         layer_i, layer_f, poses, active, p // per_demo,
                                         pts[p, 0], pts[p, 1], pts[p, 2])
        rho[p] = r
        grad[p, 0] = gx
        grad[p, 1] = gy
        grad[p, 2] = gz


@nb.njit(cache=True, parallel=True)
def _field_density_kernel(params, cell_start, items, oversized, grids, inv_cells, layer_i,
                          layer_f, poses, active, pts, order, per_demo, rho):
    """Density only of a field at many points, in parallel; arguments as :func:`_field_query_kernel`."""
    for i in nb.prange(order.shape[0]):
        p = order[i]
        rho[p] = field_density_value_at(params, cell_start, items, oversized, grids, inv_cells,
                                        layer_i, layer_f, poses, active, p // per_demo,
                                        pts[p, 0], pts[p, 1], pts[p, 2])


def _as_poses(pose: Any, who: str, field: str) -> np.ndarray:
    """A pose (4x4, (R, t), or batches of them) as a (..., 4, 4) float64 rigid transform."""
    if isinstance(pose, (tuple, list)) and len(pose) == 2:
        r = np.asarray(pose[0], dtype=np.float64)
        t = np.asarray(pose[1], dtype=np.float64)
        if r.shape[-2:] != (3, 3) or t.shape[-1:] != (3,) or r.shape[:-2] != t.shape[:-1] \
                or r.ndim > 3:
            raise input_error(who, field, f"expected (R (3,3), t (3,)) or batches (N,3,3), (N,3); "
                                          f"got {r.shape}, {t.shape}")
        m = np.zeros(r.shape[:-2] + (4, 4))
        m[..., :3, :3] = r
        m[..., :3, 3] = t
        m[..., 3, 3] = 1.0
    else:
        m = np.asarray(pose, dtype=np.float64)
        if m.shape[-2:] != (4, 4) or m.ndim > 3:
            raise input_error(who, field, f"expected a (4, 4) or (N, 4, 4) pose, got {m.shape}")
        if not np.allclose(m[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
            raise input_error(who, field, "expected a rigid transform (last row 0 0 0 1)")
    if not np.all(np.isfinite(m)):
        raise input_error(who, field, "expected finite values")
    r = m[..., :3, :3]
    err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max() if r.size else 0.0
    if err > 1e-6 or (r.size and np.linalg.det(r).min() <= 0):
        raise input_error(who, field, "expected a rotation (orthonormal, det +1) in the 3x3 block")
    return m


@dataclass(frozen=True, eq=False)
class DensityField:
    """Density of several rigid layers (static scene, objects), each indexed in its own frame.

    Build with :meth:`from_layers` or :meth:`from_scene`. The layers' indices are packed into
    shared arrays once; :meth:`with_pose` returns a field sharing them, so moving an object costs
    nothing. Plain arrays, so it pickles to worker processes.

    Attributes
    ----------
    names : tuple of str
        Layer names, in layer order.
    poses : (L, 4, 4) float64
        Current ``world_from_object`` of each layer (m).
    params, cell_start, items, oversized, grids, inv_cells : arrays
        The layers' :class:`DensityIndex` arrays, concatenated (indices stay layer-relative).
    layer_i : (L, 10) int64
        Per layer: ``[p0, p1, c0, c1, i0, i1, o0, o1, g0, g1]``, the slice bounds of its part of
        ``params``, ``cell_start``, ``items``, ``oversized`` and ``grids`` / ``inv_cells``.
    layer_f : (L, 2) float64
        Per layer: ``cutoff_d2, floor``.
    ids : tuple of (N_l,) int64
        Per layer, :attr:`DensityIndex.ids`.
    """

    names: tuple[str, ...]
    poses: np.ndarray
    params: np.ndarray
    cell_start: np.ndarray
    items: np.ndarray
    oversized: np.ndarray
    grids: np.ndarray
    inv_cells: np.ndarray
    layer_i: np.ndarray
    layer_f: np.ndarray
    ids: tuple[np.ndarray, ...] = ()

    def __post_init__(self):
        ln = len(self.names)
        if self.poses.shape != (ln, 4, 4) or self.layer_i.shape != (ln, _LI_NCOLS) \
                or self.layer_f.shape != (ln, 2):
            raise FteError("DensityField: poses, layer_i and layer_f must have one row per layer")

    # -- construction --------------------------------------------------------------------------

    @classmethod
    def from_layers(cls, layers: Mapping[str, DensityIndex],
                    poses: Mapping[str, Pose] | None = None) -> "DensityField":
        """Pack layers (name -> index built in that layer's frame) with their current poses.

        Parameters
        ----------
        layers : mapping str -> DensityIndex
        poses : mapping str -> (4, 4) array or (R (3,3), t (3,)), optional
            ``world_from_object`` per layer (m); missing layers get the identity.
        """
        who = "DensityField.from_layers"
        names = tuple(layers)
        poses = dict(poses or {})
        for nm in poses:
            if nm not in layers:
                raise input_error(who, "poses", f"no layer named {nm!r} (layers: {names})")
        pose_arr = np.tile(np.eye(4), (len(names), 1, 1))
        for li, nm in enumerate(names):
            if nm in poses:
                p = _as_poses(poses[nm], who, f"poses[{nm!r}]")
                if p.shape != (4, 4):
                    raise input_error(who, f"poses[{nm!r}]", "expected one (4, 4) pose")
                pose_arr[li] = p
        idx = [layers[nm] for nm in names]
        for nm, ix in zip(names, idx):
            if not isinstance(ix, DensityIndex):
                raise input_error(who, f"layers[{nm!r}]", "expected a DensityIndex")
        layer_i = np.zeros((len(names), _LI_NCOLS), np.int64)
        layer_f = np.zeros((len(names), 2))
        offs = np.zeros(5, np.int64)
        for li, ix in enumerate(idx):
            sizes = (ix.params.shape[0], ix.cell_start.shape[0], ix.items.shape[0],
                     ix.oversized.shape[0], ix.grids.shape[0])
            for a, sz in enumerate(sizes):
                layer_i[li, 2 * a] = offs[a]
                layer_i[li, 2 * a + 1] = offs[a] + sz
                offs[a] += sz
            layer_f[li] = (ix.cutoff_d2, ix.floor)

        def cat(arrs, dtype, shape):
            return np.ascontiguousarray(np.concatenate(arrs).astype(dtype, copy=False)) if arrs \
                else np.zeros(shape, dtype)

        return cls(
            names=names, poses=pose_arr,
            params=cat([ix.params for ix in idx], np.float64, (0, 10)),
            cell_start=cat([ix.cell_start for ix in idx], np.int64, (0,)),
            items=cat([ix.items for ix in idx], np.int32, (0,)),
            oversized=cat([ix.oversized for ix in idx], np.int32, (0,)),
            grids=cat([ix.grids for ix in idx], np.int64, (0, 7)),
            inv_cells=cat([ix.inv_cells for ix in idx], np.float64, (0,)),
            layer_i=layer_i, layer_f=layer_f, ids=tuple(ix.ids for ix in idx))

    @classmethod
    def from_scene(cls, scene: GaussianScene, objects: Sequence[str] | None = None, *,
                   object_frames: Mapping[str, Pose] | None = None,
                   **build_kwargs: Any) -> "DensityField":
        """Split a scene by object label into a static layer and one layer per object.

        Parameters
        ----------
        scene : GaussianScene
            In the world (robot base) frame; ``labels`` / ``label_names`` name the objects.
        objects : sequence of str, optional
            Objects that get their own (movable) layer; default all of ``scene.label_names``.
            Gaussians of other labels, and unlabelled ones, go to the layer ``"static"``.
        object_frames : mapping str -> pose, optional
            ``world_from_object`` of each object at scan time; the object's Gaussians are indexed
            in that frame and the layer's pose starts there (default identity: the object frame is
            the world frame at scan time, so a pose is the object's displacement).
        **build_kwargs
            Passed to :func:`build_density_index` for every layer.
        """
        who = "DensityField.from_scene"
        if not isinstance(scene, GaussianScene):
            raise input_error(who, "scene", "expected a GaussianScene")
        objects = tuple(scene.label_names if objects is None else objects)
        frames = dict(object_frames or {})
        for nm in list(objects) + list(frames):
            if nm not in scene.label_names:
                raise input_error(who, "objects", f"no object {nm!r} in the scene's label_names "
                                                  f"{scene.label_names}")
            if nm == STATIC_LAYER:
                raise input_error(who, "objects", f"{STATIC_LAYER!r} is the static layer's name")
        obj_labels = [scene.label_names.index(nm) for nm in objects]
        static_mask = ~np.isin(scene.labels, obj_labels)
        layers = {STATIC_LAYER: build_density_index(scene.subset(static_mask), **build_kwargs)}
        poses: dict[str, np.ndarray] = {}
        for nm, lab in zip(objects, obj_labels):
            sub = scene.subset(scene.labels == lab)
            pose = _as_poses(frames.get(nm, np.eye(4)), who, f"object_frames[{nm!r}]")
            r, t = pose[:3, :3], pose[:3, 3]
            means = (sub.means.astype(np.float64) - t) @ r   # R^T (mu - t), row-wise
            if sub.n:
                rot = Rotation.from_matrix(r.T) * Rotation.from_quat(
                    wxyz_to_xyzw(sub.quats_wxyz.astype(np.float64)))
                quats = xyzw_to_wxyz(rot.as_quat())
            else:
                quats = np.zeros((0, 4))
            layers[nm] = build_density_index((means, quats, sub.scales, sub.opacities),
                                             **build_kwargs)
            poses[nm] = pose
        return cls.from_layers(layers, poses)

    # -- poses and masks -----------------------------------------------------------------------

    def _layer(self, name: str, who: str, field: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise input_error(who, field, f"no layer named {name!r} (layers: {self.names})") \
                from None

    def with_pose(self, name: str, pose: Pose) -> "DensityField":
        """A field whose layer ``name`` has the new ``world_from_object`` (shares all arrays)."""
        return self.with_poses({name: pose})

    def with_poses(self, poses: Mapping[str, Pose]) -> "DensityField":
        """A field with several layers moved (shares all index arrays)."""
        who = "DensityField.with_poses"
        new = self.poses.copy()
        for nm, p in poses.items():
            li = self._layer(nm, who, "poses")
            m = _as_poses(p, who, f"poses[{nm!r}]")
            if m.shape != (4, 4):
                raise input_error(who, f"poses[{nm!r}]", "expected one (4, 4) pose")
            new[li] = m
        return replace(self, poses=new)

    def layer(self, name: str) -> DensityIndex:
        """The :class:`DensityIndex` of one layer (views of the packed arrays)."""
        li = self._layer(name, "DensityField.layer", "name")
        b = self.layer_i[li]
        return DensityIndex(
            params=self.params[b[0]:b[1]], cell_start=self.cell_start[b[2]:b[3]],
            items=self.items[b[4]:b[5]], oversized=self.oversized[b[6]:b[7]],
            grids=self.grids[b[8]:b[9]], inv_cells=self.inv_cells[b[8]:b[9]],
            k_sigma=float(np.sqrt(self.layer_f[li, 0])),
            ids=self.ids[li] if self.ids else np.zeros(0, np.int64))

    def active_mask(self, exclude: Sequence[str] = ()) -> np.ndarray:
        """(L,) bool: True for the layers not in ``exclude``; unknown names raise."""
        if isinstance(exclude, str):
            exclude = (exclude,)
        mask = np.ones(len(self.names), dtype=np.bool_)
        for nm in exclude:
            mask[self._layer(nm, "DensityField", "exclude")] = False
        return mask

    def pose_array(self, poses: Mapping[str, Pose] | None = None) -> np.ndarray:
        """(L, P, 3, 4) ``[R | t]`` per layer and demo, for the kernels.

        Parameters
        ----------
        poses : mapping str -> pose, optional
            Overrides of the current poses for this call: one pose ((4, 4) or (R, t)) or one
            per demo ((N, 4, 4) or (R (N,3,3), t (N,3))). ``P = N`` if any override is per
            demo (all such overrides must share ``N``), else 1.
        """
        who = "DensityField.query"
        over: dict[int, np.ndarray] = {}
        npose = 1
        for nm, p in (poses or {}).items():
            li = self._layer(nm, who, "poses")
            m = _as_poses(p, who, f"poses[{nm!r}]")
            if m.ndim == 3:
                if npose not in (1, m.shape[0]) or m.shape[0] == 0:
                    raise input_error(who, f"poses[{nm!r}]",
                                      f"per-demo poses disagree on the number of demos "
                                      f"({npose} vs {m.shape[0]})")
                npose = m.shape[0]
            over[li] = m
        out = np.empty((len(self.names), npose, 3, 4))
        out[:] = self.poses[:, None, :3, :]
        for li, m in over.items():
            out[li] = m[..., :3, :] if m.ndim == 3 else m[None, :3, :]
        return out

    def layer_boxes(self) -> np.ndarray:
        """(L, 2, 3) float64 min and max corner of each layer's support in its own frame, m.

        A point outside a layer's box sees none of its Gaussians (the union of its grid levels,
        which include the cutoff). A layer with oversized Gaussians (evaluated everywhere) gets an
        infinite box; an empty layer an empty one (min > max).
        """
        out = np.empty((len(self.names), 2, 3))
        out[:, 0], out[:, 1] = np.inf, -np.inf
        for li, b in enumerate(self.layer_i):
            if b[7] > b[6]:
                out[li, 0], out[li, 1] = -np.inf, np.inf
                continue
            for g in range(b[8], b[9]):
                if self.grids[g, 4:7].min() <= 0:
                    continue
                h = 1.0 / self.inv_cells[g]
                lo = self.grids[g, 1:4] * h
                out[li, 0] = np.minimum(out[li, 0], lo)
                out[li, 1] = np.maximum(out[li, 1], lo + self.grids[g, 4:7] * h)
        return out

    def kernel_args(self) -> tuple:
        """Arguments for :func:`field_density_at`, in this order:

        ``(params (ΣN,10) float64, cell_start (ΣC+L,) int64, items (Σnnz,) int32,
        oversized (ΣK,) int32, grids (ΣG,7) int64, inv_cells (ΣG,) float64,
        layer_i (L,10) int64, layer_f (L,2) float64)``; then pass ``poses = pose_array(...)``,
        ``active = active_mask(...)``, the demo index and the point.
        """
        return (self.params, self.cell_start, self.items, self.oversized, self.grids,
                self.inv_cells, self.layer_i, self.layer_f)

    # -- queries -------------------------------------------------------------------------------

    def _prepare(self, points: Any, exclude: Sequence[str], poses: Mapping[str, Pose] | None):
        who = "DensityField.query"
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim < 1 or pts.shape[-1] != 3:
            raise input_error(who, "points", f"expected shape (..., 3), got {pts.shape}")
        pose_arr = self.pose_array(poses)
        npose = pose_arr.shape[1]
        if npose > 1:
            if pts.ndim < 2 or pts.shape[0] != npose:
                raise input_error(who, "points", f"per-demo poses for {npose} demos need points "
                                                 f"of shape ({npose}, ..., 3), got {pts.shape}")
            per_demo = int(np.prod(pts.shape[1:-1]))
        else:
            per_demo = int(np.prod(pts.shape[:-1]))
        flat = np.ascontiguousarray(pts.reshape(-1, 3))
        return flat, pts.shape[:-1], pose_arr, self.active_mask(exclude), max(per_demo, 1)

    def _order(self, flat: np.ndarray, active: np.ndarray) -> np.ndarray:
        # World-space sort at the finest cell of the active layers (the static scene's, usually).
        cells = [1.0 / self.inv_cells[b[8]] for li, b in enumerate(self.layer_i)
                 if active[li] and b[9] > b[8]]
        return _locality_order(flat, min(cells) if cells else float("nan"))

    def query(self, points: np.ndarray, *, exclude: Sequence[str] = (),
              poses: Mapping[str, Pose] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Density and world-frame gradient, summed over the layers (one numba kernel call).

        Parameters
        ----------
        points : (..., 3) array, world frame, m
            With per-demo poses: ``(N, ..., 3)``, the leading axis is the demo.
        exclude : sequence of str
            Layers left out of this query (e.g. the grasped object during contact).
        poses : mapping str -> pose, optional
            Per-call overrides of layers' ``world_from_object``: (4, 4), (R, t), or one per demo
            (N, 4, 4) with points (N, M, 3).

        Returns
        -------
        rho : (...) float64
        grad : (..., 3) float64, 1/m, world frame
        """
        flat, lead, pose_arr, active, per_demo = self._prepare(points, exclude, poses)
        rho = np.empty(flat.shape[0])
        grad = np.empty((flat.shape[0], 3))
        if flat.shape[0]:
            _field_query_kernel(*self.kernel_args(), pose_arr, active, flat,
                                self._order(flat, active), per_demo, rho, grad)
        return rho.reshape(lead), grad.reshape(lead + (3,))

    def density(self, points: np.ndarray, *, exclude: Sequence[str] = (),
                poses: Mapping[str, Pose] | None = None) -> np.ndarray:
        """Density only; arguments and shapes as in :meth:`query`."""
        flat, lead, pose_arr, active, per_demo = self._prepare(points, exclude, poses)
        rho = np.empty(flat.shape[0])
        if flat.shape[0]:
            _field_density_kernel(*self.kernel_args(), pose_arr, active, flat,
                                  self._order(flat, active), per_demo, rho)
        return rho.reshape(lead)
