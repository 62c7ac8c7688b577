"""Tests of the density index against a brute-force numpy sum written here."""

from __future__ import annotations

import pickle

import numba as nb
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import GaussianScene
from fte.scene.density import (
    DensityField,
    build_density_index,
    density,
    density_at,
    density_value_at,
    field_density_at,
    query,
)

K = 3.0


# ----------------------------------------------------------------------------------------------
# Reference: every Gaussian, closed form, same smooth cutoff
# ----------------------------------------------------------------------------------------------


def brute(points, means, covs, opac, k=K, cutoff=True):
    """rho (M,), grad (M, 3) by summing over all Gaussians (numpy, no index)."""
    points = np.asarray(points, float).reshape(-1, 3)
    if len(means) == 0:
        return np.zeros(len(points)), np.zeros((len(points), 3))
    inv = np.linalg.inv(covs)
    d = points[:, None, :] - means[None, :, :]
    ad = np.einsum("nij,mnj->mni", inv, d)
    q = np.einsum("mni,mni->mn", d, ad)
    e = np.exp(-0.5 * q)
    if cutoff:
        inside = q < k * k
        val = np.where(inside, opac * (e - np.exp(-0.5 * k * k)), 0.0)
        w = np.where(inside, opac * e, 0.0)
    else:
        val = opac * e
        w = val
    return val.sum(1), -(w[..., None] * ad).sum(1)


def random_gaussians(rng, n, *, lo=0.0, hi=1.0, scale=0.04, spread=0.6):
    """Random anisotropic rotated Gaussians: means, quats_wxyz, scales, opacities, covariances."""
    means = rng.uniform(lo, hi, (n, 3))
    rot = Rotation.random(n, random_state=rng)
    xyzw = rot.as_quat()
    quats_wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    scales = scale * np.exp(rng.normal(0.0, spread, (n, 3)))
    opac = rng.uniform(0.05, 1.0, n)
    r = rot.as_matrix()
    covs = np.einsum("nij,nj,nkj->nik", r, scales**2, r)
    return means, quats_wxyz, scales, opac, covs


def assert_matches(idx_rho, idx_grad, ref_rho, ref_grad, atol=1e-12, rtol=1e-9):
    np.testing.assert_allclose(idx_rho, ref_rho, rtol=rtol, atol=atol)
    gs = max(1.0, np.abs(ref_grad).max()) if ref_grad.size else 1.0
    np.testing.assert_allclose(idx_grad, ref_grad, rtol=rtol, atol=atol * gs)


def shell_points(means, covs, k=K, shrink=1.0 - 1e-6):
    """The six axis-extreme points of each k-sigma ellipsoid, pulled slightly inside.

    Along axis j the ellipsoid reaches mu + k Sigma e_j / sqrt(Sigma_jj): the point that touches
    the face of its k-sigma box, where the index must still list the Gaussian.
    """
    out = []
    for j in range(3):
        v = covs[:, :, j] / np.sqrt(covs[:, j, j])[:, None]
        out += [means + shrink * k * v, means - shrink * k * v]
    return np.concatenate(out)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(1)
    return random_gaussians(rng, 300)


# ----------------------------------------------------------------------------------------------
# One index
# ----------------------------------------------------------------------------------------------


def test_values_and_gradient_random_points(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac))
    assert idx.n == len(means) and idx.items.dtype == np.int32 and idx.cell_start.dtype == np.int64
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.2, 1.2, (3000, 3))
    rho, grad = query(idx, pts)
    ref_rho, ref_grad = brute(pts, means, covs, opac)
    assert (ref_rho > 0).mean() > 0.5  # the points do sample the field
    assert_matches(rho, grad, ref_rho, ref_grad)
    np.testing.assert_allclose(density(idx, pts), ref_rho, rtol=1e-9, atol=1e-12)


