"""3DGS scene files: INRIA .ply, antimatter15 .splat, Niantic .spz.

Uses plant.splat (../shared/data, or the copy in src/fte/examples/assets): "Houseplant" by Marcel Padilla, from marcelpadilla/splats
(data/plant/plant.splat), licensed CC-BY-4.0.

The spz byte layouts built here follow the format description (nianticlabs/spz README and
load-spz.cc) and are written out plainly, independently of fte's packer.
"""

from __future__ import annotations

import gzip
import os
import struct
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import SH_C0, GaussianScene
from fte.io.splat import (
    read_ply,
    read_scene,
    read_splat,
    read_spz,
    spz_axes_matrix,
    write_ply,
    write_scene,
    write_splat,
    write_spz,
)
from fte.sh import eval_sh

# The shared data copy, else the copy shipped with the package (same bytes; CI may lack ../shared).
_SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "plant.splat"
_PACKAGED = Path(__file__).resolve().parents[1] / "src" / "fte" / "examples" / "assets" / "plant.splat"
PLANT = _SHARED if _SHARED.exists() else _PACKAGED
needs_plant = pytest.mark.skipif(not PLANT.exists(), reason="shared plant.splat not available")


def _have_zstd() -> bool:
    for mod in ("zstandard", "numcodecs"):
        try:
            __import__(mod)
            return True
        except ImportError:
            pass
    return False


def _random_scene(rng, n=50, degree=3, sh_range=0.9) -> GaussianScene:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    sh = rng.uniform(-sh_range, sh_range, size=(n, (degree + 1) ** 2, 3))
    sh[:, 0] = rng.uniform(-2.0, 2.0, size=(n, 3))
    return GaussianScene(
        means=rng.uniform(-3, 3, size=(n, 3)).astype(np.float32),
        quats_wxyz=q.astype(np.float32),
        scales=np.exp(rng.uniform(-8, 1, size=(n, 3))).astype(np.float32),
        opacities=rng.uniform(0.02, 0.98, size=n).astype(np.float32),
        sh=sh.astype(np.float32),
    )


def _angle(q1, q2):
    d = np.abs(np.sum(np.asarray(q1, float) * np.asarray(q2, float), axis=1))
    return 2 * np.arccos(np.clip(d, 0, 1))


# ----------------------------------------------------------------------------------------
# the real capture
# ----------------------------------------------------------------------------------------


@needs_plant
def test_plant_splat_loads_plausibly():
    s = read_splat(PLANT)
    assert s.n == 113_648 and s.sh_degree == 0
    for a in (s.means, s.quats_wxyz, s.scales, s.opacities, s.sh):
        assert np.all(np.isfinite(a)) and a.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(s.quats_wxyz, axis=1), 1.0, atol=1e-6)
    assert s.colors.min() >= 0.0 and s.colors.max() <= 1.0
    # DC decodes back to the stored bytes: 0.5 + SH_C0 * dc = rgb / 255.
    raw = np.fromfile(PLANT, dtype=np.uint8).reshape(-1, 32)
    np.testing.assert_allclose(0.5 + SH_C0 * s.sh[:, 0].astype(float), raw[:, 24:27] / 255.0, atol=1e-6)
    np.testing.assert_allclose(s.opacities, raw[:, 27] / 255.0, atol=1e-7)
    assert np.all(s.scales > 0) and np.median(s.scales) < 0.01
    ext = np.quantile(s.means, 0.99, axis=0) - np.quantile(s.means, 0.01, axis=0)
    assert 0.7 < ext[1] < 1.1  # about 1.0 tall along y (its up axis is -y)
    assert np.all(ext[[0, 2]] < ext[1])


@needs_plant
def test_plant_ply_round_trip_is_exact(tmp_path):
    s = read_splat(PLANT)
    write_ply(tmp_path / "plant.ply", s)
    t = read_ply(tmp_path / "plant.ply")
    np.testing.assert_array_equal(t.means, s.means)
    np.testing.assert_array_equal(t.sh, s.sh)
    np.testing.assert_array_equal(t.quats_wxyz, s.quats_wxyz)
    np.testing.assert_allclose(t.scales, s.scales, rtol=1e-6)
    np.testing.assert_allclose(t.opacities, s.opacities, atol=2e-7)


