"""CPU Gaussian-splat renderer against an independent, slow, plain-numpy reference.

The reference below is written from the 3DGS forward pass (INRIA diff-gaussian-rasterization /
gsplat) without tiles, extents, sorting tricks or recurrences: every pixel visits every Gaussian in
depth order. Covariances come from scipy's quaternion conversion, SH from the published constants
(themselves checked against scipy's spherical harmonics below).
"""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import GaussianScene
from fte.scene.cameras import Camera
from fte.scene.render import available_renderers, get_renderer
from fte.scene.render import render_scene as render_scene_any
from fte.scene.render.cpu import (
    _fetch_add,
    _radix_argsort_u32,
    eval_sh_numba,
    render,
    render_scene,
)
from fte.scene.render.gsplat_backend import to_gsplat_args

H, W = 40, 56  # not multiples of 16


# ---------------------------------------------------------------------------------------------
# reference
# ---------------------------------------------------------------------------------------------
C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = [1.0925484305920792, -1.0925484305920792, 0.31539156525252005, -1.0925484305920792, 0.5462742152960396]
C3 = [-0.5900435899266435, 2.890611442640554, -0.4570457994644658, 0.3731763325901154,
      -0.4570457994644658, 1.445305721320277, -0.5900435899266435]


def ref_sh_basis(d, degree):
    """(N, (degree+1)^2) real SH basis of the 3DGS convention at unit directions d (N, 3)."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    b = [np.full_like(x, C0)]
    if degree > 0:
        b += [-C1 * y, C1 * z, -C1 * x]
    if degree > 1:
        xx, yy, zz = x * x, y * y, z * z
        b += [C2[0] * x * y, C2[1] * y * z, C2[2] * (2 * zz - xx - yy), C2[3] * x * z, C2[4] * (xx - yy)]
    if degree > 2:
        xx, yy, zz = x * x, y * y, z * z
        b += [C3[0] * y * (3 * xx - yy), C3[1] * x * y * z, C3[2] * y * (4 * zz - xx - yy),
              C3[3] * z * (2 * zz - 3 * xx - 3 * yy), C3[4] * x * (4 * zz - xx - yy),
              C3[5] * z * (xx - yy), C3[6] * x * (xx - 3 * yy)]
    return np.stack(b, axis=1)


def ref_render(means, quats, scales, opac, sh, viewmat, K, width, height, bg=(0, 0, 0),
               near=0.01, far=1e10, degree=None, antialiased=False):
    """Per-pixel front-to-back compositing over all depth-sorted Gaussians (float64, no tiles).

    ``antialiased``: gsplat's compensation, opacity * sqrt(det(cov2d) / det(cov2d + 0.3 I))."""
    means, quats, scales, opac, sh = (np.asarray(a, np.float64) for a in (means, quats, scales, opac, sh))
    viewmat, K = np.asarray(viewmat, np.float64), np.asarray(K, np.float64)
    bg = np.asarray(bg, np.float64)
    n = len(means)
    degree = int(round(np.sqrt(sh.shape[1]))) - 1 if degree is None else degree
    rgb = np.zeros((height, width, 3))
    T = np.ones((height, width))
    D = np.zeros((height, width))
    if n:
        Rv, tv = viewmat[:3, :3], viewmat[:3, 3]
        pc = means @ Rv.T + tv
        Rg = Rotation.from_quat(quats[:, [1, 2, 3, 0]]).as_matrix()  # scipy normalises
        cov = Rg @ (scales[:, :, None] ** 2 * np.transpose(Rg, (0, 2, 1)))
        covc = Rv @ cov @ Rv.T
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        tanx, tany = 0.5 * width / fx, 0.5 * height / fy
        x, y, z = pc.T
        with np.errstate(divide="ignore", invalid="ignore"):
            xc = z * np.clip(x / z, -(cx / fx + 0.3 * tanx), (width - cx) / fx + 0.3 * tanx)
            yc = z * np.clip(y / z, -(cy / fy + 0.3 * tany), (height - cy) / fy + 0.3 * tany)
            J = np.zeros((n, 2, 3))
            J[:, 0, 0] = fx / z
            J[:, 0, 2] = -fx * xc / z**2
            J[:, 1, 1] = fy / z
            J[:, 1, 2] = -fy * yc / z**2
            cov2 = J @ covc @ np.transpose(J, (0, 2, 1))
            det0 = np.linalg.det(cov2)
            cov2 = cov2 + 0.3 * np.eye(2)
            uv = np.stack([fx * x / z + cx, fy * y / z + cy], 1)
        det = cov2[:, 0, 0] * cov2[:, 1, 1] - cov2[:, 0, 1] ** 2
        ok = (z > near) & (z < far) & (det > 0)
        if antialiased:
            opac = opac * np.sqrt(np.clip(det0 / np.maximum(det, 1e-10), 0.0, None))
        campos = -Rv.T @ tv
        d = means - campos
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        k = (degree + 1) ** 2
        col = np.maximum(np.einsum("nk,nkc->nc", ref_sh_basis(d, degree), sh[:, :k]) + 0.5, 0.0)
        px, py = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        done = np.zeros((height, width), bool)
        idx = np.flatnonzero(ok)
        for g in idx[np.argsort(z[idx], kind="stable")]:
            conic = np.linalg.inv(cov2[g])
            dx, dy = px - uv[g, 0], py - uv[g, 1]
            power = -0.5 * (conic[0, 0] * dx * dx + conic[1, 1] * dy * dy) - conic[0, 1] * dx * dy
            alpha = np.minimum(0.99, opac[g] * np.exp(power))
            use = ~done & (power <= 0) & (alpha >= 1.0 / 255.0)
            test_t = T * (1 - alpha)
            stop = use & (test_t < 1e-4)
            done |= stop
            add = use & ~stop
            w = np.where(add, alpha * T, 0.0)
            rgb += w[..., None] * col[g]
            D += w * z[g]
            T = np.where(add, test_t, T)
    a = 1.0 - T
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.where(a > 0, D / a, 0.0)
    return rgb + T[..., None] * bg, a, depth