def test_points_on_and_near_cell_borders(scene):
    means, quats, scales, opac, covs = scene
    # A small cell so many boxes straddle borders; few cells per Gaussian so there are levels.
    idx = build_density_index((means, quats, scales, opac), cell_size=0.05,
                              max_cells_per_gaussian=8)
    assert idx.n_levels >= 2
    rng = np.random.default_rng(3)
    m = 1000
    for g in range(idx.n_levels):
        h, lo, dims = idx.cell_sizes[g], idx.grids[g, 1:4], idx.grids[g, 4:7]
        on = rng.uniform(0.0, 1.0, (m, 3))
        for a in range(3):
            sel = rng.random(m) < 0.7
            plane = (lo[a] + rng.integers(0, dims[a] + 1, m)) * h
            on[sel, a] = plane[sel]  # exactly on a border plane (often on edges / corners)
        allp = np.concatenate([on, np.nextafter(on, np.inf), np.nextafter(on, -np.inf)])
        rho, grad = query(idx, allp)
        ref_rho, ref_grad = brute(allp, means, covs, opac)
        assert_matches(rho, grad, ref_rho, ref_grad)


def test_ellipsoid_extreme_points_are_listed(scene):
    """Points just inside the shell where it touches its box: tiny but nonzero contributions."""
    means, quats, scales, opac, covs = scene
    for cell in (None, 0.03, 0.11):
        idx = build_density_index((means, quats, scales, opac), cell_size=cell)
        pts = shell_points(means, covs)
        rho, grad = query(idx, pts)
        ref_rho, ref_grad = brute(pts, means, covs, opac)
        assert_matches(rho, grad, ref_rho, ref_grad, atol=1e-15)


def test_points_outside_grid_and_oversized():
    rng = np.random.default_rng(4)
    small = random_gaussians(rng, 200, scale=0.02)
    big = random_gaussians(rng, 12, lo=0.2, hi=0.8, scale=0.25, spread=0.2)
    means, quats, scales, opac, covs = (np.concatenate([a, b]) for a, b in zip(small, big))
    side = build_density_index((means, quats, scales, opac), max_cells_per_gaussian=8,
                               max_levels=1)
    flat = build_density_index((means, quats, scales, opac), max_cells_per_gaussian=10**6)
    levels = build_density_index((means, quats, scales, opac), max_cells_per_gaussian=8,
                                 max_levels=4)
    assert side.n_oversized >= 12 and flat.n_oversized == 0 and side.n_levels == 1
    assert levels.n_levels >= 2 and levels.n_oversized < side.n_oversized
    assert levels.level_sizes.sum() + levels.n_oversized == levels.n
    assert np.all(np.diff(levels.cell_sizes) > 0)
    # Oversized rows are the big ones (ids point back into the input).
    assert set(range(200, 212)) <= set(side.ids[side.oversized].tolist())
    lo, hi = side.bounds(0)
    pts = np.concatenate([
        rng.uniform(-0.5, 1.5, (2000, 3)),                # many outside the gridded boxes
        rng.uniform(0.0, 1.0, (500, 3)),
        np.array([[50.0, 0.0, 0.0], [-1e9, 3.0, 2.0]]),   # far away
    ])
    outside = np.any((pts < lo) | (pts >= hi), axis=1)
    ref_rho, ref_grad = brute(pts, means, covs, opac)
    assert outside.sum() > 100 and (ref_rho[outside] > 0).sum() > 50
    for idx in (side, flat, levels):
        rho, grad = query(idx, pts)
        assert_matches(rho, grad, ref_rho, ref_grad)


def test_all_oversized_and_grid_cap():
    rng = np.random.default_rng(5)
    means, quats, scales, opac, covs = random_gaussians(rng, 50, scale=0.1)
    pts = rng.uniform(-0.2, 1.2, (500, 3))
    ref = brute(pts, means, covs, opac)
    only_side = build_density_index((means, quats, scales, opac), cell_size=1e-3,
                                    max_cells_per_gaussian=1, max_levels=1)
    no_grid = build_density_index((means, quats, scales, opac), max_levels=0)
    for idx in (only_side, no_grid):
        assert idx.n_oversized == 50 and idx.ncells == 0 and idx.n_levels == 0
    capped = build_density_index((means, quats, scales, opac), cell_size=1e-3,
                                 max_cells_per_gaussian=10**9, max_grid_cells=2000)
    assert capped.ncells <= 2000 and capped.cell_size > 1e-3
    for idx in (only_side, no_grid, capped):
        assert_matches(*query(idx, pts), *ref)