# ----------------------------------------------------------------------------------------
# .ply
# ----------------------------------------------------------------------------------------


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("normals", [True, False])
def test_ply_round_trip(tmp_path, degree, normals):
    rng = np.random.default_rng(degree + 10 * normals)
    s = _random_scene(rng, degree=degree)
    p = tmp_path / "s.ply"
    write_ply(p, s, normals=normals)
    header = p.read_bytes().split(b"end_header\n")[0].decode()
    assert ("property float nx" in header) == normals
    assert header.count("f_rest_") == 3 * ((degree + 1) ** 2 - 1)
    t = read_ply(p)
    assert t.sh_degree == degree
    np.testing.assert_array_equal(t.means, s.means)
    np.testing.assert_array_equal(t.sh, s.sh)
    np.testing.assert_array_equal(t.quats_wxyz, s.quats_wxyz)
    np.testing.assert_allclose(t.scales, s.scales, rtol=1e-6)
    np.testing.assert_allclose(t.opacities, s.opacities, atol=1e-6)
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".tmp")]


def _plain_ply(path, columns: dict[str, np.ndarray], types: dict[str, str] | None = None,
               fmt="binary_little_endian", extra_header="", trailer=b"", count=None):
    """An independent PLY writer: header text + a numpy structured array, in dict order."""
    types = types or {}
    n = len(next(iter(columns.values())))
    endian = "<" if fmt == "binary_little_endian" else ">"
    np_of = {"float": "f4", "double": "f8", "uchar": "u1", "int": "i4"}
    dt = np.dtype([(k, endian + np_of[types.get(k, "float")]) for k in columns])
    arr = np.zeros(n, dtype=dt)
    for k, v in columns.items():
        arr[k] = v
    head = f"ply\nformat {fmt} 1.0\ncomment made by the test\n{extra_header}element vertex {count or n}\n"
    head += "".join(f"property {types.get(k, 'float')} {k}\n" for k in columns)
    head += "element face 0\nproperty list uchar int vertex_indices\nend_header\n"
    Path(path).write_bytes(head.encode() + arr.tobytes() + trailer)


def _inria_columns(rng, n, degree, normals=False):
    m = (degree + 1) ** 2 - 1
    cols = {"x": rng.normal(size=n), "y": rng.normal(size=n), "z": rng.normal(size=n)}
    if normals:
        cols.update(nx=np.zeros(n), ny=np.zeros(n), nz=np.zeros(n))
    for i in range(3):
        cols[f"f_dc_{i}"] = rng.normal(size=n)
    for c in range(3):
        for j in range(m):
            cols[f"f_rest_{c * m + j}"] = 100.0 * c + j + 0.25 * np.arange(n)
    cols["opacity"] = rng.normal(size=n)
    for i in range(3):
        cols[f"scale_{i}"] = rng.uniform(-6, 0, size=n)
    for i in range(4):
        cols[f"rot_{i}"] = rng.normal(size=n) * 3.0
    return cols


def test_ply_from_independent_writer_any_order_and_types(tmp_path):
    rng = np.random.default_rng(1)
    n, degree = 7, 2
    cols = _inria_columns(rng, n, degree, normals=True)
    keys = list(cols)
    rng.shuffle(keys)  # non-default property order
    cols = {k: cols[k] for k in keys}
    p = tmp_path / "indep.ply"
    _plain_ply(p, cols, types={"x": "double", "opacity": "double", "rot_2": "double"})
    s = read_ply(p)
    assert s.n == n and s.sh_degree == degree
    np.testing.assert_allclose(s.means, np.c_[cols["x"], cols["y"], cols["z"]], rtol=1e-6)
    np.testing.assert_allclose(s.opacities, 1 / (1 + np.exp(-cols["opacity"])), rtol=1e-6)
    np.testing.assert_allclose(s.scales, np.exp(np.c_[cols["scale_0"], cols["scale_1"], cols["scale_2"]]),
                               rtol=1e-6)
    q = np.c_[cols["rot_0"], cols["rot_1"], cols["rot_2"], cols["rot_3"]]
    np.testing.assert_allclose(s.quats_wxyz, q / np.linalg.norm(q, axis=1, keepdims=True), atol=1e-6)
    np.testing.assert_allclose(s.sh[:, 0], np.c_[cols["f_dc_0"], cols["f_dc_1"], cols["f_dc_2"]], rtol=1e-6)
    # channel-major f_rest: f_rest_{c*M + j} is coefficient j+1 of channel c
    m = (degree + 1) ** 2 - 1
    for c in range(3):
        for j in range(m):
            np.testing.assert_allclose(s.sh[:, 1 + j, c], 100.0 * c + j + 0.25 * np.arange(n), rtol=1e-6)