def psnr(a, b):
    mse = np.mean((np.asarray(a, np.float64) - np.asarray(b, np.float64)) ** 2)
    return np.inf if mse == 0 else 10 * np.log10(1.0 / mse)


def random_gaussians(rng, n, degree=3, centre=(0.0, 0.0, 3.0), spread=1.0, scale=(0.02, 0.25)):
    means = (np.asarray(centre) + rng.uniform(-spread, spread, (n, 3))).astype(np.float32)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    s = np.exp(rng.uniform(np.log(scale[0]), np.log(scale[1]), (n, 3))).astype(np.float32)
    o = rng.uniform(0.05, 1.0, n).astype(np.float32)
    sh = np.zeros((n, (degree + 1) ** 2, 3), np.float32)
    sh[:, 0] = rng.normal(0, 0.8, (n, 3))
    sh[:, 1:] = rng.normal(0, 0.3, (n, sh.shape[1] - 1, 3))
    return means, q, s, o, sh


def camera(eye=(0.3, -0.2, -0.5), target=(0.0, 0.0, 3.0), w=W, h=H, fov=60.0):
    return Camera.look_at(eye, target, up=(0, -1, 0), width=w, height=h, fov_y=np.deg2rad(fov))


def check(g, cam, bg=(0, 0, 0), min_psnr=45.0, **kw):
    ours = render(*g, cam.viewmat, cam.K, cam.width, cam.height, background=bg, **kw)
    ref_rgb, ref_a, ref_d = ref_render(*g, cam.viewmat, cam.K, cam.width, cam.height, bg=bg,
                                       degree=kw.get("sh_degree"), near=kw.get("near", 0.01),
                                       far=kw.get("far", 1e10), antialiased=kw.get("antialiased", False))
    assert ours.rgb.shape == (cam.height, cam.width, 3) and ours.rgb.dtype == np.float32
    assert ours.alpha.shape == ours.depth.shape == (cam.height, cam.width)
    p = psnr(ours.rgb, ref_rgb)
    assert p > min_psnr, p
    assert psnr(ours.alpha, ref_a) > min_psnr
    m = ref_a > 1e-3  # depth only where something was drawn
    assert np.allclose(ours.depth[m], ref_d[m], rtol=1e-4, atol=1e-4)
    assert np.all(ours.depth[ref_a == 0] == 0)
    return ours, (ref_rgb, ref_a, ref_d), p