def test_gradient_matches_central_differences(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac))
    rng = np.random.default_rng(6)
    pts = rng.uniform(0.0, 1.0, (1500, 3))
    eps = 1e-6
    # Keep points whose stencil stays clear of every cutoff shell (the gradient jumps there).
    inv = np.linalg.inv(covs)
    d = pts[:, None, :] - means[None]
    q = np.einsum("mni,nij,mnj->mn", d, inv, d)
    clear = np.all(np.abs(q - K * K) > 0.05, axis=1)
    pts = pts[clear]
    _, grad = query(idx, pts)
    fd = np.empty_like(grad)
    for a in range(3):
        e = np.zeros(3)
        e[a] = eps
        fd[:, a] = (density(idx, pts + e) - density(idx, pts - e)) / (2 * eps)
    assert len(pts) > 500 and np.abs(grad).max() > 1.0
    np.testing.assert_allclose(grad, fd, atol=1e-5 * np.abs(grad).max(), rtol=1e-5)


def test_cutoff_is_continuous_across_shell():
    """One anisotropic Gaussian, a line through its shell: no jump, exactly 0 beyond k sigma."""
    rng = np.random.default_rng(7)
    means, quats, scales, opac, covs = random_gaussians(rng, 1, scale=0.05)
    idx = build_density_index((means, quats, scales, opac))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    inv = np.linalg.inv(covs[0])
    t_shell = K / np.sqrt(direction @ inv @ direction)  # d(mu + t v) = k at t_shell
    t = np.linspace(0.5 * t_shell, 1.5 * t_shell, 200_001)
    pts = means[0] + t[:, None] * direction
    rho, grad = query(idx, pts)
    step = t[1] - t[0]
    lipschitz = np.abs(grad @ direction).max()
    assert np.abs(np.diff(rho)).max() <= 1.01 * lipschitz * step
    beyond = t > t_shell * (1 + 1e-9)
    assert np.all(rho[beyond] == 0.0) and np.all(grad[beyond] == 0.0)
    assert np.all(rho[t < t_shell * (1 - 1e-9)] > 0.0)
    # Just inside the shell the value tends to 0 (the floor is subtracted) ...
    near = query(idx, means[0] + t_shell * (1 - 1e-9) * direction[None])[0]
    assert 0.0 <= near[0] < 1e-8
    # ... while the paper's uncut kernel would jump by alpha * exp(-k^2/2) there.
    assert opac[0] * np.exp(-0.5 * K * K) > 1e-3


def test_large_k_approaches_paper_density(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac), k_sigma=12.0,
                              max_cells_per_gaussian=10**6)
    pts = np.random.default_rng(8).uniform(0.0, 1.0, (300, 3))
    rho, grad = query(idx, pts)
    ref_rho, ref_grad = brute(pts, means, covs, opac, cutoff=False)
    assert_matches(rho, grad, ref_rho, ref_grad, atol=1e-20, rtol=1e-12)


def test_inputs_scene_mapping_and_opacity_filter():
    rng = np.random.default_rng(9)
    means, quats, scales, opac, covs = random_gaussians(rng, 120)
    opac[:20] = 0.001  # below 1/255: dropped
    sc = GaussianScene(means=means.astype(np.float32), quats_wxyz=quats.astype(np.float32),
                       scales=scales.astype(np.float32), opacities=opac.astype(np.float32),
                       sh=np.zeros((120, 1, 3), np.float32))
    pts = rng.uniform(0.0, 1.0, (800, 3))
    keep = slice(20, None)
    ref = brute(pts, sc.means.astype(float)[keep], sc.covariances()[keep],
                sc.opacities.astype(float)[keep])
    by_scene = build_density_index(sc)
    by_cov = build_density_index({"means": sc.means, "covariances": sc.covariances(),
                                  "opacities": sc.opacities})
    assert by_scene.n == 100 and sorted(by_scene.ids.tolist()) == list(range(20, 120))
    for idx in (by_scene, by_cov):
        assert_matches(*query(idx, pts), *ref, atol=1e-9, rtol=1e-6)  # float32 covariances
    none = build_density_index(sc, opacity_min=2.0)
    assert none.n == 0


def test_empty_scene():
    empty = build_density_index((np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)),
                                 np.zeros(0)))
    pts = np.random.default_rng(0).uniform(size=(10, 3))
    rho, grad = query(empty, pts)
    assert rho.shape == (10,) and grad.shape == (10, 3)
    assert np.all(rho == 0) and np.all(grad == 0) and np.all(density(empty, pts) == 0)
    r0, g0 = query(empty, np.zeros((0, 3)))
    assert r0.shape == (0,) and g0.shape == (0, 3)
    f = DensityField.from_layers({"static": empty, "box": empty}, {"box": np.eye(4)})
    assert np.all(f.query(pts)[0] == 0)


