"""PLY files: the ``vertex`` element as a numpy structured array, with errors that name the file.

The one PLY reader of the package: the 3DGS scene reader (:func:`fte.io.splat.read_ply`) and the
point-cloud reader (:func:`fte.io.points.load_points`) both go through :func:`read_vertex`. The
header and the data are parsed by the ``plyfile`` library (ascii, binary little- and big-endian,
every scalar type of the PLY specification, list properties); this module adds a bounded scan of
the header (so a large file that is not a PLY fails fast) and turns every failure into an
:class:`~fte.errors.FteError` naming the file, the field and what was expected.

Values keep the type the header declares (``float`` properties read as float32, also from ascii
files) and the file's byte order; callers convert what they use.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElementParseError, PlyHeaderParseError, PlyListProperty

from ..errors import input_error

__all__ = ["read_vertex", "vertex_columns", "MAX_HEADER_BYTES"]

#: A header longer than this (bytes) without ``end_header`` is rejected before parsing.
MAX_HEADER_BYTES = 16 * 1024 * 1024


def _scan_header(path: Path) -> tuple[str | None, list[str]]:
    """Check that ``path`` starts with ``ply`` and has an ASCII header ending in ``end_header``.

    A scan for the end of the header, not a parser (``plyfile`` parses the lines): it bounds the
    work on files that are not PLYs, and notes the format word and the element names so that a
    wrong format or a missing ``vertex`` element is reported before any data is read.

    Returns
    -------
    fmt : str or None
        The word after ``format``.
    elements : list of str
        The element names, in header order.
    """
    fmt, elements = None, []
    try:
        with open(path, "rb") as f:
            first = f.readline(64)
            if first.rstrip(b"\r\n") != b"ply":
                raise input_error(path, None, f"not a PLY file (first line {first[:20]!r}, expected b'ply')")
            while True:
                raw = f.readline(65536)
                if not raw:
                    raise input_error(path, "header", "ends before 'end_header' (truncated or not a PLY file)")
                if f.tell() > MAX_HEADER_BYTES:
                    raise input_error(path, "header", f"longer than {MAX_HEADER_BYTES} bytes without 'end_header'")
                try:
                    parts = raw.decode("ascii").split()
                except UnicodeDecodeError:
                    raise input_error(path, "header", f"non-ASCII header line {raw[:40]!r}") from None
                if parts == ["end_header"]:
                    return fmt, elements
                if len(parts) >= 2 and parts[0] == "format":
                    fmt = parts[1]
                elif len(parts) >= 2 and parts[0] == "element":
                    elements.append(parts[1])
    except FileNotFoundError:
        raise input_error(path, None, "file not found") from None
    except IsADirectoryError:
        raise input_error(path, None, "is a directory, expected a file") from None


def read_vertex(path: str | os.PathLike, *, holds: str = "the points", allow_ascii: bool = True) -> np.ndarray:
    """The ``vertex`` element of a PLY file as a numpy structured array.

    Parameters
    ----------
    path : path-like
    holds : str
        What the vertex element is expected to hold, for the error when it is missing
        (e.g. ``"the Gaussians"``).
    allow_ascii : bool
        Accept ``format ascii``; when False an ascii file is an error (the 3DGS trainers write
        binary little-endian).

    Returns
    -------
    (N,) structured array
        One field per vertex property, in header order, with the declared type and the file's
        byte order (a plain in-memory array, not a view of the file). Other elements are read
        (and checked) but not returned.

    Raises
    ------
    FteError
        Missing file, not a PLY, a malformed or unterminated header, ascii when ``allow_ascii`` is
        False, no ``vertex`` element, list or duplicate vertex properties, or data that ends
        before the counts the header declares (truncated) or does not parse.
    """
    p = Path(path)
    fmt, elements = _scan_header(p)
    if fmt == "ascii" and not allow_ascii:
        raise input_error(p, "format", "ASCII PLY is not supported; expected binary_little_endian "
                                       "(as written by the 3DGS trainers)")
    if "vertex" not in elements:
        raise input_error(p, "element vertex", f"missing; expected {holds} as a 'vertex' element")
    try:
        ply = PlyData.read(str(p), mmap="c")
    except PlyHeaderParseError as e:
        raise input_error(p, "header", f"line {e.line}: {e.message}") from None
    except PlyElementParseError as e:
        el = e.element
        if e.message == "early end-of-file" and el is not None:
            if fmt == "ascii":
                got = f"{e.row} of {el.count} {el.name} lines"
            elif any(isinstance(q, PlyListProperty) for q in el.properties):
                got = f"the header declares {el.count} {el.name} items, the file holds {e.row}"
            else:
                size = el.dtype("<").itemsize
                got = (f"the header declares {el.count} {el.name} items x {size} bytes = {el.count * size} bytes, "
                       f"the file holds {e.row} complete items")
            raise input_error(p, f"element {el.name}", f"truncated: {got}") from None
        where = f"element {el.name}" if el is not None else "data"
        row = f"row {e.row}: " if e.row is not None else ""
        prop = f"property {e.prop.name!r}: " if e.prop is not None else ""
        raise input_error(p, where, f"{row}{prop}{e.message}; expected the values the header declares") from None
    except ValueError as e:  # plyfile: duplicate element or property names
        raise input_error(p, "header", f"duplicate names ({e}); expected unique element and property names") from None
    el = ply["vertex"]
    if any(isinstance(q, PlyListProperty) for q in el.properties):
        raise input_error(p, "element vertex", "has list properties; expected scalar properties only")
    return np.array(el.data, copy=True)


def vertex_columns(path: str | os.PathLike, v: np.ndarray, names: list[str], expected: str) -> np.ndarray:
    """Columns of a vertex array as one float64 table, or an error naming the first missing one.

    Parameters
    ----------
    path : path-like
        The file ``v`` came from (for the message).
    v : (N,) structured array
        From :func:`read_vertex`.
    names : list of str
        Property names, in the order of the output columns.
    expected : str
        The layout the caller expects, for the message (e.g. ``"x, y, z"``).

    Returns
    -------
    (N, len(names)) float64 array
    """
    missing = [nm for nm in names if nm not in v.dtype.names]
    if missing:
        also = f" (also missing: {', '.join(missing[1:])})" if len(missing) > 1 else ""
        raise input_error(path, f"property {missing[0]}", f"missing from element vertex{also}; expected {expected}")
    return np.stack([v[nm].astype(np.float64) for nm in names], axis=1)