# ---------------------------------------------------------------------------------------------
# tests
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed,n,degree", [(0, 150, 3), (1, 200, 0), (2, 60, 2), (3, 120, 1)])
def test_matches_reference_random(seed, n, degree):
    rng = np.random.default_rng(seed)
    g = random_gaussians(rng, n, degree)
    ours, ref, p = check(g, camera())
    assert ours.alpha.max() > 0.5  # the scene is visible
    # a second viewpoint, off-centre principal point
    cam2 = camera(eye=(-1.0, 0.5, 0.0))
    K = cam2.K.copy()
    K[0, 2] += 7.3
    K[1, 2] -= 4.1
    check(g, Camera(K=K, viewmat=cam2.viewmat, height=H, width=W))


def test_dense_saturating_scene():
    """Many opaque layers: exercises the T < 1e-4 stop and the per-tile early exit."""
    rng = np.random.default_rng(5)
    means, q, s, o, sh = random_gaussians(rng, 200, 1, spread=1.0, scale=(0.2, 0.6))
    o[:] = rng.uniform(0.9, 1.0, len(o))
    ours, ref, _ = check((means, q, s, o, sh), camera(fov=35))
    # most pixels saturate: T stopped just above 1e-4
    assert (ref[1] > 0.9998).mean() > 0.5 and ref[1].max() <= 1 - 1e-4


def test_odd_image_sizes():
    rng = np.random.default_rng(4)
    g = random_gaussians(rng, 80, 1)
    for w, h in [(1, 1), (17, 33), (31, 16), (16, 16)]:
        check(g, camera(w=w, h=h))


def test_behind_camera_and_near_plane():
    cam = Camera.from_fov(W, H, np.deg2rad(60))  # at origin, looking along +z
    one = lambda m, s: (np.array([m], np.float32), np.array([[1, 0, 0, 0]], np.float32),
                        np.full((1, 3), s, np.float32), np.array([0.9], np.float32),
                        np.full((1, 1, 3), 1.0, np.float32))
    # behind the camera: nothing drawn
    r = render(*one((0.0, 0.0, -1.0), 0.5), cam.viewmat, cam.K, W, H)
    assert r.alpha.max() == 0 and r.rgb.max() == 0
    # centre just behind the near plane but reaching in front of it: culled as the reference does
    r = render(*one((0.0, 0.0, 0.005), 0.5), cam.viewmat, cam.K, W, H)
    assert r.alpha.max() == 0
    # beyond the far plane
    r = render(*one((0.0, 0.0, 5.0), 0.5), cam.viewmat, cam.K, W, H, far=4.0)
    assert r.alpha.max() == 0
    # straddling the near plane with the centre in front, off-axis (the Jacobian clamp matters)
    for m in [(0.0, 0.0, 0.05), (0.3, -0.2, 0.05), (1.0, 0.4, 0.2)]:  # last: centre off-screen
        ours, ref, _ = check(one(m, 0.2), cam)
        assert ours.alpha.max() > 0.01