def test_ply_element_before_vertex_and_big_endian(tmp_path):
    rng = np.random.default_rng(2)
    n = 5
    cols = _inria_columns(rng, n, 1)
    # a leading fixed-size element that must be skipped
    p = tmp_path / "lead.ply"
    head = "ply\nformat binary_little_endian 1.0\nelement extra 3\nproperty int a\nproperty uchar b\n"
    dt = np.dtype([(k, "<f4") for k in cols])
    arr = np.zeros(n, dt)
    for k, v in cols.items():
        arr[k] = v
    head += f"element vertex {n}\n" + "".join(f"property float {k}\n" for k in cols) + "end_header\n"
    p.write_bytes(head.encode() + b"\x01" * (3 * 5) + arr.tobytes())
    s = read_ply(p)
    np.testing.assert_allclose(s.means[:, 0], cols["x"], rtol=1e-6)
    pb = tmp_path / "be.ply"
    _plain_ply(pb, cols, fmt="binary_big_endian")
    t = read_ply(pb)
    np.testing.assert_array_equal(t.means, s.means)
    np.testing.assert_array_equal(t.sh, s.sh)


def _good_cols(n=4, degree=1):
    return _inria_columns(np.random.default_rng(3), n, degree)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda c: c.pop("scale_1"), "scale_1"),
        (lambda c: c.pop("f_dc_2"), "f_dc_2"),
        (lambda c: c.pop("rot_3"), "rot_3"),
        (lambda c: c.pop("x"), "property x"),
        (lambda c: c["y"].__setitem__(2, np.nan), "NaN/inf"),
        (lambda c: c["opacity"].__setitem__(1, np.inf), "opacity"),
        (lambda c: c["f_rest_4"].__setitem__(0, np.nan), "f_rest"),
        (lambda c: c["scale_0"].__setitem__(0, np.nan), "scale_0..2"),
        (lambda c: c["scale_2"].__setitem__(3, 10.0), "absurd"),  # exp(10) m
        (lambda c: c["scale_2"].__setitem__(3, -200.0), "scale"),  # underflows to 0
        (lambda c: [c[f"rot_{i}"].__setitem__(1, 0.0) for i in range(4)], "zero quaternion"),
        (lambda c: c.pop("f_rest_8"), r"f_rest.*expected 3\*\(\(d\+1\)\^2-1\)"),  # 8 of them
        (lambda c: c.pop("f_rest_3"), "f_rest_3"),  # a gap
    ],
)
def test_ply_errors(tmp_path, mutate, match):
    cols = _good_cols()
    mutate(cols)
    p = tmp_path / "bad.ply"
    _plain_ply(p, cols)
    with pytest.raises(FteError, match=match) as e:
        read_ply(p)
    assert str(p) in str(e.value)


def test_ply_wrong_f_rest_count(tmp_path):
    cols = _good_cols(degree=0)
    for i in range(10):
        cols[f"f_rest_{i}"] = np.zeros(4)
    p = tmp_path / "ten.ply"
    _plain_ply(p, cols)
    with pytest.raises(FteError, match="10 f_rest"):
        read_ply(p)


def test_ply_not_ply_ascii_truncated(tmp_path):
    p = tmp_path / "junk.ply"
    p.write_bytes(b"hello world\n")
    with pytest.raises(FteError, match="not a PLY"):
        read_ply(p)
    p.write_bytes(b"")
    with pytest.raises(FteError, match="not a PLY"):
        read_ply(p)
    p.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1.0\n")
    with pytest.raises(FteError, match="ASCII"):
        read_ply(p)
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n")
    with pytest.raises(FteError, match="end_header"):
        read_ply(p)
    cols = _good_cols()
    _plain_ply(p, cols, count=5)  # header says 5, data holds 4
    with pytest.raises(FteError, match="truncated"):
        read_ply(p)
    full = tmp_path / "full.ply"
    _plain_ply(full, cols)
    p.write_bytes(full.read_bytes()[:-3])
    with pytest.raises(FteError, match="truncated"):
        read_ply(p)
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement face 1\nproperty float x\nend_header\n")
    with pytest.raises(FteError, match="vertex"):
        read_ply(p)
    with pytest.raises(FteError, match="not found"):
        read_ply(tmp_path / "nope.ply")


def test_write_failure_leaves_nothing(tmp_path):
    rng = np.random.default_rng(4)
    s = _random_scene(rng, degree=0)
    bad = GaussianScene(means=s.means, quats_wxyz=s.quats_wxyz, scales=-s.scales, opacities=s.opacities, sh=s.sh)
    for name in ("x.ply", "x.splat", "x.spz"):
        with pytest.raises(FteError, match="scale"):
            write_scene(tmp_path / name, bad)
    assert os.listdir(tmp_path) == []


