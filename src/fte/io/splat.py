"""3D Gaussian Splatting scene files: INRIA ``.ply``, antimatter15 ``.splat``, Niantic ``.spz``.

Every reader returns a :class:`~fte.gaussians.GaussianScene` in activated form (linear
scales in m, opacities 0..1, unit quaternions wxyz, SH ``(N, K, 3)``) and validates what it
reads: a bad file raises :class:`~fte.errors.FteError` naming the file, the field and what
was expected. Writers go through a temporary file and a rename, so no half-written file is
left under the final name.

Formats
-------
INRIA ``.ply`` (the 3DGS training output)
    Binary PLY, one ``vertex`` element with float properties ``x y z``, optional
    ``nx ny nz``, ``f_dc_0..2``, ``f_rest_0..M-1`` (``M = 3 ((d+1)^2 - 1)``, channel-major:
    all red higher-order coefficients, then green, then blue), ``opacity`` (logit),
    ``scale_0..2`` (natural log), ``rot_0..3`` (w, x, y, z; not necessarily normalised).
    Properties may come in any order and any scalar type; other elements are read past
    (:mod:`fte.io.ply`, the ``plyfile`` library). Little- and big-endian binary are read;
    ASCII PLY is rejected.
antimatter15 ``.splat``
    32 bytes per Gaussian, no header: position f32x3, linear scale f32x3, RGBA u8x4
    (``rgb = 0.5 + SH_C0 * dc``, ``a = opacity``), rotation u8x4 (w, x, y, z) stored as
    ``q / |q| * 128 + 128``. Degree 0 only.
Niantic ``.spz``
    Versions 1-3: a gzip stream holding a 16-byte header (magic ``0x5053474e`` "NGSP",
    version, numPoints, shDegree, fractionalBits, flags, reserved) then, attribute by
    attribute: positions (24-bit signed fixed point, ``fractionalBits`` fraction bits;
    float16 in version 1), alphas (u8, ``sigmoid(logit) * 255``), colours (u8,
    ``dc * 0.15 * 255 + 127.5``), scales (u8, ``(log s + 10) * 16``), rotations (version 3:
    4 bytes "smallest three", 2-bit index of the largest xyzw component and 3 x (sign +
    9-bit magnitude / sqrt(2)); versions 1-2: 3 bytes, xyz with w >= 0 derived, each
    ``q * 127.5 + 127.5``), SH (u8, ``x * 128 + 128``, coefficient-major with the colour
    channel fastest). Version 4: a plain 32-byte header (the same fields plus numStreams and
    tocByteOffset), optional extension records, a table of contents (compressed and
    uncompressed u64 sizes per stream) and one zstd stream per non-empty attribute, in the
    same attribute order. This follows the reference implementation nianticlabs/spz
    (``load-spz.cc``). SH degree 4 files are read with band 4 dropped (with a warning).

SPZ coordinate convention
-------------------------
The spz specification stores data in RUB axes (x right, y up, z back: OpenGL / three.js),
while 3DGS ``.ply`` (COLMAP / OpenCV cameras) is RDF (x right, y down, z forward). The
reference library converts on load and save to the system the caller names. Here
``read_spz(path, coordinate="RDF")`` (the default) returns data in RDF, so an spz made
from a 3DGS ``.ply`` with the reference converter told ``from=RDF`` reads back in the
``.ply``'s frame, and ``write_spz`` followed by ``read_spz`` is the identity up to
quantisation. ``coordinate=None`` (or ``"RUB"``) returns the stored axes unchanged; any
of the reference's 16 axis codes (``"RDF"``, ``"LUF"``, ``"RFU"`` ...) may be named. A
file carrying the Adobe coordinate-system extension (type ``0xADBE0003``) is taken to be
stored in the system it records instead of RUB. Files written by tools that did no
conversion (e.g. the reference ``ply_to_spz`` command, which packs UNSPECIFIED) are in
the ``.ply`` frame already: read those with ``coordinate=None``. Converting axes moves
positions, turns the Gaussians and transforms the SH coefficients (mirrors included).
"""

from __future__ import annotations

import gzip
import os
import re
import struct
import warnings
import zlib
from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured
from scipy.spatial.transform import Rotation
from scipy.special import expit

from ..errors import FteError, input_error
from ..gaussians import SH_C0, GaussianScene, sh_degree_from_k
from ..rotations import wxyz_to_xyzw, xyzw_to_wxyz
from ..sh import rotate_sh, sh_band_matrices
from .atomic import atomic_path
from .ply import read_vertex, vertex_columns

__all__ = [
    "splat_count",
    "spz_header",
    "read_ply",
    "write_ply",
    "read_splat",
    "write_splat",
    "read_spz",
    "write_spz",
    "read_scene",
    "write_scene",
    "SPZ_COORDINATE_SYSTEMS",
    "spz_axes_matrix",
]

#: Largest linear scale (m) a reader accepts: beyond it the file is broken, not a scene.
MAX_SCALE_M = 1e3

# --------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------