def test_offscreen_centres_with_visible_tails():
    """Centres outside the view, elongated Gaussians reaching in: culling must be conservative."""
    rng = np.random.default_rng(12)
    n = 120
    cam = Camera.from_fov(W, H, np.deg2rad(60))
    ang = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.5, 4.0, n)
    r = z * np.tan(np.deg2rad(30)) * rng.uniform(1.5, 2.5, n)  # beyond the half-height of the view
    means = np.stack([r * np.cos(ang) * W / H, r * np.sin(ang), z], 1).astype(np.float32)
    q = rng.normal(size=(n, 4)).astype(np.float32)
    s = np.stack([rng.uniform(0.3, 1.0, n) * z, rng.uniform(0.01, 0.05, n), rng.uniform(0.01, 0.05, n)], 1)
    o = rng.uniform(0.3, 1.0, n).astype(np.float32)
    sh = rng.normal(0, 0.5, (n, 4, 3)).astype(np.float32)
    ours, ref, _ = check((means, q, s.astype(np.float32), o, sh), cam)
    uv, _ = cam.project(means)
    assert not cam.in_image(uv).any() and ref[1].max() > 0.1


def test_huge_gaussian_covers_image():
    cam = camera()
    g = (np.array([[0.0, 0.0, 3.0]], np.float32), np.array([[0.9, 0.1, 0.3, -0.2]], np.float32),
         np.array([[8.0, 5.0, 6.0]], np.float32), np.array([0.7], np.float32),
         np.array([[[0.5, -0.2, 0.1]]], np.float32))
    ours, ref, _ = check(g, cam, bg=(0.1, 0.2, 0.3))
    assert ours.alpha.min() > 0.5 and ours.alpha.max() <= 0.7 + 1e-6  # covers every pixel


def test_sh_view_dependence():
    rng = np.random.default_rng(7)
    g = list(random_gaussians(rng, 40, 3, spread=0.5))
    g[1] = np.tile(np.array([[1, 0, 0, 0]], np.float32), (40, 1))
    g[3][:] = 0.95
    for deg in (1, 2, 3):
        views = []
        for eye in [(0.0, 0.0, 0.0), (1.5, 0.0, 1.0), (0.0, -1.5, 1.0)]:
            ours, _, _ = check(tuple(g), camera(eye=eye), sh_degree=deg)
            views.append(ours)
        # the same Gaussians get different colours from different viewpoints
        cols = [v.rgb[v.alpha > 0.9].mean(0) for v in views]
        assert np.abs(cols[0] - cols[1]).max() > 0.01 or np.abs(cols[0] - cols[2]).max() > 0.01
    # degree 0 of degree-3 data ignores the higher bands
    g0 = list(g)
    g0[4] = g[4][:, :1].copy()
    a = render(*g, camera().viewmat, camera().K, W, H, sh_degree=0)
    b = render(*g0, camera().viewmat, camera().K, W, H)
    assert np.array_equal(a.rgb, b.rgb)