def test_written_files_honour_the_umask(tmp_path):
    s = _random_scene(np.random.default_rng(5), n=3, degree=0)
    old = os.umask(0o027)
    try:
        for name in ("u.ply", "u.splat", "u.spz"):
            write_scene(tmp_path / name, s)
    finally:
        os.umask(old)
    # What a plain open() would give under that umask, and no temporary left behind.
    assert {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()} == {
        "u.ply": 0o640, "u.splat": 0o640, "u.spz": 0o640}


# ----------------------------------------------------------------------------------------
# .splat
# ----------------------------------------------------------------------------------------


def test_splat_round_trip_within_quantisation(tmp_path):
    rng = np.random.default_rng(5)
    s = _random_scene(rng, n=400, degree=2)
    p = tmp_path / "s.splat"
    write_splat(p, s)
    assert p.stat().st_size == 32 * s.n
    t = read_splat(p)
    assert t.sh_degree == 0
    np.testing.assert_array_equal(t.means, s.means)
    np.testing.assert_array_equal(t.scales, s.scales)
    np.testing.assert_allclose(t.colors, s.colors, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(t.opacities, s.opacities, atol=0.5 / 255 + 1e-6)
    assert _angle(t.quats_wxyz, s.quats_wxyz).max() < 0.02


def test_splat_bytes_built_by_hand(tmp_path):
    rec = struct.pack("<3f3f4B4B", 1.0, -2.0, 0.5, 0.01, 0.02, 0.03, 255, 0, 128, 64, 128 + 64, 128, 128 + 64, 128)
    p = tmp_path / "one.splat"
    p.write_bytes(rec)
    s = read_splat(p)
    np.testing.assert_allclose(s.means, [[1.0, -2.0, 0.5]])
    np.testing.assert_allclose(s.scales, [[0.01, 0.02, 0.03]], rtol=1e-7)
    np.testing.assert_allclose(s.colors, [[1.0, 0.0, 128 / 255]], atol=1e-6)
    np.testing.assert_allclose(s.opacities, [64 / 255], atol=1e-7)
    np.testing.assert_allclose(s.quats_wxyz, [[np.sqrt(0.5), 0, np.sqrt(0.5), 0]], atol=1e-6)


def test_splat_errors(tmp_path):
    p = tmp_path / "bad.splat"
    good = struct.pack("<3f3f4B4B", 0, 0, 0, 0.1, 0.1, 0.1, 1, 2, 3, 4, 255, 128, 128, 128)
    p.write_bytes(good * 3 + good[:10])
    with pytest.raises(FteError, match="multiple of 32"):
        read_splat(p)
    p.write_bytes(b"")
    with pytest.raises(FteError, match="empty"):
        read_splat(p)
    p.write_bytes(struct.pack("<3f3f4B4B", 0, float("nan"), 0, 0.1, 0.1, 0.1, 1, 2, 3, 4, 255, 128, 128, 128))
    with pytest.raises(FteError, match="position"):
        read_splat(p)
    p.write_bytes(struct.pack("<3f3f4B4B", 0, 0, 0, 0.1, -0.1, 0.1, 1, 2, 3, 4, 255, 128, 128, 128))
    with pytest.raises(FteError, match="non-positive"):
        read_splat(p)
    p.write_bytes(struct.pack("<3f3f4B4B", 0, 0, 0, 0.1, 5e3, 0.1, 1, 2, 3, 4, 255, 128, 128, 128))
    with pytest.raises(FteError, match="absurd"):
        read_splat(p)
    p.write_bytes(struct.pack("<3f3f4B4B", 0, 0, 0, 0.1, 0.1, 0.1, 1, 2, 3, 4, 128, 128, 128, 128))
    with pytest.raises(FteError, match="zero quaternion"):
        read_splat(p)


# ----------------------------------------------------------------------------------------
# .spz: bytes built by hand from the format description
# ----------------------------------------------------------------------------------------


def _spec_smallest_three(q_xyzw):
    """Spec: 2-bit index of the largest |component| on top, then for each other component in
    index order a sign bit and 9-bit magnitude of |q_i| / sqrt(1/2); sign relative to the
    largest component (which is made positive)."""
    out = []
    for q in q_xyzw:
        il = int(np.argmax(np.abs(q)))
        sign = -1.0 if q[il] < 0 else 1.0
        word = il
        for i in range(4):
            if i == il:
                continue
            v = q[i] * sign
            mag = int(np.floor(511 * abs(v) / np.sqrt(0.5) + 0.5))
            word = (word << 10) | ((1 if v < 0 else 0) << 9) | min(mag, 511)
        out.append(struct.pack("<I", word))
    return b"".join(out)


def _spec_decode_smallest_three(b):
    out = []
    for (word,) in struct.iter_unpack("<I", b):
        il = word >> 30
        others = [i for i in range(4) if i != il]
        q = [0.0] * 4
        for rank, i in enumerate(others):
            field = (word >> (10 * (2 - rank))) & 0x3FF
            mag = (field & 0x1FF) / 511 * np.sqrt(0.5)
            q[i] = -mag if field >> 9 else mag
        q[il] = np.sqrt(max(0.0, 1 - sum(x * x for x in q)))
        out.append(q)
    return np.array(out)


def _spec_spz_payload(version, n, deg, fbits, pos_int, alpha_u8, color_u8, scale_u8, rot_bytes, sh_u8, flags=0):
    head = struct.pack("<IIIBBBB", 0x5053474E, version, n, deg, fbits, flags, 0)
    pos = b"".join(struct.pack("<i", int(v))[:3] for v in pos_int.reshape(-1))
    return head + pos + alpha_u8.tobytes() + color_u8.tobytes() + scale_u8.tobytes() + rot_bytes + sh_u8.tobytes()


def _spec_case(rng, n, deg):
    pos_int = rng.integers(-(1 << 23), 1 << 23, size=(n, 3))
    alpha = rng.integers(0, 256, size=n, dtype=np.uint8)
    alpha[:3] = (0, 255, 1)  # the ends of the range decode exactly too
    color = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    scale = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    sh = rng.integers(0, 256, size=(n, (deg + 1) ** 2 - 1, 3), dtype=np.uint8)
    return pos_int, alpha, color, scale, sh


@pytest.mark.parametrize("version", [2, 3])
@pytest.mark.parametrize("deg", [0, 1, 3])
def test_spz_reader_against_spec_bytes(tmp_path, version, deg):
    rng = np.random.default_rng(version * 10 + deg)
    n, fbits = 30, 10
    pos_int, alpha, color, scale, sh = _spec_case(rng, n, deg)
    q = Rotation.random(n, random_state=deg).as_quat()  # xyzw
    if version == 3:
        rot = _spec_smallest_three(q)
        q_expected = _spec_decode_smallest_three(rot)
    else:
        qq = q * np.where(q[:, 3:] < 0, -1, 1)
        rb = np.clip(np.floor(qq[:, :3] * 127.5 + 127.5 + 0.5), 0, 255).astype(np.uint8)
        rot = rb.tobytes()
        xyz = rb / 127.5 - 1
        q_expected = np.c_[xyz, np.sqrt(np.maximum(0, 1 - (xyz ** 2).sum(1)))]
    raw = _spec_spz_payload(version, n, deg, fbits, pos_int, alpha, color, scale, rot, sh)
    p = tmp_path / "spec.spz"
    p.write_bytes(gzip.compress(raw))
    s = read_spz(p, coordinate=None)
    assert s.n == n and s.sh_degree == deg
    np.testing.assert_allclose(s.means, pos_int / 2.0 ** fbits, rtol=1e-7)
    # the spec's decoding a / 255, exactly (no clipping to [1/255, 254/255])
    np.testing.assert_array_equal(s.opacities, (alpha / 255.0).astype(np.float32))
    assert not s.antialiased
    np.testing.assert_allclose(s.sh[:, 0], (color / 255.0 - 0.5) / 0.15, atol=1e-6)
    np.testing.assert_allclose(s.scales, np.exp(scale / 16.0 - 10.0), rtol=1e-6)
    np.testing.assert_allclose(s.sh[:, 1:], (sh.astype(float) - 128) / 128, atol=1e-7)
    qe = q_expected / np.linalg.norm(q_expected, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(s.quats_wxyz[:, [1, 2, 3, 0]] * qe, axis=1)), 1.0, atol=1e-6)
    if version == 3:
        assert _angle(s.quats_wxyz[:, [1, 2, 3, 0]], q).max() < 0.005

    # RUB (stored) -> RDF: the reference's within-family flip with x = 1, y = z = -1.
    t = read_spz(p)  # default coordinate="RDF"
    x, y, z = 1.0, -1.0, -1.0
    np.testing.assert_allclose(t.means, s.means * [x, y, z], atol=1e-7)
    f = np.diag([x, y, z])
    np.testing.assert_allclose(t.covariances(), f @ s.covariances() @ f, rtol=1e-5, atol=1e-12)
    # the reference flips the quaternion's x, y, z by (yz, xz, xy) and keeps w (up to sign)
    sign = np.where(t.quats_wxyz[:, :1] * s.quats_wxyz[:, :1] < 0, -1.0, 1.0)
    np.testing.assert_allclose(t.quats_wxyz * sign, s.quats_wxyz * [1, y * z, x * z, x * y], atol=1e-6)
    flip_sh = np.array([1, y, z, x, x * y, y * z, 1, x * z, 1, y, x * y * z, y, z, x, z, x])[: (deg + 1) ** 2]
    np.testing.assert_allclose(t.sh, s.sh * flip_sh[None, :, None], atol=1e-6)


