"""Aligning a capture to the robot frame: Umeyama, ICP, align_scene, point and transform files.

The plant test uses plant.splat (../shared/data or the packaged copy): "Houseplant" by Marcel Padilla, from
marcelpadilla/splats (data/plant/plant.splat), licensed CC-BY-4.0.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import GaussianScene
from fte.scene.align import (
    POOR_INLIER_FRACTION,
    POOR_RMSE_M,
    AlignResult,
    align_scene,
    icp,
    load_points,
    load_transform,
    save_transform,
    umeyama,
)
from fte.scene.transform import Sim3, transform_scene

# The shared data copy, else the copy shipped with the package (same bytes; CI may lack ../shared).
_SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "plant.splat"
_PACKAGED = Path(__file__).resolve().parents[1] / "src" / "fte" / "examples" / "assets" / "plant.splat"
PLANT = _SHARED if _SHARED.exists() else _PACKAGED


# --------------------------------------------------------------------------------------
# test data and independent references
# --------------------------------------------------------------------------------------


def _box_surface(rng, n, size, centre):
    """n points uniform on the surface of an axis-aligned box."""
    size = np.asarray(size, dtype=float)
    areas = np.array([size[1] * size[2], size[0] * size[2], size[0] * size[1]] * 2)
    face = rng.choice(6, n, p=areas / areas.sum())
    u = rng.uniform(-0.5, 0.5, (n, 3)) * size
    ax = face % 3
    u[np.arange(n), ax] = np.where(face < 3, 0.5, -0.5) * size[ax]
    return u + np.asarray(centre)


def _table_scene(rng, n):
    """A table top with a few boxes and a ball on it: no symmetry, ~0.8 m across."""
    parts = [(0.5, (0.8, 0.5, 0.03), (0.0, 0.0, -0.015)), (0.2, (0.1, 0.15, 0.2), (0.2, 0.1, 0.1)),
             (0.15, (0.06, 0.06, 0.3), (-0.25, -0.1, 0.15)), (0.05, (0.2, 0.05, 0.08), (0.0, -0.15, 0.04))]
    pts = [_box_surface(rng, int(f * n), size, c) for f, size, c in parts]
    v = rng.normal(size=(n - sum(len(p) for p in pts), 3))
    pts.append(0.07 * v / np.linalg.norm(v, axis=1, keepdims=True) + [-0.1, 0.15, 0.07])
    return np.concatenate(pts)


def _random_sim3(rng, max_deg=30.0, scale_range=(0.3, 3.0)):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = np.deg2rad(rng.uniform(5.0, max_deg))
    s = float(np.exp(rng.uniform(*np.log(scale_range)))) if scale_range else 1.0
    return Sim3(s, Rotation.from_rotvec(axis * ang).as_matrix(), rng.uniform(-0.5, 0.5, 3))


def _rot_err_deg(r_est, r_true):
    """Geodesic angle between two rotation matrices, from the trace (independent of scipy)."""
    c = (np.trace(r_est.T @ r_true) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _horn(src, dst, with_scale):
    """Horn (1987) closed-form absolute orientation with unit quaternions: a different
    derivation from Umeyama's SVD, always a proper rotation."""
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    s = a.T @ b  # s[i, j] = sum a_i b_j
    sxx, sxy, sxz = s[0]
    syx, syy, syz = s[1]
    szx, szy, szz = s[2]
    n = np.array([
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ])
    w, v = np.linalg.eigh(n)
    q_wxyz = v[:, np.argmax(w)]
    r = Rotation.from_quat([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]]).as_matrix()
    scale = float(np.sum(b * (a @ r.T)) / np.sum(a * a)) if with_scale else 1.0
    return scale, r, md - scale * r @ ms