def _atomic_write(path: str | os.PathLike, write: Callable[[object], None]) -> None:
    """Write through ``write(fileobj)`` into a temporary file beside ``path``, then move it into place.

    :func:`fte.io.atomic.atomic_path` does the temporary name, the rename and the clean-up on
    failure; the finished file gets the permissions a plain ``open`` would give (umask applied).
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())


def _first_bad(mask: np.ndarray) -> int:
    """Index of the first Gaussian for which ``mask`` (N,) or (N, ...) is True."""
    m = mask.reshape(len(mask), -1).any(axis=1)
    return int(np.argmax(m))


def _check_finite(source, field: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        n = int(bad.reshape(len(a), -1).any(axis=1).sum())
        raise input_error(source, field,
                          f"{n} Gaussian(s) have NaN/inf values (first at index {_first_bad(bad)}); "
                          "expected finite numbers")


def _unit_quats(source, field: str, q: np.ndarray) -> np.ndarray:
    """Normalise (N, 4) quaternions; zero ones are an error. Float32 out."""
    q = q.astype(np.float64, copy=False)
    norm = np.linalg.norm(q, axis=1)
    zero = ~(norm > 1e-12)
    if zero.any():
        raise input_error(source, field,
                          f"{int(zero.sum())} zero quaternion(s) (first at index {int(np.argmax(zero))}); "
                          "expected a non-zero rotation")
    out = q / norm[:, None]
    # Keep quaternions that are already unit to float32 precision as they are, so a file we
    # wrote reads back bit for bit.
    keep = np.abs(norm - 1.0) < 2e-7
    out[keep] = q[keep]
    return out.astype(np.float32)


def _linear_scales(source, field: str, s: np.ndarray, max_scale_m: float) -> np.ndarray:
    """Validate linear scales (N, 3) float64; float32 out."""
    bad = ~(s > 0)
    if bad.any():
        raise input_error(source, field,
                          f"{int(bad.any(axis=1).sum())} Gaussian(s) have non-positive scales "
                          f"(first at index {_first_bad(bad)}, value {s[_first_bad(bad)].tolist()}); "
                          "expected > 0")
    big = s > max_scale_m
    if big.any():
        i = _first_bad(big)
        raise input_error(source, field,
                          f"{int(big.any(axis=1).sum())} Gaussian(s) have absurd scales above {max_scale_m:g} m "
                          f"(first at index {i}, value {s[i].tolist()}); the file is corrupt or not in "
                          "the expected encoding")
    out = s.astype(np.float32)
    if not (out > 0).all():
        i = _first_bad(~(out > 0))
        raise input_error(source, field, f"scale underflows to 0 in float32 at index {i} ({s[i].tolist()})")
    return out


def _scene(means, quats, scales, opacities, sh) -> GaussianScene:
    return GaussianScene(
        means=np.ascontiguousarray(means, dtype=np.float32),
        quats_wxyz=np.ascontiguousarray(quats, dtype=np.float32),
        scales=np.ascontiguousarray(scales, dtype=np.float32),
        opacities=np.ascontiguousarray(opacities, dtype=np.float32),
        sh=np.ascontiguousarray(sh, dtype=np.float32),
    )


def _check_scene_for_write(path, scene: GaussianScene) -> None:
    for name, a in (("means", scene.means), ("quats_wxyz", scene.quats_wxyz), ("scales", scene.scales),
                    ("opacities", scene.opacities), ("sh", scene.sh)):
        _check_finite(path, name, np.asarray(a))
    if scene.n and not (scene.scales > 0).all():
        raise input_error(path, "scales", f"non-positive scale at index {_first_bad(~(scene.scales > 0))}; "
                                          "expected > 0")
    if scene.n and not (np.linalg.norm(scene.quats_wxyz.astype(np.float64), axis=1) > 1e-12).all():
        raise input_error(path, "quats_wxyz", "zero quaternion; expected a rotation")


def _read_bytes(path) -> bytes:
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise input_error(path, None, "file not found") from None
    except IsADirectoryError:
        raise input_error(path, None, "is a directory, expected a file") from None


# --------------------------------------------------------------------------------------
# INRIA .ply
# --------------------------------------------------------------------------------------

_INRIA_LAYOUT = "the INRIA 3DGS vertex layout (x y z f_dc_0..2 [f_rest_*] opacity scale_0..2 rot_0..3)"


def _ply_fields(path, v: np.ndarray, names: list[str]) -> np.ndarray:
    return vertex_columns(path, v, names, _INRIA_LAYOUT)


def read_ply(path: str | os.PathLike, *, max_scale_m: float = MAX_SCALE_M) -> GaussianScene:
    """Read an INRIA 3DGS ``.ply`` (binary, any SH degree 0-3, with or without normals).

    Parameters
    ----------
    path : path-like
    max_scale_m : float
        Largest accepted linear scale (after ``exp``), m.

    Returns
    -------
    GaussianScene
        Activated: ``opacities = sigmoid(opacity)``, ``scales = exp(scale_i)``, quaternions
        normalised (wxyz), ``sh[:, 0] = f_dc``, ``sh[:, 1:, c] = f_rest[c*(K-1):(c+1)*(K-1)]``.
    """
    v = read_vertex(path, holds="the Gaussians", allow_ascii=False)
    names = v.dtype.names
    rest = sorted(int(m.group(1)) for nm in names if (m := re.fullmatch(r"f_rest_(\d+)", nm)))
    if rest != list(range(len(rest))):
        gap = next(i for i in range(len(rest) + 1) if i >= len(rest) or rest[i] != i)
        raise input_error(path, f"property f_rest_{gap}", f"missing (found {len(rest)} f_rest properties, "
                                                          f"expected f_rest_0..f_rest_{len(rest) - 1} without gaps)")
    if len(rest) not in (0, 9, 24, 45):
        raise input_error(path, "f_rest", f"{len(rest)} f_rest properties; expected 3*((d+1)^2-1) for SH degree "
                                          "d = 0..3, i.e. 0, 9, 24 or 45")
    k = len(rest) // 3 + 1
    means = _ply_fields(path, v, ["x", "y", "z"])
    dc = _ply_fields(path, v, ["f_dc_0", "f_dc_1", "f_dc_2"])
    logit = _ply_fields(path, v, ["opacity"])[:, 0]
    log_s = _ply_fields(path, v, ["scale_0", "scale_1", "scale_2"])
    rot = _ply_fields(path, v, ["rot_0", "rot_1", "rot_2", "rot_3"])
    for field, a in (("x/y/z", means), ("f_dc", dc), ("opacity", logit), ("scale_0..2", log_s), ("rot_0..3", rot)):
        _check_finite(path, field, a)
    n = len(v)
    sh = np.empty((n, k, 3), dtype=np.float32)
    sh[:, 0, :] = dc
    if k > 1:
        fr = structured_to_unstructured(v[[f"f_rest_{i}" for i in range(len(rest))]], dtype=np.float32)
        _check_finite(path, "f_rest", fr)
        sh[:, 1:, :] = fr.reshape(n, 3, k - 1).transpose(0, 2, 1)  # channel-major in the file
    with np.errstate(over="ignore"):
        scales = _linear_scales(path, "scale_0..2", np.exp(log_s), max_scale_m)
    quats = _unit_quats(path, "rot_0..3", rot)
    return _scene(means, quats, scales, expit(logit), sh)


def write_ply(path: str | os.PathLike, scene: GaussianScene, *, normals: bool = True) -> None:
    """Write an INRIA 3DGS binary little-endian ``.ply``.

    Parameters
    ----------
    path : path-like
    scene : GaussianScene
    normals : bool
        Write ``nx ny nz`` (zeros) as the INRIA trainer does; some viewers expect them.

    Notes
    -----
    Property order is the INRIA one. Opacities are clipped to ``[1e-7, 1 - 1e-7]`` before
    the logit so that 0 and 1 stay finite. Means, quaternions and SH are stored as the
    scene's float32 values (bit-exact round trip); opacities and scales go through
    logit/log and read back to float32 rounding.
    """
    _check_scene_for_write(path, scene)
    n, k = scene.n, scene.sh.shape[1]
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals else []) + ["f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * (k - 1))]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    # One contiguous (N, P) float32 table (normals stay zero); its bytes are the records.
    table = np.zeros((n, len(names)), dtype="<f4")
    c = 6 if normals else 3
    table[:, 0:3] = scene.means
    table[:, c:c + 3] = scene.sh[:, 0, :]
    m = 3 * (k - 1)
    table[:, c + 3:c + 3 + m] = scene.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, m)  # channel-major
    c += 3 + m
    o = np.clip(scene.opacities.astype(np.float64), 1e-7, 1.0 - 1e-7)
    table[:, c] = np.log(o / (1.0 - o))
    table[:, c + 1:c + 4] = np.log(scene.scales.astype(np.float64))
    table[:, c + 4:c + 8] = scene.quats_wxyz
    header = "ply\nformat binary_little_endian 1.0\ncomment written by fte\n"
    header += f"element vertex {n}\n" + "".join(f"property float {nm}\n" for nm in names) + "end_header\n"

    def write(f):
        f.write(header.encode("ascii"))
        f.write(table.tobytes())

    _atomic_write(path, write)


# --------------------------------------------------------------------------------------
# antimatter15 .splat
# --------------------------------------------------------------------------------------

_SPLAT_DTYPE = np.dtype([("pos", "<f4", (3,)), ("scale", "<f4", (3,)), ("rgba", "u1", (4,)), ("rot", "u1", (4,))])


def read_splat(path: str | os.PathLike, *, max_scale_m: float = MAX_SCALE_M) -> GaussianScene:
    """Read an antimatter15 ``.splat`` (32 bytes a Gaussian, SH degree 0).

    Returns
    -------
    GaussianScene
        ``sh[:, 0] = (rgb / 255 - 0.5) / SH_C0``, ``opacities = a / 255``,
        ``quats_wxyz = normalise((rot - 128) / 128)``, scales as stored (linear).
    """
    data = _read_bytes(path)
    if len(data) == 0:
        raise input_error(path, None, "empty file; expected 32 bytes per Gaussian")
    if len(data) % _SPLAT_DTYPE.itemsize:
        raise input_error(path, None, f"size {len(data)} bytes is not a multiple of 32 (truncated, or not a "
                                      ".splat file)")
    a = np.frombuffer(data, dtype=_SPLAT_DTYPE)
    means = a["pos"].astype(np.float64)
    scales = a["scale"].astype(np.float64)
    _check_finite(path, "position", means)
    _check_finite(path, "scale", scales)
    scales32 = _linear_scales(path, "scale", scales, max_scale_m)
    quats = _unit_quats(path, "rotation", (a["rot"].astype(np.float64) - 128.0) / 128.0)
    rgba = a["rgba"].astype(np.float64) / 255.0
    sh = ((rgba[:, :3] - 0.5) / SH_C0)[:, None, :]
    return _scene(means, quats, scales32, rgba[:, 3], sh)


def _round_half_away(x: np.ndarray) -> np.ndarray:
    """C's ``round``: halves away from zero (numpy rounds halves to even)."""
    return np.trunc(x + np.copysign(np.asarray(0.5, dtype=x.dtype), x))