def test_shapes_nan_and_bad_input(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac))
    pts = np.random.default_rng(1).uniform(size=(4, 5, 3))
    rho, grad = query(idx, pts)
    assert rho.shape == (4, 5) and grad.shape == (4, 5, 3)
    assert_matches(rho.ravel(), grad.reshape(-1, 3), *brute(pts, means, covs, opac))
    r, g = query(idx, np.array([[np.nan, 0.5, 0.5]]))
    assert np.isnan(r[0]) and np.isnan(g).all()
    with pytest.raises(FteError, match="points"):
        query(idx, np.zeros((3, 2)))
    with pytest.raises(FteError, match="means"):
        build_density_index((means[:, :2], quats, scales, opac))
    bad = means.copy()
    bad[0, 0] = np.nan
    with pytest.raises(FteError, match="finite"):
        build_density_index((bad, quats, scales, opac))
    with pytest.raises(FteError, match="opacities"):
        build_density_index((means, quats, scales, opac * 2 + 1))
    with pytest.raises(FteError, match="quats_wxyz"):
        build_density_index((means, np.zeros_like(quats), scales, opac))
    with pytest.raises(FteError, match="cell_size"):
        build_density_index((means, quats, scales, opac), cell_size=-1.0)


def test_flat_gaussians_do_not_break():
    rng = np.random.default_rng(10)
    means, quats, scales, opac, covs = random_gaussians(rng, 40)
    scales[:, 2] = 0.0  # 2D (surfel-like) Gaussians
    idx = build_density_index((means, quats, scales, opac))
    rho, grad = query(idx, rng.uniform(size=(200, 3)))
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(grad)) and np.all(rho >= 0)
    # At its own centre each Gaussian gives alpha * (1 - floor), others add to that.
    assert np.all(density(idx, means) >= opac * (1 - np.exp(-4.5)) * (1 - 1e-9))


def test_pickle_roundtrip(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac))
    f = DensityField.from_layers({"static": idx})
    pts = np.random.default_rng(11).uniform(size=(100, 3))
    idx2 = pickle.loads(pickle.dumps(idx))
    f2 = pickle.loads(pickle.dumps(f))
    np.testing.assert_array_equal(query(idx2, pts)[0], query(idx, pts)[0])
    np.testing.assert_array_equal(f2.query(pts)[1], f.query(pts)[1])


# ----------------------------------------------------------------------------------------------
# numba-callable point functions
# ----------------------------------------------------------------------------------------------


@nb.njit(cache=False)
def _user_kernel(args, pts):
    out = np.empty((pts.shape[0], 5))
    for i in range(pts.shape[0]):
        # Explicit order of DensityIndex.kernel_args().
        r, gx, gy, gz = density_at(args[0], args[1], args[2], args[3], args[4], args[5], args[6],
                                   args[7], pts[i, 0], pts[i, 1], pts[i, 2])
        out[i, 0] = r
        out[i, 1] = gx
        out[i, 2] = gy
        out[i, 3] = gz
        out[i, 4] = density_value_at(*args, pts[i, 0], pts[i, 1], pts[i, 2])
    return out


@nb.njit(cache=False)
def _user_field_kernel(fargs, poses, active, demo, pts):
    out = np.empty((pts.shape[0], 4))
    for i in range(pts.shape[0]):
        r, gx, gy, gz = field_density_at(*fargs, poses, active, demo,
                                         pts[i, 0], pts[i, 1], pts[i, 2])
        out[i, 0] = r
        out[i, 1] = gx
        out[i, 2] = gy
        out[i, 3] = gz
    return out