def test_spz_version1_float16_positions(tmp_path):
    n = 3
    pos = np.array([[0.5, -1.25, 2.0], [0.0, 3.5, -0.125], [1.0, 1.0, 1.0]], dtype="<f2")
    head = struct.pack("<IIIBBBB", 0x5053474E, 1, n, 0, 0, 0, 0)
    rot = np.full((n, 3), 128, np.uint8)  # xyz ~ 0 -> identity
    raw = head + pos.tobytes() + bytes([200] * n) + bytes([128] * 3 * n) + bytes([100] * 3 * n) + rot.tobytes()
    p = tmp_path / "v1.spz"
    p.write_bytes(gzip.compress(raw))
    s = read_spz(p, coordinate=None)
    np.testing.assert_array_equal(s.means, pos.astype(np.float32))
    np.testing.assert_allclose(s.quats_wxyz[:, 0], 1.0, atol=1e-4)


def test_spz_degree4_drops_band4(tmp_path):
    rng = np.random.default_rng(11)
    n = 4
    pos_int, alpha, color, scale, sh = _spec_case(rng, n, 4)
    rot = _spec_smallest_three(Rotation.random(n, random_state=1).as_quat())
    p = tmp_path / "d4.spz"
    p.write_bytes(gzip.compress(_spec_spz_payload(3, n, 4, 12, pos_int, alpha, color, scale, rot, sh)))
    with pytest.warns(UserWarning, match="band 4"):
        s = read_spz(p, coordinate=None)
    assert s.sh_degree == 3
    np.testing.assert_allclose(s.sh[:, 1:], (sh[:, :15].astype(float) - 128) / 128, atol=1e-7)