def _to_u8(x: np.ndarray) -> np.ndarray:
    return np.clip(_round_half_away(x), 0, 255).astype(np.uint8)


def write_splat(path: str | os.PathLike, scene: GaussianScene) -> None:
    """Write an antimatter15 ``.splat`` (SH beyond DC is dropped; colours clipped to 0..1).

    Gaussians keep their order (the antimatter15 converter sorts by size x opacity for
    progressive loading; viewers sort per frame anyway). Values are rounded to nearest.
    """
    _check_scene_for_write(path, scene)
    a = np.zeros(scene.n, dtype=_SPLAT_DTYPE)
    a["pos"] = scene.means
    a["scale"] = scene.scales
    rgb = np.clip(0.5 + SH_C0 * scene.sh[:, 0, :].astype(np.float64), 0.0, 1.0)
    a["rgba"][:, :3] = _to_u8(rgb * 255.0)
    a["rgba"][:, 3] = _to_u8(np.clip(scene.opacities.astype(np.float64), 0, 1) * 255.0)
    q = scene.quats_wxyz.astype(np.float64)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    a["rot"] = _to_u8(q * 128.0 + 128.0)
    _atomic_write(path, lambda f: f.write(a.tobytes()))


# --------------------------------------------------------------------------------------
# Niantic .spz
# --------------------------------------------------------------------------------------