def test_density_at_from_user_njit_kernel(scene):
    means, quats, scales, opac, covs = scene
    idx = build_density_index((means, quats, scales, opac), max_cells_per_gaussian=4)
    assert idx.n_oversized > 0
    pts = np.random.default_rng(12).uniform(size=(300, 3))
    out = _user_kernel(idx.kernel_args(), pts)
    ref_rho, ref_grad = brute(pts, means, covs, opac)
    assert_matches(out[:, 0], out[:, 1:4], ref_rho, ref_grad)
    np.testing.assert_allclose(out[:, 4], ref_rho, rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Layers and poses
# ----------------------------------------------------------------------------------------------


def random_pose(rng, shift=0.3):
    t = np.eye(4)
    t[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    t[:3, 3] = rng.uniform(-shift, shift, 3)
    return t


def moved(pose, means, covs):
    r, t = pose[:3, :3], pose[:3, 3]
    return means @ r.T + t, np.einsum("ij,njk,lk->nil", r, covs, r)


@pytest.fixture(scope="module")
def two_layers():
    rng = np.random.default_rng(13)
    static = random_gaussians(rng, 250)
    box = random_gaussians(rng, 80, lo=-0.1, hi=0.1, scale=0.02)  # object frame: around 0
    return static, box


def field_of(two_layers, pose):
    (sm, sq, ss, so, _), (bm, bq, bs, bo, _) = two_layers
    return DensityField.from_layers(
        {"static": build_density_index((sm, sq, ss, so)),
         "box": build_density_index((bm, bq, bs, bo))},
        {"box": pose})


def test_moved_object_equals_moved_gaussians(two_layers):
    rng = np.random.default_rng(14)
    static, (bm, bq, bs, bo, bc) = two_layers
    pose = random_pose(rng)
    pose[:3, 3] += 0.5
    f = field_of(two_layers, pose)
    mw, cw = moved(pose, bm, bc)
    direct = build_density_index({"means": mw, "covariances": cw, "opacities": bo})
    pts = np.concatenate([rng.uniform(0.3, 0.7, (1500, 3)), shell_points(mw, cw)])
    rho_b, grad_b = f.query(pts, exclude=("static",))
    ref_rho, ref_grad = brute(pts, mw, cw, bo)
    assert (ref_rho > 0).sum() > 200
    assert_matches(rho_b, grad_b, ref_rho, ref_grad, atol=1e-10, rtol=1e-8)
    assert_matches(rho_b, grad_b, *query(direct, pts), atol=1e-10, rtol=1e-8)
    # The whole field is the sum of both layers; (R, t) poses work too.
    rho, grad = f.query(pts)
    s_rho, s_grad = brute(pts, static[0], static[4], static[3])
    assert_matches(rho, grad, ref_rho + s_rho, ref_grad + s_grad, atol=1e-10, rtol=1e-8)
    f2 = f.with_pose("box", (pose[:3, :3], pose[:3, 3]))
    np.testing.assert_allclose(f2.density(pts), rho, rtol=1e-12, atol=1e-14)
    # Moving shares every index array (no rebuild).
    f3 = f.with_pose("box", np.eye(4))
    assert f3.params is f.params and f3.items is f.items and f3.cell_start is f.cell_start
    np.testing.assert_allclose(f3.query(pts, exclude="static")[0], brute(pts, bm, bc, bo)[0],
                               rtol=1e-9, atol=1e-12)


def test_exclude_layers(two_layers):
    rng = np.random.default_rng(15)
    (sm, _, _, so, sc), (bm, _, _, bo, bc) = two_layers
    pose = random_pose(rng)
    pose[:3, 3] = (0.5, 0.5, 0.5)
    f = field_of(two_layers, pose)
    pts = rng.uniform(0.3, 0.7, (1000, 3))
    rho, grad = f.query(pts, exclude=("box",))
    assert_matches(rho, grad, *brute(pts, sm, sc, so))
    np.testing.assert_allclose(f.density(pts, exclude=("box",)), rho, rtol=1e-12, atol=1e-15)
    mw, cw = moved(pose, bm, bc)
    assert np.all(f.query(pts, exclude=("box", "static"))[0] == 0)
    assert not np.allclose(f.query(pts)[0], rho)  # the box does contribute when included
    with pytest.raises(FteError, match="cup"):
        f.query(pts, exclude=("cup",))
    # A layer taken back out of the packed field is the index it was built from.
    np.testing.assert_array_equal(query(f.layer("static"), pts)[0], rho)


def test_per_demo_poses_equal_loop(two_layers):
    rng = np.random.default_rng(16)
    f = field_of(two_layers, np.eye(4))
    n_demo, m = 6, 400
    poses = np.stack([random_pose(rng) for _ in range(n_demo)])
    poses[:, :3, 3] += 0.5
    pts = rng.uniform(0.2, 0.8, (n_demo, m, 3))
    rho, grad = f.query(pts, poses={"box": poses})
    dens = f.density(pts, poses={"box": poses}, exclude=())
    rho_rt, _ = f.query(pts, poses={"box": (poses[:, :3, :3], poses[:, :3, 3])})
    assert rho.shape == (n_demo, m) and grad.shape == (n_demo, m, 3)
    (sm, _, _, so, sc), (bm, _, _, bo, bc) = two_layers
    for i in range(n_demo):
        r_i, g_i = f.with_pose("box", poses[i]).query(pts[i])
        np.testing.assert_allclose(rho[i], r_i, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(grad[i], g_i, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(dens[i], r_i, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(rho_rt[i], r_i, rtol=1e-12, atol=1e-15)
    # And against the reference for one demo.
    mw, cw = moved(poses[2], bm, bc)
    rr, gg = brute(pts[2], np.concatenate([sm, mw]), np.concatenate([sc, cw]),
                   np.concatenate([so, bo]))
    assert_matches(rho[2], grad[2], rr, gg, atol=1e-10, rtol=1e-8)
    # Per-demo excluded box == static alone.
    r_ex = f.query(pts, poses={"box": poses}, exclude=("box",))[0]
    np.testing.assert_allclose(r_ex.ravel(), brute(pts.reshape(-1, 3), sm, sc, so)[0],
                               rtol=1e-9, atol=1e-12)
    with pytest.raises(FteError, match="points"):
        f.query(pts[:3], poses={"box": poses})
    bad = poses.copy()
    bad[0, :3, :3] *= 2.0
    with pytest.raises(FteError, match="rotation"):
        f.query(pts, poses={"box": bad})


def test_field_density_at_from_user_njit_kernel(two_layers):
    rng = np.random.default_rng(17)
    f = field_of(two_layers, np.eye(4))
    poses = np.stack([random_pose(rng) for _ in range(3)])
    poses[:, :3, 3] += 0.5
    pts = rng.uniform(0.2, 0.8, (3, 200, 3))
    ref_rho, ref_grad = f.query(pts, poses={"box": poses}, exclude=("static",))
    pa = f.pose_array({"box": poses})
    assert pa.shape == (2, 3, 3, 4)
    active = f.active_mask(("static",))
    for n in range(3):
        out = _user_field_kernel(f.kernel_args(), pa, active, n, pts[n])
        np.testing.assert_allclose(out[:, 0], ref_rho[n], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out[:, 1:], ref_grad[n], rtol=1e-12, atol=1e-12)


def test_from_scene_labels_and_object_frames():
    rng = np.random.default_rng(18)
    means, quats, scales, opac, covs = random_gaussians(rng, 200)
    labels = np.full(200, -1, np.int32)
    labels[:40] = 0   # "box"
    labels[40:60] = 1  # "table": stays static
    sc = GaussianScene(means=means.astype(np.float32), quats_wxyz=quats.astype(np.float32),
                       scales=scales.astype(np.float32), opacities=opac.astype(np.float32),
                       sh=np.zeros((200, 1, 3), np.float32), labels=labels,
                       label_names=("box", "table"))
    m64, c64, o64 = sc.means.astype(float), sc.covariances(), sc.opacities.astype(float)
    pts = rng.uniform(0.0, 1.0, (800, 3))
    frame = random_pose(rng)
    for frames in (None, {"box": frame}):
        f = DensityField.from_scene(sc, ["box"], object_frames=frames)
        assert f.names == ("static", "box") and f.layer("box").n == 40
        assert_matches(*f.query(pts), *brute(pts, m64, c64, o64), atol=1e-9, rtol=1e-6)
        # Move the box by a displacement D: world_from_object becomes D @ frame.
        disp = random_pose(rng, shift=0.1)
        f_moved = f.with_pose("box", disp @ f.poses[1])
        mw, cw = moved(disp, m64[:40], c64[:40])
        ref = brute(pts, np.concatenate([m64[40:], mw]), np.concatenate([c64[40:], cw]),
                    np.concatenate([o64[40:], o64[:40]]))
        assert_matches(*f_moved.query(pts), *ref, atol=1e-9, rtol=1e-6)
    with pytest.raises(FteError, match="cup"):
        DensityField.from_scene(sc, ["cup"])
