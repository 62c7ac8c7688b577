"""Plain-numpy references of the paper's DTW metrics and the goal error, for the end-to-end tests.

Written from the definitions in :mod:`fte.metrics` (module docstring of ``fte.metrics.dtw``), not
from its code: a full cost matrix and a dynamic programme over anti-diagonals (every cell of a
diagonal at once) that carries (accumulated cost, steps) and takes the lexicographic minimum;
resampling by ``np.interp`` and scipy's ``Slerp``, one sequence at a time. The demos are read
from demos.h5 with h5py directly (teleop schema: ``data/demo_i/obs/eef_pos`` (T, 3) m,
``obs/eef_quat`` (T, 4) xyzw).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation, Slerp


def _to_tool_in_task(pos: np.ndarray, quat: np.ndarray, rec: dict) -> tuple[np.ndarray, np.ndarray]:
    """A file's stored end-effector poses back to the tool frame in the task frame, from the
    conventions record it keeps (``fte_conventions``: ``frame_from_task`` and ``tool_from_ee``,
    4x4), with plain matrix products: ``task_from_tool = inv(frame_from_task) @ frame_from_ee @
    inv(tool_from_ee)``."""
    f_t = np.asarray(rec["frame_from_task"], dtype=np.float64)
    t_e = np.asarray(rec["tool_from_ee"], dtype=np.float64)
    m = np.tile(np.eye(4), (len(pos), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(quat).as_matrix()
    m[:, :3, 3] = pos
    out = np.linalg.inv(f_t) @ m @ np.linalg.inv(t_e)
    return out[:, :3, 3], Rotation.from_matrix(out[:, :3, :3]).as_quat()


def read_demos(path: Path) -> list[dict]:
    """Every demo of a teleop HDF5 file, in index order: pos, quat_xyzw (float64, fte's tool in the
    task frame: converted with the conventions the file records) and the attributes."""
    import json

    out = []
    with h5py.File(path, "r") as f:
        rec = f["data"].attrs.get("fte_conventions")
        rec = json.loads(rec) if rec is not None else None
        keys = sorted(f["data"].keys(), key=lambda k: int(k.split("_")[1]))
        for k in keys:
            g = f["data"][k]
            p, q = g["obs/eef_pos"][:].astype(np.float64), g["obs/eef_quat"][:].astype(np.float64)
            if rec is not None:
                p, q = _to_tool_in_task(p, q, rec)
            out.append({"pos": p, "quat": q, "attrs": dict(g.attrs)})
    return out


def resample_pos(p: np.ndarray, n: int) -> np.ndarray:
    """Linear interpolation at ``n`` uniform values of index-normalised time ``k / (T - 1)``."""
    s = np.linspace(0.0, 1.0, len(p))
    grid = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(grid, s, p[:, d]) for d in range(p.shape[1])], axis=1)


def resample_quat(q: np.ndarray, n: int) -> np.ndarray:
    """Slerp at ``n`` uniform values of index-normalised time (xyzw)."""
    s = np.linspace(0.0, 1.0, len(q))
    return Slerp(s, Rotation.from_quat(q))(np.linspace(0.0, 1.0, n)).as_quat()


def dtw_mean_cost(c: np.ndarray) -> float:
    """``C(p*) / K(p*)`` of the cost matrix ``c`` (n, m), ``p*`` the lexicographic (cost, steps) minimum."""
    n, m = c.shape
    dd = np.full((n, m), np.inf)
    ll = np.zeros((n, m), dtype=np.int64)
    dd[0, 0], ll[0, 0] = c[0, 0], 1
    for d in range(1, n + m - 1):
        i = np.arange(max(0, d - m + 1), min(n, d + 1))
        j = d - i
        cand_d = np.full((3, len(i)), np.inf)
        cand_l = np.zeros((3, len(i)), dtype=np.int64)
        for r, (di, dj) in enumerate(((1, 1), (1, 0), (0, 1))):
            ok = (i >= di) & (j >= dj)
            cand_d[r, ok] = dd[i[ok] - di, j[ok] - dj]
            cand_l[r, ok] = ll[i[ok] - di, j[ok] - dj]
        best = np.lexsort((cand_l, cand_d), axis=0)[0]  # smallest cost, then fewest steps
        cols = np.arange(len(i))
        dd[i, j] = c[i, j] + cand_d[best, cols]
        ll[i, j] = 1 + cand_l[best, cols]
    return float(dd[-1, -1] / ll[-1, -1])


def dtw_position(a: np.ndarray, b: np.ndarray, n: int = 200) -> float:
    """Mean Euclidean distance (m) along the optimal warping path of the resampled positions."""
    return dtw_mean_cost(cdist(resample_pos(a, n), resample_pos(b, n)))


def dtw_orientation(qa: np.ndarray, qb: np.ndarray, n: int = 200) -> float:
    """Mean geodesic angle ``2 arccos |q . q'|`` (rad) along the optimal path of the slerped orientations."""
    x, y = resample_quat(qa, n), resample_quat(qb, n)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    return dtw_mean_cost(2.0 * np.arccos(np.clip(np.abs(x @ y.T), 0.0, 1.0)))


def goal_error(pos: np.ndarray, goals: np.ndarray, bounds: np.ndarray) -> float:
    """Largest distance (m) between the position at each segment's end sample and its goal."""
    return max(float(np.linalg.norm(pos[int(b)] - g)) for b, g in zip(bounds[1:], goals))