_SPZ_MAGIC = 0x5053474E  # "NGSP" little-endian
_SPZ_FLAG_ANTIALIASED = 0x1
_SPZ_FLAG_EXTENSIONS = 0x2
_SPZ_COLOR_SCALE = 0.15
_SPZ_EXT_COORDINATE_SYSTEM = 0xADBE0003
_SQRT1_2 = 0.7071067811865476
_LEGACY_HEADER = struct.Struct("<IIIBBBB")  # 16 bytes
_NGSP_HEADER = struct.Struct("<IIIBBBBI12x")  # 32 bytes

#: The reference's CoordinateSystem enum (value -> axis code: x, y, z directions).
SPZ_COORDINATE_SYSTEMS = {
    1: "LDB", 2: "RDB", 3: "LUB", 4: "RUB", 5: "LDF", 6: "RDF", 7: "LUF", 8: "RUF",
    9: "LFD", 10: "RFD", 11: "LFU", 12: "RFU", 13: "LBD", 14: "RBD", 15: "LBU", 16: "RBU",
}
_AXIS_VECTORS = {"R": (0, 1.0), "L": (0, -1.0), "U": (1, 1.0), "D": (1, -1.0), "B": (2, 1.0), "F": (2, -1.0)}


def spz_axes_matrix(src: str, dst: str) -> np.ndarray:
    """Signed permutation ``M`` with ``x_dst = M x_src`` between two axis codes.

    A code names where the x, y, z axes point: R/L (right/left), U/D (up/down), F/B
    (front/back), e.g. ``"RUB"`` (spz, OpenGL) or ``"RDF"`` (3DGS ``.ply``, OpenCV).
    """
    mats = []
    for code in (src, dst):
        c = str(code).upper()
        if len(c) != 3 or any(ch not in _AXIS_VECTORS for ch in c) or len({_AXIS_VECTORS[ch][0] for ch in c}) != 3:
            raise FteError(f"spz coordinate system {code!r}: expected three letters, one of R/L, U/D, F/B each "
                           "(e.g. 'RDF', 'RUB')")
        a = np.zeros((3, 3))
        for j, ch in enumerate(c):
            i, sgn = _AXIS_VECTORS[ch]
            a[i, j] = sgn  # column j: physical direction of axis j
        mats.append(a)
    return mats[1].T @ mats[0]


def _convert_axes(means, quats_wxyz, sh, m: np.ndarray):
    """Re-express Gaussians under an orthogonal change of axes ``x' = M x`` (det +-1)."""
    if np.allclose(m, np.eye(3)):
        return means, quats_wxyz, sh
    if np.count_nonzero(m) == 3 and np.allclose(np.abs(np.diag(m)), 1.0):
        # Axis flips (the usual RUB <-> RDF): exact sign changes, as the reference does. The
        # SH signs are the parities of the basis polynomials, read off the band matrices.
        f = np.diag(m)
        k = sh.shape[1]
        signs = np.concatenate([np.round(np.diag(b)) for b in sh_band_matrices(m, sh_degree_from_k(k))])
        q = np.asarray(quats_wxyz) * np.array([1.0, f[1] * f[2], f[0] * f[2], f[0] * f[1]], dtype=np.float32)
        return np.asarray(means) * f.astype(np.float32), q, np.asarray(sh) * signs.astype(np.float32)[None, :, None]
    # A mirror (det -1) acts on covariances like the rotation -M: M S M^T = (-M) S (-M)^T.
    p = m if np.linalg.det(m) > 0 else -m
    means = means.astype(np.float64) @ m.T
    if len(quats_wxyz):
        r = Rotation.from_matrix(p) * Rotation.from_quat(wxyz_to_xyzw(quats_wxyz.astype(np.float64)))
        quats_wxyz = xyzw_to_wxyz(r.as_quat())
    sh = rotate_sh(sh.astype(np.float64), m)  # SH bands are closed under mirrors too
    return means, quats_wxyz, sh


def _resolve_coordinate(coordinate: str | None) -> str | None:
    if coordinate is None:
        return None
    c = str(coordinate).upper()
    if c == "UNSPECIFIED":
        return None
    spz_axes_matrix(c, c)  # validates the code
    return c


