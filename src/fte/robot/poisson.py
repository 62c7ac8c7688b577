"""Blue-noise (Poisson-disk) subsets of surface samples: no two kept points closer than a radius.

Plain area-weighted random points clump and leave gaps (a Poisson process): a disc splat at each
point must be wide enough to close the largest gaps, and then spills over the surface's edges.
Greedy dart throwing over many random candidates keeps a candidate only when no kept point of the
same group facing the same way (normals less than 90 degrees apart) lies within the radius, so the
kept points are evenly spread and the largest gap is about the radius. Points on the two faces of
a thin plate (opposite normals) or on different links do not suppress each other.
"""

from __future__ import annotations

import numba
import numpy as np

__all__ = ["poisson_disk_count", "poisson_disk_mask"]


@numba.njit(cache=True)
def _greedy(cell, by_cell, keys, starts, stride_x, stride_y, p, n, group, r2):
    m = len(p)
    kept = np.zeros(m, np.bool_)
    for i in range(m):  # candidate order: the candidates are i.i.d., so this is random order
        ok = True
        for dxy in range(9):
            # the middle column first (the likeliest conflict); its three z cells are consecutive keys
            dx = (dxy // 3 + 1) % 3 - 1
            dy = (dxy % 3 + 1) % 3 - 1
            base = cell[i] + dx * stride_x + dy * stride_y
            c = np.searchsorted(keys, base - 1)
            while ok and c < len(keys) and keys[c] <= base + 1:
                for jj in range(starts[c], starts[c + 1]):
                    j = by_cell[jj]
                    if not kept[j] or group[j] != group[i]:
                        continue
                    d0 = p[i, 0] - p[j, 0]
                    d1 = p[i, 1] - p[j, 1]
                    d2 = p[i, 2] - p[j, 2]
                    if (d0 * d0 + d1 * d1 + d2 * d2 < r2
                            and n[i, 0] * n[j, 0] + n[i, 1] * n[j, 1] + n[i, 2] * n[j, 2] > 0.0):
                        ok = False
                        break
                c += 1
            if not ok:
                break
        kept[i] = ok
    return kept


def poisson_disk_mask(points: np.ndarray, normals: np.ndarray, groups: np.ndarray, radius: float) -> np.ndarray:
    """Greedy Poisson-disk subset of candidates, taken in their order.

    Parameters
    ----------
    points : (M, 3) float64, m
    normals : (M, 3) float64, unit
    groups : (M,) int64
        Only points of the same group suppress each other.
    radius : float, m
        Minimum distance between kept points of a group that face the same way.

    Returns
    -------
    (M,) bool, the kept candidates
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    if len(p) == 0:
        return np.zeros(0, bool)
    q = np.floor(p / radius).astype(np.int64)
    q -= q.min(axis=0) - 1  # a margin of one cell: neighbour keys of border cells stay distinct
    dims = q.max(axis=0) + 2
    cell = (q[:, 0] * dims[1] + q[:, 1]) * dims[2] + q[:, 2]
    by_cell = np.argsort(cell, kind="stable")
    keys, first = np.unique(cell[by_cell], return_index=True)
    starts = np.append(first, len(p)).astype(np.int64)
    return _greedy(cell, by_cell, keys, starts, np.int64(dims[1] * dims[2]), np.int64(dims[2]), p,
                   np.ascontiguousarray(normals, dtype=np.float64), np.ascontiguousarray(groups, dtype=np.int64),
                   float(radius) ** 2)


def poisson_disk_count(points: np.ndarray, normals: np.ndarray, groups: np.ndarray, n_target: int,
                       radius0: float, rtol: float = 0.005, max_iter: int = 8) -> np.ndarray:
    """:func:`poisson_disk_mask` with the radius adjusted until about ``n_target`` points are kept.

    The kept count of a maximal Poisson-disk set scales as ``radius**-2``; from ``radius0`` the
    radius is rescaled by ``sqrt(kept / n_target)`` until the count is within ``rtol`` (or
    ``max_iter`` tries, the closest one kept).

    Returns
    -------
    (M,) bool
    """
    r = float(radius0)
    best = None
    for _ in range(max_iter):
        mask = poisson_disk_mask(points, normals, groups, r)
        k = int(mask.sum())
        if best is None or abs(k - n_target) < abs(int(best.sum()) - n_target):
            best = mask
        if k == 0 or abs(k - n_target) <= rtol * n_target:
            break
        r *= np.sqrt(k / n_target)
    return best