def test_sh_basis_against_scipy():
    """Our SH kernel is the 3DGS real basis: sqrt(2) Im / Re of scipy's complex Y_l^|m| (m < 0 / > 0)."""
    from scipy.special import sph_harm_y

    rng = np.random.default_rng(0)
    d = rng.normal(size=(30, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    theta = np.arccos(d[:, 2])
    phi = np.arctan2(d[:, 1], d[:, 0])
    cols = []
    for l in range(4):
        for m in range(-l, l + 1):
            y = sph_harm_y(l, abs(m), theta, phi)
            cols.append(np.sqrt(2) * y.imag if m < 0 else (y.real if m == 0 else np.sqrt(2) * y.real))
    scipy_basis = np.stack(cols, 1)
    assert np.allclose(ref_sh_basis(d, 3), scipy_basis, atol=1e-12)
    for k in range(16):  # one-hot coefficients pick out each basis function
        sh = np.zeros((30, 16, 3), np.float32)
        sh[:, k, :] = 1.0
        out = eval_sh_numba(sh, d, 3)
        assert np.allclose(out[:, 0], scipy_basis[:, k], atol=1e-6), k


def test_background_alpha_depth():
    rng = np.random.default_rng(9)
    g = random_gaussians(rng, 30, 0, spread=0.3, scale=(0.05, 0.1))
    bg = (0.2, 0.5, 0.9)
    ours, (rr, ra, rd), _ = check(g, camera(), bg=bg)
    empty = ra == 0
    assert empty.any()
    assert np.allclose(ours.rgb[empty], bg)
    # rgb = sum w c + T bg: removing the background removes exactly T * bg
    nobg = render(*g, camera().viewmat, camera().K, W, H)
    assert np.allclose(ours.rgb - nobg.rgb, (1 - ours.alpha)[..., None] * np.array(bg), atol=1e-6)
    # depth is the expected z of what was drawn: within the scene's z range
    z = camera().to_camera(g[0])[:, 2]
    drawn = ours.alpha > 0.05
    assert ours.depth[drawn].min() > z.min() - 0.5 and ours.depth[drawn].max() < z.max() + 0.5
    u8 = ours.rgb_uint8
    assert u8.dtype == np.uint8 and np.array_equal(u8, np.round(np.clip(ours.rgb, 0, 1) * 255).astype(np.uint8))


def test_rgb_uint8_is_numpys_rounding():
    """RenderResult.rgb_uint8 (one numba pass) equals numpy's float32 clip * 255 + 0.5 cast, also at
    the rounding boundaries, out of range and at infinities; other dtypes go through numpy."""
    from fte.scene.render.cpu import RenderResult

    rng = np.random.default_rng(12)
    edges = ((np.arange(256) + 0.5) / 255).astype(np.float32)  # k + 0.5 steps: the rounding edges
    vals = np.concatenate([rng.uniform(-0.5, 1.5, 3000).astype(np.float32), edges, np.nextafter(edges, 0),
                           np.nextafter(edges, 2), np.float32([0, 1, -0.0, np.inf, -np.inf, 1e30, -1e30])])
    vals = vals[: len(vals) // 3 * 3].reshape(-1, 1, 3)
    z = np.zeros(vals.shape[:2], np.float32)
    ref = (np.clip(vals, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    np.testing.assert_array_equal(RenderResult(vals, z, z).rgb_uint8, ref)
    v64 = vals.astype(np.float64)
    np.testing.assert_array_equal(RenderResult(v64, z, z).rgb_uint8, (np.clip(v64, 0, 1) * 255 + 0.5).astype(np.uint8))
    strided = np.asfortranarray(vals)
    np.testing.assert_array_equal(RenderResult(strided, z, z).rgb_uint8, ref)


def test_empty_scene_and_transparent():
    cam = camera()
    e = (np.zeros((0, 3)), np.zeros((0, 4)), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 1, 3)))
    r = render(*e, cam.viewmat, cam.K, W, H, background=(0.3, 0.4, 0.5))
    assert np.allclose(r.rgb, (0.3, 0.4, 0.5)) and r.alpha.max() == 0 and r.depth.max() == 0
    # opacity below 1/255 never contributes
    g = (np.array([[0.0, 0.0, 3.0]]), np.array([[1.0, 0, 0, 0]]), np.full((1, 3), 0.5),
         np.array([0.003]), np.ones((1, 1, 3)))
    assert render(*g, cam.viewmat, cam.K, W, H).alpha.max() == 0


def test_render_scene_and_renderers():
    rng = np.random.default_rng(11)
    m, q, s, o, sh = random_gaussians(rng, 50, 2)
    scene = GaussianScene(means=m, quats_wxyz=q, scales=s, opacities=o, sh=sh)
    cam = camera()
    a = render_scene(scene, cam, background=(1, 1, 1))
    b = render(m, q, s, o, sh, cam.viewmat, cam.K, W, H, background=(1, 1, 1))
    assert np.array_equal(a.rgb, b.rgb)
    assert "cpu" in available_renderers()
    assert get_renderer("cpu") is render
    if "gsplat" not in available_renderers():
        assert get_renderer("auto") is render
        with pytest.raises(FteError):
            get_renderer("gsplat")
    with pytest.raises(FteError):
        get_renderer("opengl")
    c = render_scene_any(scene, cam, renderer="cpu", background=(1, 1, 1))
    assert np.array_equal(c.rgb, a.rgb)


def test_validation_errors():
    cam = camera()
    m, q, s, o, sh = random_gaussians(np.random.default_rng(0), 5, 1)
    with pytest.raises(FteError):
        render(m[:, :2], q, s, o, sh, cam.viewmat, cam.K, W, H)
    with pytest.raises(FteError):
        render(m, q, s, o[:3], sh, cam.viewmat, cam.K, W, H)
    with pytest.raises(FteError):
        render(m, q, s, o, sh[:, :3], cam.viewmat, cam.K, W, H)  # K=3 is no degree
    with pytest.raises(FteError):
        render(m, q, s, o, sh, cam.viewmat, cam.K, W, H, sh_degree=2)  # needs 9 coefficients
    with pytest.raises(FteError):
        render(m, q, s, o, sh, cam.viewmat, cam.K, 0, H)
    with pytest.raises(FteError):
        render(m, q, s, o, sh, cam.viewmat, cam.K, W, H, near=0.0)


def test_radix_argsort_stable():
    rng = np.random.default_rng(2)
    for n in [0, 1, 7, 5000, 100_000]:
        keys = rng.integers(0, 2**32, n, dtype=np.uint64).astype(np.uint32)
        keys[: n // 3] = keys[0] if n else 0  # ties
        assert np.array_equal(_radix_argsort_u32(keys, 2, np.zeros(8, np.int64)), np.argsort(keys, kind="stable"))
    depths = rng.uniform(0.01, 50, 10_000).astype(np.float32)
    assert np.array_equal(_radix_argsort_u32(depths.view(np.uint32), 2, np.zeros(8, np.int64)),
                          np.argsort(depths, kind="stable"))


def test_work_counter_hands_out_each_chunk_once():
    import numba

    @numba.njit(parallel=True)
    def grab(n, nw, hits, ctr):
        for _w in numba.prange(nw):
            while True:
                i = _fetch_add(ctr, 0, 1)
                if i >= n:
                    break
                hits[i] += 1

    hits, ctr = np.zeros(50_000, np.int64), np.zeros(1, np.int64)
    grab(len(hits), 4, hits, ctr)
    assert np.all(hits == 1) and ctr[0] == len(hits) + 4  # each worker overshoots once


def _cpu_render_conventions():
    """What a CPU render of one point-like Gaussian shows, in gsplat's terms.

    The Gaussian (scale 1 um, so its own 2D footprint is ~1e-9 px^2) sits where the pinhole model
    projects it onto the centre of an off-axis pixel. Its alpha falls off over the neighbouring
    pixel (1 px away) as ``o exp(-1 / (2 eps2d))``: that gives the dilation ``eps2d``. The peak
    alpha is the opacity itself when the dilation is not compensated ("classic"; "antialiased"
    would scale it by ``sqrt(det S / det(S + eps2d I))``, about 1e-8 here). The depth there is
    ``z`` if depth is the expected (alpha-normalised) depth ("RGB+ED"), ``o z`` if accumulated.
    """
    w, h, z, o = 21, 17, 2.0, 0.5
    cam = Camera.from_fov(w, h, np.deg2rad(50))  # at the origin, looking along +z
    row, col = 12, 4
    K = cam.K
    x = (col + 0.5 - K[0, 2]) * z / K[0, 0]
    y = (row + 0.5 - K[1, 2]) * z / K[1, 1]
    g = (np.array([[x, y, z]], np.float32), np.array([[1, 0, 0, 0]], np.float32), np.full((1, 3), 1e-6, np.float32),
         np.array([o], np.float32), np.full((1, 1, 3), 0.5, np.float32))
    r = render(*g, cam.viewmat, cam.K, w, h)
    a = r.alpha.astype(np.float64)
    peak = np.unravel_index(np.argmax(a), a.shape)
    side = [a[row, col - 1], a[row, col + 1], a[row - 1, col], a[row + 1, col]]
    eps2d = float(-0.5 / np.log(np.mean(side) / a[row, col]))
    return {
        "eps2d": eps2d,
        "camera_model": "pinhole" if peak == (row, col) and np.ptp(side) < 1e-6 else "other",
        "rasterize_mode": "classic" if abs(a[row, col] - o) < 1e-6 else "antialiased",
        "render_mode": "RGB+ED" if abs(r.depth[row, col] - z) < 1e-5 else "RGB+D",
    }


def test_gsplat_args():
    rng = np.random.default_rng(0)
    m, q, s, o, sh = random_gaussians(rng, 12, 3)
    cam = camera()
    kw = to_gsplat_args(m, q, s, o, sh, cam.viewmat, cam.K, W, H, background=(0.1, 0.2, 0.3),
                        near=0.05, far=20.0, sh_degree=2)
    assert kw["means"].shape == (12, 3) and kw["quats"].shape == (12, 4) and kw["scales"].shape == (12, 3)
    assert kw["opacities"].shape == (12,) and kw["colors"].shape == (12, 16, 3)
    assert kw["viewmats"].shape == (1, 4, 4) and kw["Ks"].shape == (1, 3, 3)
    assert kw["backgrounds"].shape == (1, 3) and kw["sh_degree"] == 2
    assert np.allclose(kw["viewmats"][0], cam.viewmat) and np.allclose(kw["quats"], q)
    assert (kw["width"], kw["height"], kw["near_plane"], kw["far_plane"]) == (W, H, 0.05, 20.0)
    # The conventions gsplat is asked for are the ones the CPU renderer is measured to follow.
    conv = _cpu_render_conventions()
    assert kw["eps2d"] == pytest.approx(conv["eps2d"], rel=1e-4)
    assert kw["render_mode"] == conv["render_mode"] and kw["rasterize_mode"] == conv["rasterize_mode"]
    assert kw["camera_model"] == conv["camera_model"]
    assert kw["packed"] is False  # the backend reads gsplat's unpacked [C, H, W, ...] outputs
    assert all(v.dtype == np.float32 for v in kw.values() if isinstance(v, np.ndarray))


def test_gsplat_args_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    m, q, s, o, sh = random_gaussians(rng, 12, 3)
    cam = camera()
    kt = to_gsplat_args(m, q, s, o, sh, cam.viewmat, cam.K, W, H, torch_module=torch, device="cpu")
    assert isinstance(kt["means"], torch.Tensor) and tuple(kt["viewmats"].shape) == (1, 4, 4)
    assert kt["sh_degree"] == 3


# ---------------------------------------------------------------------------------------------
# renderer fidelity (issue 10 C): long thin Gaussians, far plane, antialiased mode
# ---------------------------------------------------------------------------------------------
def _needle(length_px, angle_deg, z=2.0, f=100.0, opacity=0.9, thin=1e-5):
    """One Gaussian seen as a needle of ``length_px`` (its 3-sigma length is ``length_px`` px)
    in the image plane at ``angle_deg`` from the x axis, at depth ``z`` in front of a camera at the
    origin with focal length ``f`` px."""
    a = np.deg2rad(angle_deg)
    q_xyzw = Rotation.from_euler("z", a).as_quat()
    sigma = (length_px / 6.0) * z / f  # m
    return (np.array([[0.0, 0.0, z]], np.float32), q_xyzw[[3, 0, 1, 2]][None].astype(np.float32),
            np.array([[sigma, thin, thin]], np.float32), np.array([opacity], np.float32),
            np.array([[[0.9, -0.4, 0.2]]], np.float32))


@pytest.mark.parametrize("length,angle,tol", [(64, -30.0, 1e-5), (140, -30.0, 1e-5), (140, 17.0, 1e-5),
                                              (300, 60.0, 2e-4)])
def test_long_thin_needle_matches_per_pixel_reference(length, angle, tol):
    """A 64 px needle at -30 deg (and longer ones): the box spans many tiles and the exponent at
    the tile corners far from the needle's axis is below exp's range; every pixel must still
    match the per-pixel reference (this lost whole tiles before: alpha off by up to 0.27). The
    300 px needle's tolerance is the float32 conic's (the exponent is a difference of terms
    ~1e5 there; gsplat's float32 kernels have the same)."""
    w, h = 160, 112
    g = _needle(length, angle)
    # the needle's position against the 16 px tile grid decides which corners underflow
    for ox in np.arange(0.0, 16.0, 2.0):
        for oy in (0.0, 5.3, 11.1):
            k = np.array([[100.0, 0, w / 2 + ox], [0, 100.0, h / 2 + oy], [0, 0, 1]])
            cam = Camera(K=k, viewmat=np.eye(4), height=h, width=w)
            ours = render(*g, cam.viewmat, cam.K, w, h)
            ref_rgb, ref_a, _ = ref_render(*g, cam.viewmat, cam.K, w, h)
            assert ref_a.max() > 0.8 and (ref_a > 1e-3).sum() > length  # a long visible needle
            assert np.abs(ours.alpha - ref_a).max() < tol, (ox, oy)
            assert np.abs(ours.rgb - ref_rgb).max() < tol, (ox, oy)


def test_far_plane_default_is_gsplats():
    from fte.scene.render.cpu import FAR_PLANE

    assert FAR_PLANE == 1e10
    cam = Camera.from_fov(W, H, np.deg2rad(60))
    far = (np.array([[0.0, 0.0, 500.0]], np.float32), np.array([[1, 0, 0, 0]], np.float32),
           np.full((1, 3), 40.0, np.float32), np.array([0.9], np.float32), np.full((1, 1, 3), 1.0, np.float32))
    assert render(*far, cam.viewmat, cam.K, W, H).alpha.max() > 0.5  # 500 m away: drawn
    a = to_gsplat_args(*far, cam.viewmat, cam.K, W, H)
    assert a["far_plane"] == 1e10 and a["near_plane"] == 0.01


def test_antialiased_matches_compensation_formula():
    """rasterize_mode="antialiased": opacity * sqrt(det(S) / det(S + 0.3 I)) (gsplat's formula)."""
    rng = np.random.default_rng(21)
    g = random_gaussians(rng, 120, 2, scale=(0.002, 0.05))  # small ones: compensation far from 1
    cam = camera()
    ours, _, _ = check(g, cam, antialiased=True)
    plain = render(*g, cam.viewmat, cam.K, W, H)
    assert np.abs(ours.alpha - plain.alpha).max() > 0.05  # it changes the image
    # a single Gaussian's peak: the closed form at its centre pixel
    cam1 = Camera(K=np.array([[100.0, 0, 8.5], [0, 100.0, 8.5], [0, 0, 1]]), viewmat=np.eye(4), height=17, width=17)
    s = 0.004  # 0.2 px at z = 2: S = 0.04 I px^2
    one = (np.array([[0.0, 0.0, 2.0]], np.float32), np.array([[1, 0, 0, 0]], np.float32),
           np.full((1, 3), s, np.float32), np.array([0.8], np.float32), np.zeros((1, 1, 3), np.float32))
    r = render(*one, cam1.viewmat, cam1.K, 17, 17, antialiased=True)
    s2 = (100.0 * s / 2.0) ** 2
    assert np.isclose(r.alpha[8, 8], 0.8 * np.sqrt(s2 * s2 / (s2 + 0.3) ** 2), rtol=1e-5)
    assert to_gsplat_args(*one, cam1.viewmat, cam1.K, 17, 17, antialiased=True)["rasterize_mode"] == "antialiased"
    assert to_gsplat_args(*one, cam1.viewmat, cam1.K, 17, 17)["rasterize_mode"] == "classic"
    # the scene's flag is the default of render_scene
    sc = GaussianScene(*one, antialiased=True)
    assert np.array_equal(render_scene(sc, cam1).alpha, r.alpha)
    assert np.array_equal(render_scene_any(sc, cam1, renderer="cpu").alpha, r.alpha)
    assert GaussianScene.concat([sc, GaussianScene(*one)]).antialiased