def _zstd_codec():
    """(decompress(data, size) -> bytes, compress(data) -> bytes) from zstandard or numcodecs."""
    try:
        import zstandard

        return (lambda b, n: zstandard.ZstdDecompressor().decompress(b, max_output_size=n),
                lambda b: zstandard.ZstdCompressor(level=12).compress(b))
    except ImportError:
        pass
    try:
        from numcodecs import Zstd

        codec = Zstd(level=12)
        return (lambda b, n: bytes(codec.decode(b)), lambda b: bytes(codec.encode(b)))
    except ImportError:
        raise FteError("spz version 4 needs a zstd codec: install the 'zstandard' package "
                       "(or 'numcodecs')") from None


def _parse_extensions(buf: bytes) -> dict[int, bytes]:
    """Extension records ``[u32 type][u32 length][payload]`` -> {type: payload} (best effort)."""
    out: dict[int, bytes] = {}
    i = 0
    while i + 8 <= len(buf):
        t, n = struct.unpack_from("<II", buf, i)
        if i + 8 + n > len(buf):
            break
        out.setdefault(t, bytes(buf[i + 8:i + 8 + n]))
        i += 8 + n
    return out


def _spz_sizes(n: int, sh_degree: int, version: int) -> list[int]:
    """Byte sizes of positions, alphas, colours, scales, rotations, SH."""
    dim = (sh_degree + 1) ** 2 - 1
    return [n * (6 if version == 1 else 9), n, n * 3, n * 3, n * (4 if version >= 3 else 3), n * dim * 3]


#: Most bytes of extensions accepted after the attribute streams of a gzipped spz.
SPZ_MAX_EXTENSION_BYTES = 1 << 20


def _gunzip_spz(path, data: bytes) -> bytes:
    """Inflate a gzipped spz, never past what its header declares (a decompression bomb is refused).

    The 16-byte header is inflated first; the point count, SH degree and version give the exact
    size of the attribute streams, and the rest is inflated in steps up to that size (plus
    :data:`SPZ_MAX_EXTENSION_BYTES` when the header flags extensions). A stream that still has
    output beyond that cap is refused before it is inflated.
    """
    d = zlib.decompressobj(16 + zlib.MAX_WBITS)  # gzip container
    try:
        raw = bytearray(d.decompress(data, _LEGACY_HEADER.size))
        tail = d.unconsumed_tail
        if len(raw) < _LEGACY_HEADER.size:
            return bytes(raw)
        magic, version, n, deg, _, flags, _ = _LEGACY_HEADER.unpack_from(raw)
        if magic != _SPZ_MAGIC or not 1 <= version <= 4 or deg > 4:
            return bytes(raw)  # the caller names the bad field
        cap = _LEGACY_HEADER.size + sum(_spz_sizes(n, deg, version)) + (
            SPZ_MAX_EXTENSION_BYTES if flags & _SPZ_FLAG_EXTENSIONS else 0)
        step = 1 << 24
        while not d.eof and len(raw) < cap:
            chunk = d.decompress(tail, min(step, cap - len(raw)))
            tail = d.unconsumed_tail
            raw += chunk
            if not chunk and not tail:
                break
        if not d.eof:
            extra = d.decompress(tail, 1) if tail else d.flush()
            if len(raw) + len(extra) > cap:
                raise input_error(path, None, f"the gzip stream inflates past the {cap} bytes its header "
                                              f"declares ({n} Gaussians, SH degree {deg}); a corrupt file or a "
                                              "decompression bomb, refused")
            raw += extra
            if not d.eof:
                raise input_error(path, None, "truncated gzip stream (no end of stream); expected a gzipped spz")
    except zlib.error as e:
        raise input_error(path, None, f"corrupt or truncated gzip stream ({e}); expected a gzipped spz") from None
    return bytes(raw)


def spz_header(path: str | os.PathLike) -> dict:
    """The header of an spz file (``version``, ``n``, ``sh_degree``, ...), without inflating its streams."""
    data = _read_bytes(path)
    if data[:2] == b"\x1f\x8b":
        try:
            raw = zlib.decompressobj(16 + zlib.MAX_WBITS).decompress(data[:4096], _LEGACY_HEADER.size)
        except zlib.error as e:
            raise input_error(path, None, f"corrupt gzip stream ({e}); expected a gzipped spz") from None
        if len(raw) < _LEGACY_HEADER.size:
            raise input_error(path, "header", "truncated; expected a 16-byte header")
        magic, version, n, deg, fbits, flags, _ = _LEGACY_HEADER.unpack_from(raw)
    elif len(data) >= _NGSP_HEADER.size:
        magic, version, n, deg, fbits, flags, _, _ = _NGSP_HEADER.unpack_from(data)
    else:
        raise input_error(path, None, "not an spz file (neither gzip nor an 'NGSP' header)")
    if magic != _SPZ_MAGIC:
        raise input_error(path, "magic", f"0x{magic:08x}, expected 0x{_SPZ_MAGIC:08x} ('NGSP'); not an spz file")
    return {"version": version, "n": n, "sh_degree": deg, "fractional_bits": fbits, "flags": flags}


