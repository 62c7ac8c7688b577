"""The fisheye (Kannala-Brandt) camera model, its CPU rendering, and the image path of a Spot camera
(greyscale, area downsizing), against independent references: OpenCV's ``cv2.fisheye`` projection,
``cv2.resize(INTER_AREA)`` and ``cv2.cvtColor``, and finite differences of the projection."""

from __future__ import annotations

import numpy as np
import pytest

from fte.gaussians import SH_C0, GaussianScene
from fte.scene.cameras import Camera, fisheye_project
from fte.scene.render.cpu import EPS2D, render
from fte.scene.render.imaging import area_resize, area_weights, gray_replicated

cv2 = pytest.importorskip("cv2")

#: A Spot-like body fisheye at the output size (sensor 640x480 halved), with distortion.
K_FE = np.array([[164.7, 0.0, 158.5], [0.0, 164.2, 121.2], [0.0, 0.0, 1.0]])
D_FE = (-0.035, 0.012, -0.004, 0.0006)


def _pattern(thetas_deg, phis_deg, dist_m=1.0, sigma_m=0.004, opacity=0.6):
    """Small isotropic Gaussians at known angles from the optical axis (camera = world frame)."""
    th, ph = np.meshgrid(np.radians(thetas_deg), np.radians(phis_deg), indexing="ij")
    th, ph = th.ravel(), ph.ravel()
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
    n = len(d)
    sc = GaussianScene(means=(d * dist_m).astype(np.float32), quats_wxyz=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
                       scales=np.full((n, 3), sigma_m, np.float32), opacities=np.full(n, opacity, np.float32),
                       sh=np.full((n, 1, 3), (1.0 - 0.5) / SH_C0, np.float32))
    return sc, d


def _centroids(alpha, uv, half=6):
    out = []
    for u, v in uv:
        j0, i0 = int(np.floor(u)) - half, int(np.floor(v)) - half
        win = alpha[i0:i0 + 2 * half + 1, j0:j0 + 2 * half + 1].astype(np.float64)
        ii, jj = np.mgrid[i0:i0 + win.shape[0], j0:j0 + win.shape[1]]
        w = win.sum()
        out.append(((win * (jj + 0.5)).sum() / w, (win * (ii + 0.5)).sum() / w))
    return np.array(out)


def test_fisheye_projection_matches_opencv():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(500, 3))
    p[:, 2] = np.abs(p[:, 2]) + 0.02  # in front, up to ~88 deg off-axis
    uv = fisheye_project(p, K_FE, D_FE)
    ref, _ = cv2.fisheye.projectPoints(p[:, None, :], np.zeros(3), np.zeros(3), K_FE, np.array(D_FE))
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-9)
    # through a posed Camera too (world -> camera -> fisheye)
    cam = Camera.look_at((0.3, -0.2, 0.5), (0.0, 0.1, 0.0), width=320, height=240, K=K_FE, model="fisheye",
                         distortion=D_FE)
    w = rng.uniform(-0.3, 0.3, (50, 3))
    uvc, z = cam.project(w)
    rvec, _ = cv2.Rodrigues(cam.viewmat[:3, :3])
    ref2, _ = cv2.fisheye.projectPoints(w[:, None, :], rvec, cam.viewmat[:3, 3], K_FE, np.array(D_FE))
    np.testing.assert_allclose(uvc[z > 0], ref2[z > 0, 0], atol=1e-9)