@pytest.mark.skipif(not _have_zstd(), reason="no zstd codec")
def test_spz_v4_container_built_by_hand_with_coordinate_extension(tmp_path):
    from numcodecs import Zstd  # either codec writes standard zstd frames

    rng = np.random.default_rng(12)
    n, deg = 6, 1
    pos_int, alpha, color, scale, sh = _spec_case(rng, n, deg)
    rot = _spec_smallest_three(Rotation.random(n, random_state=2).as_quat())
    pos = b"".join(struct.pack("<i", int(v))[:3] for v in pos_int.reshape(-1))
    streams = [pos, alpha.tobytes(), color.tobytes(), scale.tobytes(), rot, sh.tobytes()]
    comp = [Zstd(level=3).encode(s) for s in streams]
    ext = struct.pack("<III", 0xADBE0003, 4, 6)  # stored in RDF (the reference enum: 6)
    toc_off = 32 + len(ext)
    head = struct.pack("<IIIBBBBI", 0x5053474E, 4, n, deg, 12, 0x2, len(comp), toc_off) + bytes(12)
    toc = b"".join(struct.pack("<QQ", len(c), len(s)) for c, s in zip(comp, streams))
    p = tmp_path / "v4.spz"
    p.write_bytes(head + ext + toc + b"".join(comp))
    raw = read_spz(p, coordinate=None)
    np.testing.assert_allclose(raw.means, pos_int / 4096.0, rtol=1e-7)
    np.testing.assert_allclose(raw.sh[:, 1:], (sh.astype(float) - 128) / 128, atol=1e-7)
    rdf = read_spz(p, coordinate="RDF")  # already RDF per the extension: no change
    np.testing.assert_allclose(rdf.means, raw.means, atol=1e-7)
    np.testing.assert_allclose(rdf.sh, raw.sh, atol=1e-7)
    rub = read_spz(p, coordinate="RUB")
    np.testing.assert_allclose(rub.means, raw.means * [1, -1, -1], atol=1e-7)
    # a truncated v4 file
    p.write_bytes((head + ext + toc + b"".join(comp))[:-5])
    with pytest.raises(FteError, match="truncated|past the end"):
        read_spz(p)