def _partial_noisy_pair(seed, n=6000, scale_range=(0.3, 3.0)):
    """(source, target, truth): the target is the truth applied to another crop of the same
    scene, plus 1 mm noise; both carry 5% uniform outliers."""
    rng = np.random.default_rng(seed)
    base = _table_scene(rng, n)
    truth = _random_sim3(rng, scale_range=scale_range)
    src = base[base[:, 0] < 0.3]  # drops one end of the table (partial overlap)
    tb = base[base[:, 1] > -0.2]  # drops a strip along the other side
    tgt = truth.apply(tb) + rng.normal(scale=0.001, size=tb.shape)
    tgt = np.concatenate([tgt, rng.uniform(tgt.min(0), tgt.max(0), (len(tgt) // 20, 3))])
    src = np.concatenate([src, rng.uniform(src.min(0), src.max(0), (len(src) // 20, 3))])
    return src, tgt, truth


# --------------------------------------------------------------------------------------
# umeyama
# --------------------------------------------------------------------------------------


def test_umeyama_hand_built_case():
    # 90 deg about z (x -> y, y -> -x), scale 2, shift (1, 2, 3), worked out by hand.
    src = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    dst = np.array([[1.0, 2, 3], [1, 4, 3], [-1, 2, 3], [1, 2, 5]])
    sim = umeyama(src, dst, with_scale=True)
    assert sim.scale == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_allclose(sim.rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(sim.translation, [1, 2, 3], atol=1e-12)
    # Rigid fit of the same data: scale 1, same rotation, centroids matched.
    rig = umeyama(src, dst, with_scale=False)
    assert rig.scale == 1.0
    np.testing.assert_allclose(rig.rotation, sim.rotation, atol=1e-12)
    np.testing.assert_allclose(rig.apply(src).mean(0), dst.mean(0), atol=1e-12)


def test_umeyama_noise_free_is_exact():
    rng = np.random.default_rng(0)
    for _ in range(5):
        truth = Sim3(float(rng.uniform(0.1, 5.0)), Rotation.random(random_state=rng).as_matrix(),
                     rng.normal(size=3))
        src = rng.normal(size=(30, 3))
        dst = truth.scale * src @ truth.rotation.T + truth.translation
        est = umeyama(src, dst, with_scale=True)
        np.testing.assert_allclose(est.matrix(), truth.matrix(), atol=1e-10)
        rigid = Sim3(1.0, truth.rotation, truth.translation)
        est = umeyama(src, rigid.apply(src), with_scale=False)
        np.testing.assert_allclose(est.matrix(), rigid.matrix(), atol=1e-10)


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_matches_horn_on_noisy_data(with_scale):
    rng = np.random.default_rng(1)
    truth = Sim3(1.7, Rotation.random(random_state=2).as_matrix(), [0.2, -0.4, 1.0])
    src = rng.normal(size=(200, 3)) * [0.5, 0.3, 0.1]
    dst = truth.apply(src) + rng.normal(scale=0.05, size=src.shape)
    est = umeyama(src, dst, with_scale=with_scale)
    s, r, t = _horn(src, dst, with_scale)
    assert est.scale == pytest.approx(s, rel=1e-9)
    np.testing.assert_allclose(est.rotation, r, atol=1e-9)
    np.testing.assert_allclose(est.translation, t, atol=1e-9)


def test_umeyama_reflection_fix():
    # A mirrored, nearly planar cloud: the unconstrained orthogonal fit is the mirror
    # (det -1); the answer must be the best proper rotation (Horn's, which is in SO(3)).
    rng = np.random.default_rng(3)
    src = rng.normal(size=(100, 3)) * [1.0, 0.6, 0.05]
    dst = src * [1.0, 1.0, -1.0] + rng.normal(scale=0.01, size=src.shape)
    u, _, vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(u @ vt) < 0  # the case the fix exists for
    est = umeyama(src, dst, with_scale=True)
    assert np.linalg.det(est.rotation) == pytest.approx(1.0, abs=1e-12)
    s, r, t = _horn(src, dst, True)
    np.testing.assert_allclose(est.rotation, r, atol=1e-8)
    assert est.scale == pytest.approx(s, rel=1e-8)


def test_umeyama_weights_equal_repetition():
    rng = np.random.default_rng(4)
    src = rng.normal(size=(20, 3))
    dst = src @ Rotation.random(random_state=5).as_matrix().T + rng.normal(scale=0.1, size=src.shape)
    w = rng.integers(0, 4, size=20).astype(float)
    w[:3] = 1.0
    rep = np.repeat(np.arange(20), w.astype(int))
    a = umeyama(src, dst, True, weights=w)
    b = umeyama(src[rep], dst[rep], True)
    np.testing.assert_allclose(a.matrix(), b.matrix(), atol=1e-10)


def test_umeyama_rejects_degenerate_input():
    with pytest.raises(FteError, match="at least 3"):
        umeyama(np.zeros((2, 3)), np.ones((2, 3)), True)
    line = np.outer(np.linspace(0, 1, 10), [1.0, 2.0, 3.0])
    with pytest.raises(FteError, match="degenerate"):
        umeyama(line, line + 1.0, True)
    with pytest.raises(FteError, match="degenerate"):
        umeyama(np.random.default_rng(0).normal(size=(10, 3)), np.ones((10, 3)), False)
    with pytest.raises(FteError, match="expected 5"):
        umeyama(np.zeros((5, 3)), np.zeros((4, 3)), True)
    bad = np.random.default_rng(0).normal(size=(5, 3))
    bad[2, 1] = np.nan
    with pytest.raises(FteError, match="NaN"):
        umeyama(bad, bad, True)
    with pytest.raises(FteError, match=r"\(N, 3\)"):
        umeyama(np.zeros((5, 2)), np.zeros((5, 2)), True)


# --------------------------------------------------------------------------------------
# icp
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icp_recovers_similarity_partial_overlap_outliers(seed):
    src, tgt, truth = _partial_noisy_pair(seed)
    res = icp(src, tgt, with_scale=True)
    est = res.transform
    assert _rot_err_deg(est.rotation, truth.rotation) < 0.5
    assert np.linalg.norm(est.translation - truth.translation) < 0.002
    assert abs(est.scale / truth.scale - 1.0) < 0.005
    assert isinstance(res, AlignResult) and not res.poor and res.quality == "good"
    assert res.rmse_m < 0.005 and 0.5 < res.inlier_fraction <= 1.0
    assert res.n_source == len(src) and res.n_target == len(tgt)


def test_icp_statistics_match_brute_force():
    src, tgt, truth = _partial_noisy_pair(7, n=2000)
    res = icp(src, tgt, with_scale=True)
    moved = res.transform.apply(src)
    d = np.sqrt(((moved[:, None, :] - tgt[None, :, :]) ** 2).sum(-1)).min(1)
    inl = d <= res.inlier_m
    assert res.inlier_m == 0.02
    assert res.inlier_fraction == pytest.approx(inl.mean())
    assert res.rmse_m == pytest.approx(np.sqrt((d[inl] ** 2).mean()), rel=1e-9)


def test_icp_rigid_without_scale():
    src, tgt, truth = _partial_noisy_pair(3, scale_range=None)
    res = icp(src, tgt, with_scale=False)
    assert res.transform.scale == 1.0
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert np.linalg.norm(res.transform.translation - truth.translation) < 0.002
    assert not res.poor
    # A scaled target with with_scale=False: the scale stays exactly 1 (rigid only) ...
    scaled = Sim3(1.5).apply(tgt)
    assert icp(src, scaled, with_scale=False).transform.scale == 1.0
    # ... and a given init's scale is kept.
    init = Sim3(1.5 * truth.scale, truth.rotation, 1.5 * truth.translation)
    r2 = icp(src, scaled, init=init, with_scale=False)
    assert r2.transform.scale == pytest.approx(1.5 * truth.scale, rel=1e-12)
    assert _rot_err_deg(r2.transform.rotation, truth.rotation) < 0.5


def test_icp_handles_any_rotation_from_the_coarse_search():
    rng = np.random.default_rng(11)
    base = _table_scene(rng, 4000)
    truth = Sim3(0.8, Rotation.from_rotvec([0.0, 2.5, 1.0]).as_matrix(), [0.1, 0.2, 0.3])  # ~155 deg
    tgt = truth.apply(base) + rng.normal(scale=0.001, size=base.shape)
    res = icp(base, tgt, with_scale=True)
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert abs(res.transform.scale / truth.scale - 1) < 0.005


def _source_missing_an_object():
    """The source lacks the ball and part of a box, so it can slide along the table."""
    rng = np.random.default_rng(1)
    base = _table_scene(rng, 8000)
    src = base[base[:, 0] < 0.3]
    src = src[: int(0.85 * len(src))]
    tb = base[base[:, 1] > -0.2]
    truth = _random_sim3(rng)
    return src, truth.apply(tb) + rng.normal(scale=0.001, size=tb.shape), truth


def test_icp_source_missing_an_object_converges():
    # Plain point-to-point ICP crawls here (it once stopped 1.6 deg off within 50 iterations).
    src, tgt, truth = _source_missing_an_object()
    res = icp(src, tgt, with_scale=True)
    assert res.converged
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert abs(res.transform.scale / truth.scale - 1) < 0.005


def test_acceleration_reaches_the_plain_icp_fixed_point(monkeypatch):
    import fte.scene.icp as icp_mod

    src, tgt, truth = _partial_noisy_pair(0, n=8000)
    axis = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    near = Sim3(truth.scale * 1.05, Rotation.from_rotvec(np.deg2rad(8) * axis).as_matrix() @ truth.rotation,
                truth.translation + 0.03 * truth.scale)
    fast = icp(src, tgt, with_scale=True, init=near, max_iterations=300)
    monkeypatch.setattr(icp_mod, "_AA_MEMORY", 0)
    plain = icp(src, tgt, with_scale=True, init=near, max_iterations=300)
    assert fast.converged and plain.converged
    assert fast.iterations < plain.iterations
    assert _rot_err_deg(fast.transform.rotation, plain.transform.rotation) < 0.01
    assert abs(fast.transform.scale / plain.transform.scale - 1) < 1e-4
    assert np.linalg.norm(fast.transform.translation - plain.transform.translation) < 1e-4 * truth.scale


def test_icp_options_trim_gate_init():
    src, tgt, truth = _partial_noisy_pair(4, scale_range=None)
    near = Sim3(1.0, Rotation.from_rotvec([0.02, -0.03, 0.01]).as_matrix() @ truth.rotation,
                truth.translation + [0.01, -0.01, 0.005])
    for kw in ({"trim_fraction": 0.3, "robust_k": None},
               {"max_correspondence_m": 0.05, "robust_k": None, "init": near},
               {"init": near, "subsample": 1500}):
        res = icp(src, tgt, **kw)
        assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5, kw
        assert np.linalg.norm(res.transform.translation - truth.translation) < 0.002, kw
    res = icp(src, tgt, max_correspondence_m=0.05, init=near)
    assert res.inlier_m == 0.05
    assert res.init is near
    res = icp(src, tgt, init=near, max_iterations=3)
    assert res.iterations <= 3


def test_icp_rejects_bad_input():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(50, 3))
    line = np.outer(np.linspace(0, 1, 50), [1.0, 0.0, 0.0])
    with pytest.raises(FteError, match="collinear"):
        icp(line, p)
    with pytest.raises(FteError, match="target_points"):
        icp(p, np.zeros((2, 3)))
    with pytest.raises(FteError, match="trim_fraction"):
        icp(p, p, trim_fraction=1.0)
    with pytest.raises(FteError, match="method"):
        icp(p, p, method="open3d")
    with pytest.raises(FteError, match="init"):
        icp(p, p, init=np.eye(4))


def test_poor_fit_flag_and_warning():
    rng = np.random.default_rng(5)
    table = _table_scene(rng, 2000)
    v = rng.normal(size=(2000, 3))
    blob = 0.3 * v / np.linalg.norm(v, axis=1, keepdims=True) * [1.0, 0.6, 0.4]  # an ellipsoid shell
    res = icp(table, blob)
    assert res.poor and res.quality.startswith("poor")
    assert res.rmse_m > POOR_RMSE_M or res.inlier_fraction < POOR_INLIER_FRACTION
    scene = _scene_from_points(table)
    with pytest.warns(UserWarning, match=r"rmse .* mm, inlier fraction"):
        out = align_scene(scene, blob, with_scale=True)
    assert out.poor


def _scene_from_points(p, opacities=None):
    n = len(p)
    return GaussianScene(
        means=p.astype(np.float32), quats_wxyz=np.tile(np.float32([1, 0, 0, 0]), (n, 1)),
        scales=np.full((n, 3), 0.003, np.float32),
        opacities=np.ones(n, np.float32) if opacities is None else opacities.astype(np.float32),
        sh=np.zeros((n, 1, 3), np.float32))


def test_align_scene_filters_opacity_and_stays_quiet_when_good():
    rng = np.random.default_rng(6)
    src, tgt, truth = _partial_noisy_pair(5)
    # Translucent floaters far off: dropped by the opacity filter.
    floaters = rng.uniform(-3, 3, size=(len(src) // 2, 3))
    pts = np.concatenate([src, floaters])
    op = np.concatenate([np.full(len(src), 0.9), np.full(len(floaters), 0.1)])
    scene = _scene_from_points(pts, op)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = align_scene(scene, tgt, with_scale=True)
    assert res.n_source == len(src)
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert abs(res.transform.scale / truth.scale - 1) < 0.005
    with pytest.raises(FteError, match="opacity_min"):
        align_scene(scene, tgt, opacity_min=0.95)


@pytest.mark.skipif(not PLANT.exists(), reason="plant.splat test asset missing")
def test_plant_capture_aligns_to_its_scaled_rotated_centres():
    from fte.io.splat import read_scene

    scene = read_scene(PLANT)
    rng = np.random.default_rng(8)
    truth = _random_sim3(rng)
    centres = scene.means[scene.opacities >= 0.5].astype(np.float64)
    target = truth.apply(centres) + rng.normal(scale=0.001, size=centres.shape)
    res = align_scene(scene, target, with_scale=True)
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert np.linalg.norm(res.transform.translation - truth.translation) < 0.002
    assert abs(res.transform.scale / truth.scale - 1) < 0.005
    assert not res.poor
    # The scene moved by the result lands on the target.
    moved = transform_scene(scene, res.transform, rotate_sh=False)
    keep = scene.opacities >= 0.5
    err = np.linalg.norm(moved.means[keep] - truth.apply(centres), axis=1)
    assert np.median(err) < 0.001


def test_small_gicp_method():
    pytest.importorskip("small_gicp")
    src, tgt, truth = _partial_noisy_pair(9, scale_range=None)
    res = icp(src, tgt, method="small_gicp")
    assert res.transform.scale == 1.0
    assert _rot_err_deg(res.transform.rotation, truth.rotation) < 0.5
    assert np.linalg.norm(res.transform.translation - truth.translation) < 0.002
    with pytest.raises(FteError, match="rigid"):
        icp(src, tgt, method="small_gicp", with_scale=True)


# --------------------------------------------------------------------------------------
# files
# --------------------------------------------------------------------------------------


def _ply_header(fmt, n, props, before=(), after=()):
    lines = ["ply", f"format {fmt} 1.0", "comment made by hand"]
    for name, count, ps in before:
        lines.append(f"element {name} {count}")
        lines += [f"property {t} {p}" for t, p in ps]
    lines.append(f"element vertex {n}")
    lines += [f"property {t} {p}" for t, p in props]
    for name, count, ps in after:
        lines.append(f"element {name} {count}")
        lines += [f"property {p}" for p in ps]
    lines.append("end_header")
    return ("\n".join(lines) + "\n").encode("ascii")


def test_load_points_formats(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(7, 3))

    # ascii PLY with extra properties and a face element after the vertices
    rows = "\n".join(f"{float(p[0])!r} {float(p[1])!r} {i % 256} {float(p[2])!r}" for i, p in enumerate(pts))
    (tmp_path / "a.ply").write_bytes(
        _ply_header("ascii", 7, [("double", "x"), ("double", "y"), ("uchar", "red"), ("double", "z")],
                    after=[("face", 1, ["list uchar int vertex_indices"])])
        + rows.encode() + b"\n3 0 1 2\n")
    np.testing.assert_array_equal(load_points(tmp_path / "a.ply"), pts)

    # binary little-endian, float32 with a uchar between, and a scalar element before vertex
    dt = np.dtype([("z", "<f4"), ("q", "u1"), ("x", "<f4"), ("y", "<f4")])
    v = np.zeros(7, dt)
    v["x"], v["y"], v["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    pre = np.arange(2, dtype="<i4")
    (tmp_path / "b.ply").write_bytes(
        _ply_header("binary_little_endian", 7, [("float", "z"), ("uchar", "q"), ("float", "x"), ("float", "y")],
                    before=[("camera", 2, [("int", "id")])])
        + pre.tobytes() + v.tobytes())
    np.testing.assert_allclose(load_points(tmp_path / "b.ply"), pts.astype(np.float32), rtol=0, atol=0)

    # binary big-endian doubles
    (tmp_path / "c.ply").write_bytes(
        _ply_header("binary_big_endian", 7, [("double", "x"), ("double", "y"), ("double", "z")])
        + pts.astype(">f8").tobytes())
    np.testing.assert_array_equal(load_points(tmp_path / "c.ply"), pts)

    np.save(tmp_path / "d.npy", pts)
    np.testing.assert_array_equal(load_points(tmp_path / "d.npy"), pts)
    np.save(tmp_path / "d6.npy", np.c_[pts, pts])  # xyz + extra columns
    np.testing.assert_array_equal(load_points(tmp_path / "d6.npy"), pts)

    (tmp_path / "e.xyz").write_text("\n".join(" ".join(repr(float(c)) for c in p) for p in pts) + "\n")
    np.testing.assert_array_equal(load_points(tmp_path / "e.xyz"), pts)
    (tmp_path / "f.csv").write_text("x,y,z,intensity\n" + "\n".join(",".join(repr(float(c)) for c in p) + ",1" for p in pts))
    np.testing.assert_array_equal(load_points(tmp_path / "f.csv"), pts)
    (tmp_path / "g.txt").write_text("# scan\n" + "\n".join("\t".join(repr(float(c)) for c in p) + "  # pt" for p in pts))
    np.testing.assert_array_equal(load_points(tmp_path / "g.txt"), pts)


def test_load_points_list_element_before_vertex_and_ascii_float(tmp_path):
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(5, 3))
    # binary: a face element with a variable-length list property before the vertices
    faces = b"".join(bytes([k]) + np.arange(k, dtype="<i4").tobytes() for k in (3, 4))
    lines = ["ply", "format binary_little_endian 1.0", "element face 2", "property list uchar int vertex_indices",
             "element vertex 5", "property double x", "property double y", "property double z", "end_header"]
    (tmp_path / "m.ply").write_bytes(("\n".join(lines) + "\n").encode() + faces + pts.astype("<f8").tobytes())
    np.testing.assert_array_equal(load_points(tmp_path / "m.ply"), pts)
    # ascii 'float' properties read as the declared float32, like the same values in a binary file
    rows = "\n".join(" ".join(repr(float(c)) for c in p) for p in pts)
    (tmp_path / "f.ply").write_bytes(_ply_header("ascii", 5, [("float", "x"), ("float", "y"), ("float", "z")])
                                     + rows.encode() + b"\n")
    np.testing.assert_array_equal(load_points(tmp_path / "f.ply"), pts.astype(np.float32).astype(np.float64))


def test_load_points_reads_3dgs_ply_centres(tmp_path):
    from fte.io.splat import write_ply

    scene = _scene_from_points(np.random.default_rng(1).normal(size=(20, 3)))
    write_ply(tmp_path / "s.ply", scene)
    np.testing.assert_array_equal(load_points(tmp_path / "s.ply"), scene.means.astype(np.float64))


def test_load_points_rejects_bad_files(tmp_path):
    with pytest.raises(FteError, match="not found"):
        load_points(tmp_path / "missing.xyz")
    (tmp_path / "a.pcd").write_text("x")
    with pytest.raises(FteError, match="unknown point cloud format"):
        load_points(tmp_path / "a.pcd")
    (tmp_path / "two.xyz").write_text("0 0 0\n1 1 1\n")
    with pytest.raises(FteError, match="at least 3"):
        load_points(tmp_path / "two.xyz")
    (tmp_path / "nan.xyz").write_text("0 0 0\n1 nan 1\n2 2 2\n")
    with pytest.raises(FteError, match="NaN"):
        load_points(tmp_path / "nan.xyz")
    (tmp_path / "cols.csv").write_text("0,0\n1,1\n2,2\n")
    with pytest.raises(FteError, match="at least 3"):
        load_points(tmp_path / "cols.csv")
    (tmp_path / "noz.ply").write_bytes(_ply_header("ascii", 3, [("float", "x"), ("float", "y")]) + b"0 0\n1 1\n2 2\n")
    with pytest.raises(FteError, match="property z"):
        load_points(tmp_path / "noz.ply")
    (tmp_path / "short.ply").write_bytes(
        _ply_header("binary_little_endian", 10, [("float", "x"), ("float", "y"), ("float", "z")]) + b"\0" * 12)
    with pytest.raises(FteError, match="truncated"):
        load_points(tmp_path / "short.ply")
    np.save(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(FteError, match=r"\(N, 3\)"):
        load_points(tmp_path / "bad.npy")


def test_transform_json_round_trip(tmp_path):
    src, tgt, truth = _partial_noisy_pair(2, n=3000)
    res = icp(src, tgt, with_scale=True)
    path = tmp_path / "out" / "align.json"
    save_transform(path, res)
    assert [p.name for p in path.parent.iterdir()] == ["align.json"]  # no temporary left behind
    doc = json.loads(path.read_text())
    for key in ("rmse_m", "inlier_fraction", "iterations", "converged", "quality", "matrix_4x4"):
        assert key in doc
    assert doc["rmse_m"] == res.rmse_m and doc["iterations"] == res.iterations
    m = res.transform.scale * res.transform.rotation
    np.testing.assert_allclose(np.array(doc["matrix_4x4"])[:3, :3], m, atol=1e-15)
    np.testing.assert_allclose(np.array(doc["matrix_4x4"])[:3, 3], res.transform.translation, atol=1e-15)
    back = load_transform(path)
    np.testing.assert_allclose(back.matrix(), res.transform.matrix(), atol=1e-12)
    # The file is also a plain Sim3 dict.
    np.testing.assert_allclose(Sim3.from_dict(doc).matrix(), res.transform.matrix(), atol=1e-12)

    # A bare Sim3, a matrix-only object, and a bare 4x4 list.
    save_transform(tmp_path / "sim.json", truth)
    np.testing.assert_allclose(load_transform(tmp_path / "sim.json").matrix(), truth.matrix(), atol=1e-12)
    (tmp_path / "m.json").write_text(json.dumps({"matrix_4x4": truth.matrix().tolist()}))
    np.testing.assert_allclose(load_transform(tmp_path / "m.json").matrix(), truth.matrix(), atol=1e-12)
    (tmp_path / "l.json").write_text(json.dumps(truth.matrix().tolist()))
    np.testing.assert_allclose(load_transform(tmp_path / "l.json").matrix(), truth.matrix(), atol=1e-12)

    # Hand edits that make the two forms disagree, and broken files, are errors.
    doc["translation_m"][0] += 0.1
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(FteError, match="disagrees"):
        load_transform(tmp_path / "bad.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(FteError, match="JSON"):
        load_transform(tmp_path / "junk.json")
    (tmp_path / "neg.json").write_text(json.dumps({"scale": -1.0}))
    with pytest.raises(FteError, match="neg.json.*scale"):
        load_transform(tmp_path / "neg.json")


def test_iteration_limit_is_labelled_with_the_last_update():
    # A good fit stopped by the iteration limit was printed "(not converged)": the summary now says
    # that the limit stopped it and how far the last update moved the points, which the test
    # recomputes from the transforms of two runs one iteration apart.
    from scipy.spatial.transform import Rotation

    from fte.scene.icp import icp
    from fte.scene.transform import Sim3

    rng = np.random.default_rng(3)
    tgt = rng.normal(size=(3000, 3)) * [0.3, 0.2, 0.1]
    r = Rotation.from_euler("xyz", [2.0, -1.0, 3.0], degrees=True)
    src = r.inv().apply(tgt - [0.01, 0.02, -0.01])
    init = Sim3(1.0, np.eye(3), np.zeros(3))
    res = icp(src, tgt, init=init, max_iterations=3, tolerance=0.0, subsample=None)
    assert not res.converged
    s = res.summary()
    assert "not converged" not in s and "iteration limit reached" in s
    assert f"{res.last_step_m * 1e3:.3g} mm" in s
    prev = icp(src, tgt, init=init, max_iterations=2, tolerance=0.0, subsample=None)
    assert res.last_step_m > 0
    assert res.last_step_m <= np.sqrt(((prev.transform.apply(src) - res.transform.apply(src)) ** 2).sum(1).mean()) + 1e-12
    full = icp(src, tgt, init=init, subsample=None)
    assert full.converged and "iteration limit" not in full.summary()
