"""Point clouds from files: ``.ply`` (ascii / binary), ``.npy``, ``.xyz`` / ``.txt`` / ``.csv``.

:func:`load_points` reads the robot-frame target cloud of an alignment
(:func:`fte.scene.align.align_scene`); PLY files go through :mod:`fte.io.ply`.
"""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from ..errors import input_error
from .ply import read_vertex, vertex_columns

__all__ = ["load_points"]


def _read_ply_points(path: Path) -> np.ndarray:
    """x, y, z of the ``vertex`` element of a PLY (ascii or binary, any scalar types)."""
    v = read_vertex(path, holds="the points")
    return vertex_columns(path, v, ["x", "y", "z"], "x, y, z")


def _read_text_points(path: Path) -> np.ndarray:
    lines = []
    for ln in path.read_text(errors="replace").splitlines():
        ln = ln.split("#", 1)[0].replace(",", " ").replace(";", " ").strip()
        if ln:
            lines.append(ln)
    if lines:
        try:
            [float(x) for x in lines[0].split()]
        except ValueError:
            lines = lines[1:]  # a header row such as "x,y,z"
    if not lines:
        raise input_error(path, None, "no points; expected lines of 'x y z' (whitespace or comma separated)")
    try:
        table = np.loadtxt(io.StringIO("\n".join(lines)), dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise input_error(path, None, f"unparsable line ({e}); expected numbers 'x y z' per line, "
                                      "all lines with the same number of columns") from None
    if table.shape[1] < 3:
        raise input_error(path, "columns", f"{table.shape[1]} per line, expected at least 3 (x y z first)")
    return table[:, :3]


def load_points(path: str | os.PathLike) -> np.ndarray:
    """Read a target point cloud.

    Formats by extension:

    ``.ply``
        ascii, binary_little_endian or binary_big_endian; the ``vertex`` element's ``x y z``
        (any scalar types; other properties and elements ignored). A 3DGS ``.ply`` gives its
        Gaussian centres.
    ``.npy``
        An (N, 3) array, or (N, >3) whose first three columns are x y z.
    ``.xyz``, ``.txt``, ``.csv``
        One point per line, whitespace, comma or semicolon separated, x y z first (more
        columns are ignored); ``#`` comments and one header row are skipped.

    Returns
    -------
    (N, 3) float64
        Points in the file's frame and units (the robot base frame, m, for a target).

    Raises
    ------
    FteError
        Unknown extension, missing or malformed file, fewer than 3 points, NaN/inf.
    """
    p = Path(path)
    if not p.is_file():
        raise input_error(p, None, "file not found" if not p.exists() else "is not a regular file")
    ext = p.suffix.lower()
    if ext == ".ply":
        pts = _read_ply_points(p)
    elif ext == ".npy":
        try:
            a = np.load(p, allow_pickle=False)
        except ValueError as e:
            raise input_error(p, None, f"not a numeric .npy array ({e})") from None
        if a.ndim != 2 or a.shape[1] < 3 or not np.issubdtype(a.dtype, np.number):
            raise input_error(p, None, f"array of shape {a.shape} and dtype {a.dtype}; expected numeric (N, 3)")
        pts = a[:, :3].astype(np.float64)
    elif ext in (".xyz", ".txt", ".csv"):
        pts = _read_text_points(p)
    else:
        raise input_error(p, None, f"unknown point cloud format {ext!r}; expected .ply, .npy, .xyz, .txt or .csv")
    if len(pts) < 3:
        raise input_error(p, "points", f"{len(pts)} points, expected at least 3")
    if not np.all(np.isfinite(pts)):
        bad = int(np.argmax(~np.isfinite(pts).all(axis=1)))
        raise input_error(p, "points", f"NaN/inf coordinates (first at point {bad}); expected finite numbers")
    return pts
