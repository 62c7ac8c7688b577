"""Sim(3) transforms of points and Gaussian scenes, and upright/size normalisation of captures.

Uses plant.splat (../shared/data, or the copy in src/fte/examples/assets): "Houseplant" by Marcel Padilla, from marcelpadilla/splats
(data/plant/plant.splat), licensed CC-BY-4.0.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.gaussians import GaussianScene
from fte.io.splat import read_splat
from fte.scene.transform import Sim3, normalize_capture, transform_scene
from fte.sh import eval_sh

# The shared data copy, else the copy shipped with the package (same bytes; CI may lack ../shared).
_SHARED = Path(__file__).resolve().parents[2] / "shared" / "data" / "plant.splat"
_PACKAGED = Path(__file__).resolve().parents[1] / "src" / "fte" / "examples" / "assets" / "plant.splat"
PLANT = _SHARED if _SHARED.exists() else _PACKAGED


def _random_scene(rng, n=64, degree=3):
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return GaussianScene(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        quats_wxyz=q.astype(np.float32),
        scales=np.exp(rng.uniform(-5, -1, size=(n, 3))).astype(np.float32),
        opacities=rng.uniform(0.05, 1.0, size=n).astype(np.float32),
        sh=rng.normal(scale=0.3, size=(n, (degree + 1) ** 2, 3)).astype(np.float32),
        labels=rng.integers(-1, 2, size=n).astype(np.int32),
        label_names=("a", "b"),
    )


def _sim(seed=0, scale=1.7):
    r = Rotation.random(random_state=seed).as_matrix()
    return Sim3(scale, r, np.array([0.3, -1.2, 2.0]))


def test_sim3_apply_matrix_inverse_compose():
    rng = np.random.default_rng(0)
    a, b = _sim(1, 1.7), _sim(2, 0.4)
    p = rng.normal(size=(20, 3))
    np.testing.assert_allclose(a.apply(p), 1.7 * p @ a.rotation.T + a.translation, atol=1e-12)
    hom = np.c_[p, np.ones(len(p))] @ a.matrix().T
    np.testing.assert_allclose(hom[:, :3], a.apply(p), atol=1e-12)
    np.testing.assert_allclose(a.inverse().apply(a.apply(p)), p, atol=1e-12)
    np.testing.assert_allclose(a.compose(b).apply(p), a.apply(b.apply(p)), atol=1e-12)
    np.testing.assert_allclose(a.compose(b).matrix(), a.matrix() @ b.matrix(), atol=1e-12)
    c = Sim3.from_matrix(a.matrix())
    assert abs(c.scale - a.scale) < 1e-12
    np.testing.assert_allclose(c.rotation, a.rotation, atol=1e-12)
    np.testing.assert_allclose(c.translation, a.translation, atol=1e-12)
    np.testing.assert_allclose(a.apply_vectors(p), 1.7 * p @ a.rotation.T, atol=1e-12)


def test_sim3_dict_round_trip_is_json():
    a = _sim(3, 2.5)
    d = json.loads(json.dumps(a.to_dict()))
    b = Sim3.from_dict(d)
    np.testing.assert_allclose(b.matrix(), a.matrix(), atol=1e-12)
    # quaternion-only form
    q = Sim3.from_dict({"scale": 2.5, "quat_xyzw": d["quat_xyzw"], "translation_m": d["translation_m"]})
    np.testing.assert_allclose(q.matrix(), a.matrix(), atol=1e-12)
    assert Sim3.from_dict({}).scale == 1.0


def test_sim3_rejects_bad_input():
    with pytest.raises(FteError, match="scale"):
        Sim3(0.0)
    with pytest.raises(FteError, match="scale"):
        Sim3(float("nan"))
    with pytest.raises(FteError, match="rotation"):
        Sim3(1.0, np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(FteError, match="rotation"):
        Sim3(1.0, np.ones((3, 3)))
    with pytest.raises(FteError, match="translation"):
        Sim3(1.0, None, [1.0, 2.0])
    with pytest.raises(FteError, match="det"):
        Sim3.from_matrix(np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(FteError, match="last row"):
        m = np.eye(4)
        m[3, 0] = 1
        Sim3.from_matrix(m)
    with pytest.raises(FteError, match="quat_xyzw"):
        Sim3.from_dict({"quat_xyzw": [0, 0, 0, 0]})
    with pytest.raises(FteError):
        Sim3.from_dict({"rotation_matrix": "nope"})


def test_sim3_is_immutable():
    a = _sim()
    with pytest.raises(ValueError):
        a.rotation[0, 0] = 5.0
    with pytest.raises(AttributeError):
        a.scale = 3.0  # type: ignore[misc]


def test_transform_scene_covariances_means_and_colours():
    rng = np.random.default_rng(4)
    scene = _random_scene(rng)
    sim = _sim(5, 1.7)
    out = transform_scene(scene, sim)
    r, s = sim.rotation, sim.scale
    np.testing.assert_allclose(out.means, s * scene.means.astype(float) @ r.T + sim.translation, atol=1e-5)
    np.testing.assert_allclose(out.covariances(), s ** 2 * np.einsum("ij,njk,lk->nil", r, scene.covariances(), r),
                               rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(out.scales, s * scene.scales, rtol=1e-6)
    np.testing.assert_array_equal(out.opacities, scene.opacities)
    np.testing.assert_array_equal(out.labels, scene.labels)
    assert out.label_names == scene.label_names
    np.testing.assert_allclose(np.linalg.norm(out.quats_wxyz, axis=1), 1.0, atol=1e-6)
    d = rng.normal(size=(scene.n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(eval_sh(out.sh, d @ r.T), eval_sh(scene.sh, d), atol=1e-5)
    frozen = transform_scene(scene, sim, rotate_sh=False)
    np.testing.assert_array_equal(frozen.sh, scene.sh)
    for a in (out.means, out.quats_wxyz, out.scales, out.sh):
        assert a.dtype == np.float32


def test_transform_scene_orientations_are_scipys_composition():
    """The orientations are those of scipy's ``Rotation.from_matrix(R) * Rotation.from_quat(q)`` (the
    implementation before the numpy one), float32 value for value, for unnormalised inputs too."""
    rng = np.random.default_rng(9)
    scene = _random_scene(rng)
    q = (scene.quats_wxyz * rng.uniform(0.2, 3.0, (scene.n, 1))).astype(np.float32)
    scene = GaussianScene(scene.means, q, scene.scales, scene.opacities, scene.sh)
    for k in range(20):
        sim = _sim(100 + k, 1.0)
        ref = Rotation.from_matrix(sim.rotation) * Rotation.from_quat(q[:, [1, 2, 3, 0]].astype(np.float64))
        np.testing.assert_array_equal(transform_scene(scene, sim).quats_wxyz,
                                      ref.as_quat()[:, [3, 0, 1, 2]].astype(np.float32))
    q[3] = 0.0
    with pytest.raises(FteError, match="quats_wxyz"):
        transform_scene(GaussianScene(scene.means, q, scene.scales, scene.opacities, scene.sh), _sim(1, 1.0))


def test_transform_scene_inverse_round_trip():
    rng = np.random.default_rng(6)
    scene = _random_scene(rng, degree=2)
    sim = _sim(7, 0.3)
    back = transform_scene(transform_scene(scene, sim), sim.inverse())
    np.testing.assert_allclose(back.means, scene.means, atol=1e-5)
    np.testing.assert_allclose(back.covariances(), scene.covariances(), atol=1e-7, rtol=1e-4)
    np.testing.assert_allclose(back.sh, scene.sh, atol=1e-5)


def test_normalize_capture_ignores_floaters():
    rng = np.random.default_rng(8)
    n = 5000
    body = rng.uniform([-0.1, -2.0, -0.1], [0.1, 0.0, 0.1], size=(n, 3))  # 2 units tall along -y
    floaters = rng.uniform(-50, 50, size=(20, 3))
    means = np.r_[body, floaters].astype(np.float32)
    opac = np.r_[np.full(n, 0.9), np.full(20, 0.9)].astype(np.float32)
    m = len(means)
    scene = GaussianScene(means=means, quats_wxyz=np.tile([1, 0, 0, 0], (m, 1)).astype(np.float32),
                          scales=np.full((m, 3), 0.01, np.float32), opacities=opac,
                          sh=np.zeros((m, 1, 3), np.float32))
    sim, out = normalize_capture(scene, up=(0, -1, 0), target_height_m=0.5, quantile=0.01)
    z = out.means[:n, 2]
    assert abs((np.quantile(z, 0.99) - np.quantile(z, 0.01)) - 0.5) < 0.02
    assert abs(np.quantile(z, 0.01)) < 0.01
    np.testing.assert_allclose(sim.rotation @ [0, -1, 0], [0, 0, 1], atol=1e-12)


def test_normalize_capture_errors():
    scene = GaussianScene(means=np.zeros((0, 3), np.float32), quats_wxyz=np.zeros((0, 4), np.float32),
                          scales=np.zeros((0, 3), np.float32), opacities=np.zeros(0, np.float32),
                          sh=np.zeros((0, 1, 3), np.float32))
    with pytest.raises(FteError, match="no Gaussians"):
        normalize_capture(scene)
    with pytest.raises(FteError, match="up"):
        normalize_capture(scene, up=(0, 0, 0))
    with pytest.raises(FteError, match="quantile"):
        normalize_capture(scene, quantile=0.7)


@pytest.mark.skipif(not PLANT.exists(), reason="shared plant.splat not available")
def test_normalize_capture_plant_upright_and_sized():
    plant = read_splat(PLANT)
    sim, out = normalize_capture(plant, up=(0, -1, 0), target_height_m=0.3, base_at_origin=True,
                                 opacity_min=0.1, quantile=0.01)
    np.testing.assert_allclose(sim.rotation @ [0, -1, 0], [0, 0, 1], atol=1e-12)  # capture up -> +z
    solid = out.means[out.opacities >= 0.1].astype(np.float64)
    lo, hi = np.quantile(solid, [0.01, 0.99], axis=0)
    assert abs((hi[2] - lo[2]) - 0.3) < 1e-4
    assert abs(lo[2]) < 1e-4  # base on z = 0
    assert np.all(np.abs(0.5 * (lo[:2] + hi[:2])) < 1e-4)  # centred over the origin
    assert 0.1 < hi[0] - lo[0] < 0.3 and 0.1 < hi[1] - lo[1] < 0.3  # a plausible plant footprint
    np.testing.assert_allclose(out.means, sim.apply(plant.means), atol=1e-5)