def splat_count(path: str | os.PathLike) -> int:
    """Number of Gaussians a splat file declares (``.ply`` header, ``.splat`` size, ``.spz`` header).

    Reads only the header, so a scene can be checked before any work.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext == ".splat":
        if not p.is_file():
            raise input_error(path, None, "file not found")
        return p.stat().st_size // _SPLAT_DTYPE.itemsize
    if ext == ".spz":
        return int(spz_header(p)["n"])
    if ext == ".ply":
        if not p.is_file():
            raise input_error(path, None, "file not found")
        with open(p, "rb") as fh:
            head = fh.read(65536)
        if not head.startswith(b"ply"):
            raise input_error(path, None, "not a .ply file (no 'ply' magic)")
        m = re.search(rb"^element vertex (\d+)\s*$", head.split(b"end_header")[0], re.M)
        if m is None:
            raise input_error(path, "element vertex", "missing from the header")
        return int(m.group(1))
    raise input_error(path, None, f"unknown scene format {ext!r}; expected one of {sorted(_READERS)}")


def _spz_streams(path, data: bytes) -> tuple[dict, list[bytes], bytes]:
    """Split an spz file into (header fields, six attribute byte strings, extension bytes)."""
    if data[:2] == b"\x1f\x8b":
        raw = _gunzip_spz(path, data)
        if len(raw) < _LEGACY_HEADER.size:
            raise input_error(path, "header", f"truncated: {len(raw)} bytes after gunzip, expected a 16-byte header")
        magic, version, n, deg, fbits, flags, _ = _LEGACY_HEADER.unpack_from(raw)
        if magic != _SPZ_MAGIC:
            raise input_error(path, "magic", f"0x{magic:08x}, expected 0x{_SPZ_MAGIC:08x} ('NGSP'); not an spz file")
        if not 1 <= version <= 4:
            raise input_error(path, "version", f"{version}, expected 1..4")
        if deg > 4:
            raise input_error(path, "shDegree", f"{deg}, expected 0..4")
        sizes = _spz_sizes(n, deg, version)
        need = _LEGACY_HEADER.size + sum(sizes)
        if len(raw) < need:
            raise input_error(path, None, f"truncated: the header declares {n} Gaussians ({need} bytes "
                                          f"uncompressed), the stream holds {len(raw)}")
        streams, off = [], _LEGACY_HEADER.size
        for s in sizes:
            streams.append(raw[off:off + s])
            off += s
        ext = raw[off:] if flags & _SPZ_FLAG_EXTENSIONS else b""
    elif len(data) >= 4 and struct.unpack_from("<I", data)[0] == _SPZ_MAGIC:
        if len(data) < _NGSP_HEADER.size:
            raise input_error(path, "header", f"truncated: {len(data)} bytes, expected a 32-byte header")
        magic, version, n, deg, fbits, flags, nstreams, toc = _NGSP_HEADER.unpack_from(data)
        if version < 4:
            raise input_error(path, "version", f"{version} in an uncompressed container; versions 1-3 are gzipped")
        if version > 4:
            raise input_error(path, "version", f"{version}, expected 1..4 (newer than this reader)")
        if deg > 4:
            raise input_error(path, "shDegree", f"{deg}, expected 0..4")
        sizes = _spz_sizes(n, deg, version)
        expected = [s for s in sizes if s]
        if nstreams != len(expected):
            raise input_error(path, "numStreams", f"{nstreams}, expected {len(expected)} for {n} Gaussians "
                                                  f"of SH degree {deg}")
        if toc < _NGSP_HEADER.size or toc + 16 * nstreams > len(data):
            raise input_error(path, "tocByteOffset", f"{toc} is outside the file ({len(data)} bytes); truncated?")
        decompress, _ = _zstd_codec()
        off = toc + 16 * nstreams
        chunks = []
        for i, s in enumerate(expected):
            csize, usize = struct.unpack_from("<QQ", data, toc + 16 * i)
            if usize != s:
                raise input_error(path, f"stream {i}", f"uncompressed size {usize}, expected {s}")
            if off + csize > len(data):
                raise input_error(path, f"stream {i}", "extends past the end of the file (truncated)")
            try:
                chunk = decompress(data[off:off + csize], s)
            except Exception as e:  # the codecs raise their own error types
                raise input_error(path, f"stream {i}", f"zstd decompression failed ({e})") from None
            if len(chunk) != s:
                raise input_error(path, f"stream {i}", f"decompressed to {len(chunk)} bytes, expected {s}")
            chunks.append(chunk)
            off += csize
        it = iter(chunks)
        streams = [next(it) if s else b"" for s in sizes]
        ext = data[_NGSP_HEADER.size:toc] if flags & _SPZ_FLAG_EXTENSIONS else b""
    else:
        raise input_error(path, None, "not an spz file (neither gzip nor an 'NGSP' header)")
    return {"version": version, "n": n, "sh_degree": deg, "fractional_bits": fbits, "flags": flags}, streams, ext


def _unpack_smallest_three(r: np.ndarray) -> np.ndarray:
    """(N, 4) u8 -> (N, 4) xyzw float64 (spz v3 rotation encoding)."""
    comp = r[:, 0].astype(np.uint32) | (r[:, 1].astype(np.uint32) << 8) | (r[:, 2].astype(np.uint32) << 16) \
        | (r[:, 3].astype(np.uint32) << 24)
    largest = (comp >> 30).astype(np.int64)
    q = np.zeros((len(r), 4))
    for i in range(4):  # over the 4 components, vectorised over Gaussians
        j = np.clip(i - (i > largest), 0, 2)  # rank among the three stored ones, first in the top bits
        val = (comp >> (20 - 10 * j).astype(np.uint32)) & 0x3FF
        mag = _SQRT1_2 * (val & 0x1FF) / 511.0
        q[:, i] = np.where(i == largest, 0.0, np.where(val >> 9, -mag, mag))
    rows = np.arange(len(r))
    q[rows, largest] = np.sqrt(np.maximum(0.0, 1.0 - (q * q).sum(axis=1)))
    return q


def _pack_smallest_three(q: np.ndarray) -> np.ndarray:
    """(N, 4) unit xyzw -> (N, 4) u8 (spz v3 rotation encoding)."""
    largest = np.argmax(np.abs(q), axis=1)
    rows = np.arange(len(q))
    negate = q[rows, largest] < 0
    comp = largest.astype(np.uint32)
    for i in range(4):
        neg = ((q[:, i] < 0) ^ negate).astype(np.uint32)
        mag = np.minimum(np.floor(511.0 * np.abs(q[:, i]) / _SQRT1_2 + 0.5), 511).astype(np.uint32)
        shifted = (comp << 10) | (neg << 9) | mag
        comp = np.where(largest == i, comp, shifted).astype(np.uint32)
    return np.stack([(comp >> s) & 0xFF for s in (0, 8, 16, 24)], axis=1).astype(np.uint8)


def read_spz(path: str | os.PathLike, *, coordinate: str | None = "RDF") -> GaussianScene:
    """Read a Niantic ``.spz`` (versions 1-4; 4 needs a zstd codec).

    Parameters
    ----------
    path : path-like
    coordinate : str or None
        Axis convention to return the Gaussians in; the file is taken to be RUB (the spz
        specification) unless it records another. Default ``"RDF"``, the 3DGS ``.ply``
        frame; ``None`` returns the stored values without conversion. See the module notes.

    Returns
    -------
    GaussianScene
        Decoded as the format specifies: positions ``int24 / 2^fractionalBits``, opacities
        ``a / 255`` exactly (0 and 1 included), DC ``(c / 255 - 0.5) / 0.15``, scales
        ``exp(s / 16 - 10)``, SH ``(b - 128) / 128``. SH degree 4 is cut to 3 (warning).
        ``antialiased`` is the header's antialiased flag (renderers then use gsplat's
        ``rasterize_mode="antialiased"``).
    """
    target = _resolve_coordinate(coordinate)
    data = _read_bytes(path)
    hdr, (pos_b, alpha_b, color_b, scale_b, rot_b, sh_b), ext = _spz_streams(path, data)
    n, deg, version = hdr["n"], hdr["sh_degree"], hdr["version"]
    if version == 1:
        means = np.frombuffer(pos_b, dtype="<f2").reshape(n, 3).astype(np.float64)
    else:
        p = np.frombuffer(pos_b, dtype=np.uint8).reshape(n * 3, 3).astype(np.int32)
        fixed = p[:, 0] | (p[:, 1] << 8) | (p[:, 2] << 16)
        fixed = np.where(fixed & 0x800000, fixed - (1 << 24), fixed)
        means = (fixed.astype(np.float64) / float(1 << hdr["fractional_bits"])).reshape(n, 3)
    _check_finite(path, "positions", means)
    opac = np.frombuffer(alpha_b, dtype=np.uint8) / 255.0  # the format's decoding, exactly
    dc = (np.frombuffer(color_b, dtype=np.uint8).reshape(n, 3) / 255.0 - 0.5) / _SPZ_COLOR_SCALE
    scales = np.exp(np.frombuffer(scale_b, dtype=np.uint8).reshape(n, 3) / 16.0 - 10.0)
    if version >= 3:
        q_xyzw = _unpack_smallest_three(np.frombuffer(rot_b, dtype=np.uint8).reshape(n, 4))
    else:
        xyz = np.frombuffer(rot_b, dtype=np.uint8).reshape(n, 3) / 127.5 - 1.0
        q_xyzw = np.concatenate([xyz, np.sqrt(np.maximum(0.0, 1.0 - (xyz * xyz).sum(1)))[:, None]], axis=1)
    dim = (deg + 1) ** 2 - 1
    rest = (np.frombuffer(sh_b, dtype=np.uint8).reshape(n, dim, 3).astype(np.float32) - 128.0) / np.float32(128.0)
    if deg > 3:
        warnings.warn(f"{path}: spz SH degree {deg}; band 4 dropped (GaussianScene holds degree <= 3)",
                      stacklevel=2)
        rest = rest[:, :15]
    sh = np.concatenate([dc[:, None, :].astype(np.float32), rest], axis=1)
    quats = _unit_quats(path, "rotations", xyzw_to_wxyz(q_xyzw))
    if target is not None:
        stored = "RUB"
        payload = _parse_extensions(ext).get(_SPZ_EXT_COORDINATE_SYSTEM)
        if payload is not None and len(payload) >= 4:
            stored = SPZ_COORDINATE_SYSTEMS.get(struct.unpack_from("<I", payload)[0], "RUB")
        means, quats, sh = _convert_axes(means, quats, sh, spz_axes_matrix(stored, target))
    scene = _scene(means, quats, _linear_scales(path, "scales", scales, MAX_SCALE_M), opac, sh)
    return replace(scene, antialiased=bool(hdr["flags"] & _SPZ_FLAG_ANTIALIASED))


def write_spz(
    path: str | os.PathLike,
    scene: GaussianScene,
    version: int = 3,
    *,
    coordinate: str | None = "RDF",
    fractional_bits: int = 12,
    sh1_bits: int = 5,
    sh_rest_bits: int = 4,
    antialiased: bool | None = None,
) -> None:
    """Write a Niantic ``.spz`` with the reference quantisation.

    Parameters
    ----------
    path : path-like
    scene : GaussianScene
    version : int
        2 or 3 (gzip container; 3 is the reference default) or 4 (zstd streams, needs a
        zstd codec: ``zstandard`` or ``numcodecs``).
    coordinate : str or None
        The axis convention ``scene`` is in; it is converted to RUB for storage. ``None``
        stores the values unconverted.
    fractional_bits : int
        Fixed-point fraction bits of positions (reference: 12, ~0.24 mm; range +-2048 m).
    sh1_bits, sh_rest_bits : int, 1..8
        Precision kept for SH band 1 and bands 2-3 (reference defaults 5 and 4).
    antialiased : bool or None
        Set the header's antialiased (mip-splatting) flag; ``None``: the scene's own
        ``antialiased``.
    """
    if version not in (2, 3, 4):
        raise input_error(path, "version", f"{version}, expected 2, 3 or 4")
    if not (1 <= sh1_bits <= 8 and 1 <= sh_rest_bits <= 8):
        raise input_error(path, "sh_bits", f"sh1_bits={sh1_bits}, sh_rest_bits={sh_rest_bits}; expected 1..8")
    if not 0 <= fractional_bits <= 23:
        raise input_error(path, "fractional_bits", f"{fractional_bits}, expected 0..23")
    _check_scene_for_write(path, scene)
    src = _resolve_coordinate(coordinate)
    means, quats, sh = scene.means, scene.quats_wxyz, scene.sh
    if src is not None:
        means, quats, sh = _convert_axes(means, quats, sh, spz_axes_matrix(src, "RUB"))
    n, deg = scene.n, scene.sh_degree
    fixed = _round_half_away(np.asarray(means, dtype=np.float64) * float(1 << fractional_bits))
    lim = 1 << 23
    if n and (fixed.min() < -lim or fixed.max() > lim - 1):
        raise input_error(path, "means", f"positions beyond +-{lim / (1 << fractional_bits):g} m do not fit "
                                         f"24-bit fixed point with {fractional_bits} fraction bits")
    f32 = fixed.astype(np.int64).reshape(-1) & 0xFFFFFF
    pos_b = np.stack([(f32 >> s) & 0xFF for s in (0, 8, 16)], axis=1).astype(np.uint8).tobytes()
    alpha_b = _to_u8(np.asarray(scene.opacities, dtype=np.float64) * 255.0).tobytes()
    color_b = _to_u8(np.asarray(sh[:, 0, :], dtype=np.float64) * (_SPZ_COLOR_SCALE * 255.0) + 127.5).tobytes()
    scale_b = _to_u8((np.log(scene.scales.astype(np.float64)) + 10.0) * 16.0).tobytes()
    q = wxyz_to_xyzw(np.asarray(quats, dtype=np.float64))
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    if version >= 3:
        rot_b = _pack_smallest_three(q).tobytes()
    else:
        q = q * np.where(q[:, 3:4] < 0, -1.0, 1.0)
        rot_b = _to_u8(q[:, :3] * 127.5 + 127.5).tobytes()
    # (N, dim, 3): coefficient-major, channel fastest. float32 is exact here: x * 128 is a
    # power-of-two scaling and every later value is a small integer.
    qsh = _round_half_away(np.asarray(sh[:, 1:, :], dtype=np.float32) * np.float32(128.0))
    qsh += np.float32(128.0)
    bucket = np.ones(qsh.shape[1], dtype=np.float32)
    bucket[:3] = 1 << (8 - sh1_bits)
    bucket[3:] = 1 << (8 - sh_rest_bits)
    bucket = bucket[None, :, None]
    qsh = np.floor((qsh + np.floor(bucket / 2)) / bucket) * bucket
    sh_b = np.clip(qsh, 0, 255).astype(np.uint8).tobytes()
    streams = [pos_b, alpha_b, color_b, scale_b, rot_b, sh_b]
    if antialiased is None:
        antialiased = bool(getattr(scene, "antialiased", False))
    flags = _SPZ_FLAG_ANTIALIASED if antialiased else 0
    if version < 4:
        raw = _LEGACY_HEADER.pack(_SPZ_MAGIC, version, n, deg, fractional_bits, flags, 0) + b"".join(streams)
        payload = gzip.compress(raw, compresslevel=6, mtime=0)
    else:
        _, compress = _zstd_codec()
        chunks = [(compress(s), len(s)) for s in streams if s]
        toc = b"".join(struct.pack("<QQ", len(c), u) for c, u in chunks)
        head = _NGSP_HEADER.pack(_SPZ_MAGIC, version, n, deg, fractional_bits, flags, len(chunks), _NGSP_HEADER.size)
        payload = head + toc + b"".join(c for c, _ in chunks)
    _atomic_write(path, lambda f: f.write(payload))


# --------------------------------------------------------------------------------------
# dispatch
# --------------------------------------------------------------------------------------

_READERS = {".ply": read_ply, ".splat": read_splat, ".spz": read_spz}
_WRITERS = {".ply": write_ply, ".splat": write_splat, ".spz": write_spz}


def read_scene(path: str | os.PathLike, **kwargs) -> GaussianScene:
    """Read a 3DGS scene by extension (``.ply``, ``.splat``, ``.spz``); kwargs go to the reader."""
    ext = Path(path).suffix.lower()
    if ext not in _READERS:
        raise input_error(path, None, f"unknown scene format {ext!r}; expected one of {sorted(_READERS)}")
    return _READERS[ext](path, **kwargs)


def write_scene(path: str | os.PathLike, scene: GaussianScene, **kwargs) -> None:
    """Write a 3DGS scene by extension (``.ply``, ``.splat``, ``.spz``); kwargs go to the writer."""
    ext = Path(path).suffix.lower()
    if ext not in _WRITERS:
        raise input_error(path, None, f"unknown scene format {ext!r}; expected one of {sorted(_WRITERS)}")
    _WRITERS[ext](path, scene, **kwargs)
