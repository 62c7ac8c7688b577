"""Input validators shared by the metric modules (all raise :func:`fte.errors.input_error`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from ..demo import QUAT_ZERO_TOL
from ..errors import input_error


def _seq(x: ArrayLike, dim: int, where: str, field: str) -> np.ndarray:
    """A finite float64 ``(T, dim)`` array with ``T >= 1``, or FteError."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != dim or a.shape[0] < 1:
        raise input_error(where, field, f"expected a (T, {dim}) array with T >= 1, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise input_error(where, field, "expected finite values, found NaN or inf")
    return np.ascontiguousarray(a)


def _vec3(x: ArrayLike, where: str, field: str) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise input_error(where, field, f"expected a finite (3,) vector, got {x!r}")
    return v


def _unit_quats(q: np.ndarray, where: str, field: str) -> np.ndarray:
    n = np.linalg.norm(q, axis=-1)
    if np.any(n < QUAT_ZERO_TOL):
        raise input_error(where, field, f"expected unit quaternions (xyzw), found a norm below {QUAT_ZERO_TOL}")
    return q / n[..., None]


def _times(t: ArrayLike | None, length: int, where: str, field: str) -> np.ndarray | None:
    if t is None:
        return None
    tt = np.asarray(t, dtype=np.float64).reshape(-1)
    if tt.shape[0] != length:
        raise input_error(where, field, f"expected {length} timestamps (one per sample), got {tt.shape[0]}")
    if not np.all(np.isfinite(tt)) or (length > 1 and np.any(np.diff(tt) <= 0)):
        raise input_error(where, field, "expected finite, strictly increasing timestamps (s)")
    return tt


def _check_n(n: int | None, where: str) -> int | None:
    if n is None:
        return None
    if int(n) != n or n < 1:
        raise input_error(where, "n_samples", f"expected a positive integer or None, got {n!r}")
    return int(n)



def _to_csr(seqs, dim: int, where: str, field: str) -> tuple[np.ndarray, np.ndarray]:
    """A (N, T, dim) array or a list of (T_k, dim) arrays as ``flat (sum T_k, dim), offsets``."""
    if isinstance(seqs, np.ndarray) and seqs.ndim == 3:
        if seqs.shape[2] != dim or seqs.shape[1] < 1:
            raise input_error(where, field,
                              f"expected (N, T, {dim}) or a list of (T_k, {dim}) arrays, got {seqs.shape}")
        n, t = seqs.shape[:2]
        flat = _seq(seqs.reshape(n * t, dim), dim, where, field)
        return flat, np.arange(n + 1, dtype=np.int64) * t
    if isinstance(seqs, np.ndarray) or not isinstance(seqs, Sequence) or len(seqs) == 0:
        raise input_error(where, field, f"expected (N, T, {dim}) or a non-empty list of (T_k, {dim}) arrays")
    arrs = [_seq(a, dim, where, f"{field}[{k}]") for k, a in enumerate(seqs)]
    lens = np.array([len(a) for a in arrs], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    return np.concatenate(arrs, axis=0), offsets


def _times_csr(t, offsets: np.ndarray, where: str, field: str) -> np.ndarray | None:
    if t is None:
        return None
    lens = np.diff(offsets)
    if isinstance(t, np.ndarray) and t.ndim >= 2:
        tt = [t[k] for k in range(t.shape[0])]
    else:
        tt = list(t)
    if len(tt) != len(lens):
        raise input_error(where, field, f"expected {len(lens)} timestamp arrays (one per demo), got {len(tt)}")
    return np.concatenate([_times(a, int(n), where, f"{field}[{k}]") for k, (a, n) in enumerate(zip(tt, lens))])