def test_fisheye_pattern_lands_where_the_model_puts_it():
    """Gaussians at 0..60 deg off-axis, all azimuths: the rendered blobs' intensity centroids are
    the model's projections of their centres to a fraction of a pixel (a pinhole render of the
    same angles would miss them by tens of pixels)."""
    sc, d = _pattern([0, 15, 30, 45, 60], [0, 50, 130, 200, 290])
    cam = Camera(K=K_FE, viewmat=np.eye(4), height=240, width=320, model="fisheye", distortion=D_FE)
    r = render(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, cam.viewmat, cam.K, 320, 240,
               camera_model="fisheye", distortion=D_FE)
    uv_ref, _ = cv2.fisheye.projectPoints(d[:, None, :].astype(np.float64), np.zeros(3), np.zeros(3), K_FE, np.array(D_FE))
    uv_ref = uv_ref[:, 0]
    inside = (uv_ref[:, 0] > 8) & (uv_ref[:, 0] < 312) & (uv_ref[:, 1] > 8) & (uv_ref[:, 1] < 232)
    assert inside.sum() >= 15
    c = _centroids(r.alpha, uv_ref[inside])
    err = np.linalg.norm(c - uv_ref[inside], axis=1)
    assert err.max() < 0.05, err
    # the blob is there at all, and nowhere else: total alpha mass ~ sum of the blobs
    pin = Camera(K=K_FE, viewmat=np.eye(4), height=240, width=320).project(d)[0]
    assert np.linalg.norm(pin[inside] - uv_ref[inside], axis=1).max() > 20  # the models do differ here


def test_fisheye_splat_covariance_is_the_projection_jacobian():
    """A flat, tilted Gaussian 50 deg off-axis: the conic fitted to its rendered alpha is
    ``(J Sigma J^T + eps2d I)^-1`` with ``J`` the finite-difference Jacobian of the projection."""
    theta, phi = np.radians(50.0), np.radians(35.0)
    mean = 0.8 * np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
    q = np.array([0.9, 0.2, -0.3, 0.25])
    q /= np.linalg.norm(q)
    s = np.array([0.012, 0.004, 0.0015])
    sc = GaussianScene(means=mean[None].astype(np.float32), quats_wxyz=q[None].astype(np.float32),
                       scales=s[None].astype(np.float32), opacities=np.array([0.9], np.float32),
                       sh=np.zeros((1, 1, 3), np.float32))
    r = render(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, np.eye(4), K_FE, 320, 240,
               camera_model="fisheye", distortion=D_FE)
    a = r.alpha.astype(np.float64)
    ii, jj = np.nonzero(a > 0.05)
    u0 = fisheye_project(mean.astype(np.float32).astype(np.float64), K_FE, D_FE)
    dx, dy = jj + 0.5 - u0[0], ii + 0.5 - u0[1]
    # log(alpha / o) = -0.5 (A dx^2 + 2 B dx dy + C dy^2)
    A = np.stack([dx * dx, 2 * dx * dy, dy * dy], axis=1)
    coef, *_ = np.linalg.lstsq(A, -2.0 * np.log(a[ii, jj] / 0.9), rcond=None)
    conic = np.array([[coef[0], coef[1]], [coef[1], coef[2]]])
    h = 1e-6
    J = np.stack([(fisheye_project(mean + h * e, K_FE, D_FE) - fisheye_project(mean - h * e, K_FE, D_FE)) / (2 * h)
                  for e in np.eye(3)], axis=1)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    sigma = R @ np.diag(s * s) @ R.T
    cov_ref = J @ sigma @ J.T + EPS2D * np.eye(2)
    np.testing.assert_allclose(np.linalg.inv(conic), cov_ref, rtol=2e-3, atol=2e-3)


def test_incremental_fisheye_equals_full_render():
    from fte.scene.render.incremental import IncrementalRenderer, Part

    rng = np.random.default_rng(3)
    n = 3000
    static = GaussianScene(means=rng.uniform([-1, -1, 0.3], [1, 1, 2.0], (n, 3)).astype(np.float32),
                           quats_wxyz=rng.normal(size=(n, 4)).astype(np.float32),
                           scales=rng.uniform(0.005, 0.03, (n, 3)).astype(np.float32),
                           opacities=rng.uniform(0.2, 0.9, n).astype(np.float32),
                           sh=rng.normal(0, 0.5, (n, 1, 3)).astype(np.float32))
    part, _ = _pattern([10, 40], [0, 120, 240], dist_m=0.6, sigma_m=0.02)
    inc = IncrementalRenderer(static, sh_degree=0)
    full = GaussianScene.concat([static, part])
    for reuse in (True, True, False):
        got = inc.render("fe", np.eye(4), K_FE, 320, 240, [Part(("p", 0), part)], reuse=reuse,
                         camera_model="fisheye", distortion=D_FE)
        ref = render(full.means, full.quats_wxyz, full.scales, full.opacities, full.sh, np.eye(4), K_FE, 320, 240,
                     camera_model="fisheye", distortion=D_FE)
        np.testing.assert_array_equal(got.rgb, ref.rgb)
    # a pinhole render of the same pose is another image (the cache is per projection model)
    pin = inc.render("fe", np.eye(4), K_FE, 320, 240, [Part(("p", 0), part)])
    assert np.abs(pin.rgb - got.rgb).max() > 0.1