@pytest.mark.parametrize("version", [2, 3, 4])
@pytest.mark.parametrize("deg", [0, 1, 2, 3])
def test_spz_round_trip_within_reference_tolerances(tmp_path, version, deg):
    if version == 4 and not _have_zstd():
        pytest.skip("no zstd codec")
    rng = np.random.default_rng(100 * version + deg)
    s = _random_scene(rng, n=300, degree=deg)
    if version == 2:  # v2 derives w from xyz, exact only away from w = 0
        q = s.quats_wxyz.astype(float)
        q[:, 0] = np.abs(q[:, 0]) + 0.7
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        s = GaussianScene(means=s.means, quats_wxyz=q.astype(np.float32), scales=s.scales,
                          opacities=s.opacities, sh=s.sh)
    p = tmp_path / "s.spz"
    write_spz(p, s, version=version)
    t = read_spz(p)
    assert t.sh_degree == deg
    np.testing.assert_allclose(t.means, s.means, atol=0.5 / 4096 + 1e-6)
    np.testing.assert_allclose(np.log(t.scales), np.log(s.scales), atol=1 / 32 + 1e-5)
    np.testing.assert_allclose(t.opacities, s.opacities, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(t.sh[:, 0], s.sh[:, 0], atol=0.5 / (0.15 * 255) + 1e-5)
    if deg:
        np.testing.assert_allclose(t.sh[:, 1:4], s.sh[:, 1:4], atol=4.5 / 128 + 1e-5)  # 5 bits
        np.testing.assert_allclose(t.sh[:, 4:], s.sh[:, 4:], atol=8.5 / 128 + 1e-5)  # 4 bits
    assert _angle(t.quats_wxyz, s.quats_wxyz).max() < (0.005 if version >= 3 else 0.05)
    # raw stored axes are RUB: y and z negated relative to the scene's RDF
    raw = read_spz(p, coordinate=None)
    np.testing.assert_allclose(raw.means, s.means * [1, -1, -1], atol=0.5 / 4096 + 1e-6)


def test_spz_reader_matches_its_colour_model(tmp_path):
    """After an axes change the view-dependent colour moves with the axes."""
    rng = np.random.default_rng(13)
    s = _random_scene(rng, n=100, degree=3)
    p = tmp_path / "c.spz"
    write_spz(p, s, coordinate="RDF", sh1_bits=8, sh_rest_bits=8)
    raw = read_spz(p, coordinate=None)  # RUB
    m = spz_axes_matrix("RDF", "RUB")
    d = rng.normal(size=(s.n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(eval_sh(raw.sh, d @ m.T), eval_sh(s.sh, d), atol=0.05)


def test_spz_cross_family_axes(tmp_path):
    # A z-up store (RFU) is a quarter turn away from RUB: covariances and colours must follow.
    rng = np.random.default_rng(15)
    s = _random_scene(rng, n=80, degree=2)
    p = tmp_path / "rfu.spz"
    write_spz(p, s, coordinate="RUB", sh1_bits=8, sh_rest_bits=8)
    t = read_spz(p, coordinate="RFU")
    m = spz_axes_matrix("RUB", "RFU")
    back = read_spz(p, coordinate="RUB")  # the same quantised values, unconverted
    np.testing.assert_allclose(back.means, s.means, atol=1e-3)
    np.testing.assert_allclose(t.means, back.means @ m.T, atol=1e-6)
    want = m @ back.covariances() @ m.T
    tr = np.trace(want, axis1=1, axis2=2)[:, None, None]
    assert np.abs((t.covariances() - want) / tr).max() < 1e-5
    d = rng.normal(size=(s.n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(eval_sh(t.sh, d @ m.T), eval_sh(back.sh, d), atol=1e-5)
    np.testing.assert_allclose(eval_sh(t.sh, d @ m.T), eval_sh(s.sh, d), atol=0.05)


def test_spz_errors(tmp_path):
    p = tmp_path / "bad.spz"
    p.write_bytes(b"definitely not an spz file")
    with pytest.raises(FteError, match="not an spz"):
        read_spz(p)
    p.write_bytes(gzip.compress(struct.pack("<IIIBBBB", 0x12345678, 3, 1, 0, 12, 0, 0) + bytes(32)))
    with pytest.raises(FteError, match="magic"):
        read_spz(p)
    p.write_bytes(gzip.compress(struct.pack("<IIIBBBB", 0x5053474E, 9, 1, 0, 12, 0, 0) + bytes(32)))
    with pytest.raises(FteError, match="version"):
        read_spz(p)
    p.write_bytes(gzip.compress(struct.pack("<IIIBBBB", 0x5053474E, 3, 1000, 0, 12, 0, 0) + bytes(32)))
    with pytest.raises(FteError, match="truncated"):
        read_spz(p)
    good = gzip.compress(struct.pack("<IIIBBBB", 0x5053474E, 3, 1, 0, 12, 0, 0) + bytes(20))
    read_spz_bytes = good[: len(good) - 6]
    p.write_bytes(read_spz_bytes)
    with pytest.raises(FteError, match="gzip"):
        read_spz(p)
    rng = np.random.default_rng(0)
    s = _random_scene(rng, n=3, degree=0)
    far = GaussianScene(means=s.means * 1e4, quats_wxyz=s.quats_wxyz, scales=s.scales, opacities=s.opacities,
                        sh=s.sh)
    with pytest.raises(FteError, match="24-bit"):
        write_spz(tmp_path / "far.spz", far)
    with pytest.raises(FteError, match="version"):
        write_spz(tmp_path / "v.spz", s, version=5)
    with pytest.raises(FteError, match="coordinate system"):
        read_spz(p, coordinate="XYZ")


def test_axes_matrix():
    np.testing.assert_array_equal(spz_axes_matrix("RUB", "RDF"), np.diag([1.0, -1.0, -1.0]))
    # cross-family: RUB -> RFU is a quarter turn about x: (x, y, z) -> (x, -z, y)
    np.testing.assert_array_equal(spz_axes_matrix("RUB", "RFU") @ [1, 2, 3], [1, -3, 2])
    m = spz_axes_matrix("LDF", "RUB")
    np.testing.assert_array_equal(m @ spz_axes_matrix("RUB", "LDF"), np.eye(3))


# ----------------------------------------------------------------------------------------
# dispatch
# ----------------------------------------------------------------------------------------


def test_read_write_scene_dispatch(tmp_path):
    rng = np.random.default_rng(14)
    s = _random_scene(rng, n=20, degree=1)
    for ext in (".ply", ".PLY", ".splat", ".spz"):
        p = tmp_path / f"s{ext}"
        write_scene(p, s)
        t = read_scene(p)
        assert t.n == s.n
        np.testing.assert_allclose(t.means, s.means, atol=1e-3)
    with pytest.raises(FteError, match="unknown scene format"):
        read_scene(tmp_path / "s.obj")
    with pytest.raises(FteError, match="unknown scene format"):
        write_scene(tmp_path / "s.obj", s)


def test_spz_antialiased_flag_read_written_and_rendered(tmp_path):
    """The header's antialiased flag (0x1) lands on the scene and switches the renderers to gsplat's
    antialiased mode by default."""
    from fte.scene.cameras import Camera
    from fte.scene.render import render_scene

    rng = np.random.default_rng(3)
    n, deg = 12, 0
    pos_int, alpha, color, scale, sh = _spec_case(rng, n, deg)
    pos_int = np.c_[rng.integers(-400, 400, (n, 2)), rng.integers(2000, 3000, n)]  # in front, fbits 10
    scale[:] = 80  # exp(-5) = 6.7 mm
    rot = _spec_smallest_three(Rotation.random(n, random_state=1).as_quat())
    for flags, want in ((0x1, True), (0x0, False)):
        p = tmp_path / f"f{flags}.spz"
        p.write_bytes(gzip.compress(_spec_spz_payload(3, n, deg, 10, pos_int, alpha, color, scale, rot, sh, flags)))
        sc = read_spz(p, coordinate=None)
        assert sc.antialiased is want
        write_spz(tmp_path / "again.spz", sc, coordinate=None)  # the flag survives a write
        assert read_spz(tmp_path / "again.spz", coordinate=None).antialiased is want
        cam = Camera.look_at((0, 0, 0), (0, 0, 1), up=(0, -1, 0), width=40, height=30)
        r = render_scene(sc, cam, renderer="cpu")
        r_aa = render_scene(sc, cam, renderer="cpu", antialiased=True)
        assert np.array_equal(r.alpha, r_aa.alpha) is want


def test_spz_decompression_bomb_is_refused_before_inflating(tmp_path):
    # A header declaring 10 Gaussians followed by 64 MB of zeros: ~64 kB on disk. The reader must
    # refuse it having inflated about what the header declares, not the whole stream.
    import tracemalloc
    import zlib as _zlib

    header = struct.pack("<IIIBBBB", 0x5053474E, 2, 10, 0, 12, 0, 0)
    co = _zlib.compressobj(9, _zlib.DEFLATED, 16 + _zlib.MAX_WBITS)
    zeros = bytes(1 << 20)
    body = co.compress(header) + b"".join(co.compress(zeros) for _ in range(64)) + co.flush()
    p = tmp_path / "bomb.spz"
    p.write_bytes(body)
    assert len(body) < 200_000
    tracemalloc.start()
    with pytest.raises(FteError, match="decompression bomb"):
        read_spz(p)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 8 << 20, f"peak {peak / 2**20:.1f} MiB while refusing a 64 MiB bomb"
    # The same header with exactly its declared streams still reads.
    from fte.io.splat import _spz_sizes, splat_count

    ok = tmp_path / "ok.spz"
    ok.write_bytes(gzip.compress(header + bytes(sum(_spz_sizes(10, 0, 2)))))
    assert read_spz(ok).n == 10 and splat_count(ok) == 10 and splat_count(p) == 10