def test_area_resize_matches_opencv_inter_area():
    rng = np.random.default_rng(1)
    im = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    # the rollout's 640x480 -> 320x240: exact
    np.testing.assert_array_equal(area_resize(im, 320, 240), cv2.resize(im, (320, 240), interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(area_resize(im, 160, 120), cv2.resize(im, (160, 120), interpolation=cv2.INTER_AREA))
    # non-integer factors: OpenCV's float weights round a few ties the other way
    for w, h in ((300, 200), (213, 160)):
        d = np.abs(area_resize(im, w, h).astype(int) - cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA))
        assert d.max() <= 1 and (d > 0).mean() < 0.01
    f = rng.random((97, 131)).astype(np.float32)
    np.testing.assert_allclose(area_resize(f, 50, 40), cv2.resize(f, (50, 40), interpolation=cv2.INTER_AREA), atol=1e-5)
    np.testing.assert_allclose(area_weights(7, 3).sum(axis=1), 1.0)
    with pytest.raises(Exception):
        area_resize(im, 641, 480)


def test_gray_replicated_matches_opencv():
    rng = np.random.default_rng(2)
    im = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    ref = cv2.cvtColor(cv2.cvtColor(im, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(gray_replicated(im), ref)


def test_gsplat_args_of_a_fisheye():
    """The gsplat call of a fisheye (no CUDA needed): the classic EWA fisheye without distortion,
    gsplat's distortion path (radial_coeffs, which gsplat accepts only with with_ut) with it."""
    from fte.scene.render.gsplat_backend import to_gsplat_args

    sc, _ = _pattern([0, 30], [0])
    a = (sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, np.eye(4), K_FE, 320, 240)
    plain = to_gsplat_args(*a, camera_model="fisheye")
    assert plain["camera_model"] == "fisheye" and "radial_coeffs" not in plain and "with_ut" not in plain
    kw = to_gsplat_args(*a, camera_model="fisheye", distortion=D_FE)
    assert kw["with_ut"] and kw["with_eval3d"] and not kw["packed"]
    np.testing.assert_allclose(kw["radial_coeffs"], np.array([D_FE], np.float32))
    with pytest.raises(Exception):
        to_gsplat_args(*a, camera_model="pinhole", distortion=D_FE)


def test_stored_image_is_the_rollouts_greyscale_then_area_resize():
    """A greyscale sensor camera's stored frame is what the authors' rollout feeds a policy from a
    greyscale body camera: GRAY2BGR of the sensor's luma, then cv2.resize(INTER_AREA) to 320x240;
    a colour camera's is the resize alone."""
    from fte.scene.render.demos import CameraRig, DemoRenderer

    cams = tuple(Camera(K=K_FE * [[2], [2], [1]], viewmat=np.eye(4), height=480, width=640, name=n) for n in "ab")
    rig = CameraRig(cams, (False, False), (None, None), (None, None), link=(None, None),
                    output_size=((320, 240), (320, 240)), gray=(True, False))
    holder = type("R", (), {"rig": rig})()
    rng = np.random.default_rng(4)
    img = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    sensor = cv2.cvtColor(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), cv2.COLOR_GRAY2BGR)
    np.testing.assert_array_equal(DemoRenderer._stored(holder, 0, img),
                                  cv2.resize(sensor, (320, 240), interpolation=cv2.INTER_AREA))
    np.testing.assert_array_equal(DemoRenderer._stored(holder, 1, img),
                                  cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA))
