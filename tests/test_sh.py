"""Spherical harmonics: the 3DGS basis and rotating coefficients with their Gaussians."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.sh import eval_sh, rotate_sh, sh_band_matrices, sh_basis


def _unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_eval_sh_degree0_is_dc_colour():
    sh = np.array([[[0.2, -0.4, 1.0]]])
    c0 = 1.0 / (2.0 * np.sqrt(np.pi))
    out = eval_sh(sh, np.array([[0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(out, 0.5 + c0 * sh[:, 0], atol=1e-15)


def test_eval_sh_degree1_against_hand_formula():
    # Independent: real Y_1 = sqrt(3/(4 pi)) * (y, z, x); the 3DGS basis puts minus signs on
    # the y and x terms: colour = 0.5 + C0 c0 - C1 y c1 + C1 z c2 - C1 x c3.
    c0 = 0.5 / np.sqrt(np.pi)
    c1 = np.sqrt(3.0 / (4.0 * np.pi))
    coeffs = np.array([[0.1, 0.2, 0.3], [0.5, -0.1, 0.0], [-0.3, 0.7, 0.2], [0.9, 0.4, -0.6]])
    dirs = [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1), tuple(np.array([1.0, -2.0, 2.0]) / 3.0)]
    for d in dirs:
        x, y, z = d
        expected = 0.5 + c0 * coeffs[0] - c1 * y * coeffs[1] + c1 * z * coeffs[2] - c1 * x * coeffs[3]
        got = eval_sh(coeffs[None], np.array([d], dtype=float))[0]
        np.testing.assert_allclose(got, expected, atol=1e-14)


def test_basis_magnitudes_match_closed_forms():
    # |Y| at chosen directions vs textbook real-SH normalisations (signs are 3DGS's own).
    pi = np.pi
    s = 1.0 / np.sqrt(2.0)
    cases = [  # (k, direction, |value|)
        (4, (s, s, 0), 0.5 * np.sqrt(15 / pi) * 0.5),          # xy
        (5, (0, s, s), 0.5 * np.sqrt(15 / pi) * 0.5),          # yz
        (6, (0, 0, 1), 0.25 * np.sqrt(5 / pi) * 2),            # 2zz - xx - yy
        (7, (s, 0, s), 0.5 * np.sqrt(15 / pi) * 0.5),          # xz
        (8, (1, 0, 0), 0.25 * np.sqrt(15 / pi)),               # xx - yy
        (9, (0, 1, 0), 0.25 * np.sqrt(35 / (2 * pi))),         # y(3xx - yy)
        (10, tuple(np.ones(3) / np.sqrt(3)), 0.5 * np.sqrt(105 / pi) / 3 ** 1.5),  # xyz
        (11, (0, 1, 0), 0.25 * np.sqrt(21 / (2 * pi))),        # y(4zz - xx - yy)
        (12, (0, 0, 1), 0.25 * np.sqrt(7 / pi) * 2),           # z(2zz - 3xx - 3yy)
        (13, (1, 0, 0), 0.25 * np.sqrt(21 / (2 * pi))),        # x(4zz - xx - yy)
        (14, (s, 0, s), 0.25 * np.sqrt(105 / pi) * s * 0.5),   # z(xx - yy)
        (15, (1, 0, 0), 0.25 * np.sqrt(35 / (2 * pi))),        # x(xx - 3yy)
    ]
    for k, d, mag in cases:
        assert abs(abs(sh_basis(np.array(d, dtype=float), 3)[k]) - mag) < 1e-12, k


def test_basis_is_orthonormal_under_quadrature():
    # Gauss-Legendre in cos(theta) x uniform phi integrates these degree <= 6 products exactly.
    u, w = np.polynomial.legendre.leggauss(8)
    phi = np.arange(16) * 2 * np.pi / 16
    ct, ph = np.meshgrid(u, phi, indexing="ij")
    st = np.sqrt(1 - ct ** 2)
    d = np.stack([st * np.cos(ph), st * np.sin(ph), ct], axis=-1).reshape(-1, 3)
    wts = (w[:, None] * np.full(16, 2 * np.pi / 16)[None, :]).reshape(-1)
    y = sh_basis(d, 3)
    gram = np.einsum("m,mi,mj->ij", wts, y, y)
    np.testing.assert_allclose(gram, np.eye(16), atol=1e-12)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_rotate_sh_one_rotation_preserves_appearance(degree):
    rng = np.random.default_rng(degree)
    k = (degree + 1) ** 2
    for seed in range(5):
        r = Rotation.random(random_state=seed + 10 * degree).as_matrix()
        sh = rng.normal(size=(200, k, 3))
        d = _unit(rng, 200)
        out = rotate_sh(sh, r)
        np.testing.assert_allclose(eval_sh(out, d @ r.T), eval_sh(sh, d), atol=1e-10)
        np.testing.assert_array_equal(out[:, 0], sh[:, 0])


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_rotate_sh_per_gaussian_rotations_float32(degree):
    rng = np.random.default_rng(100 + degree)
    k = (degree + 1) ** 2
    n = 300
    rs = Rotation.random(n, random_state=degree).as_matrix()
    sh = rng.normal(size=(n, k, 3)).astype(np.float32)
    d = _unit(rng, n)
    out = rotate_sh(sh, rs)
    assert out.dtype == np.float32 and out.shape == sh.shape
    np.testing.assert_allclose(eval_sh(out, np.einsum("nij,nj->ni", rs, d)), eval_sh(sh, d), atol=1e-5)


def test_rotate_sh_quarter_turn_about_z_degree1_by_hand():
    # R_z(90): R^T maps (x, y, z) -> (y, -x, z), so the band-1 coefficients (of -y, z, -x)
    # become c1' = c3, c2' = c2, c3' = -c1.
    r = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    sh = np.zeros((1, 4, 3))
    sh[0, 1:, 0] = [1.0, 2.0, 3.0]
    out = rotate_sh(sh, r)
    np.testing.assert_allclose(out[0, 1:, 0], [3.0, 2.0, -1.0], atol=1e-12)


def test_rotate_sh_composes_and_inverts():
    rng = np.random.default_rng(7)
    sh = rng.normal(size=(50, 16, 3))
    r1 = Rotation.random(random_state=1).as_matrix()
    r2 = Rotation.random(random_state=2).as_matrix()
    np.testing.assert_allclose(rotate_sh(rotate_sh(sh, r1), r2), rotate_sh(sh, r2 @ r1), atol=1e-12)
    np.testing.assert_allclose(rotate_sh(rotate_sh(sh, r1), r1.T), sh, atol=1e-12)
    np.testing.assert_allclose(rotate_sh(sh, np.eye(3)), sh, atol=1e-13)


def test_band_matrices_are_orthogonal():
    r = Rotation.random(random_state=3).as_matrix()
    for l, m in enumerate(sh_band_matrices(r, 3)):
        assert m.shape == (2 * l + 1, 2 * l + 1)
        np.testing.assert_allclose(m @ m.T, np.eye(2 * l + 1), atol=1e-12)


def test_rotate_sh_handles_mirrors():
    rng = np.random.default_rng(9)
    sh = rng.normal(size=(40, 16, 3))
    d = _unit(rng, 40)
    for f in (np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, 1.0]), -np.eye(3)):
        np.testing.assert_allclose(eval_sh(rotate_sh(sh, f), d @ f.T), eval_sh(sh, d), atol=1e-10)


def test_degree0_and_empty_pass_through():
    sh = np.ones((3, 1, 3), dtype=np.float32)
    out = rotate_sh(sh, Rotation.random(random_state=0).as_matrix())
    np.testing.assert_array_equal(out, sh)
    assert rotate_sh(np.zeros((0, 9, 3)), np.eye(3)).shape == (0, 9, 3)


def test_errors():
    with pytest.raises(FteError, match="orthogonal"):
        rotate_sh(np.zeros((2, 4, 3)), np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(FteError, match="shape"):
        rotate_sh(np.zeros((2, 4, 3)), np.eye(4))
    with pytest.raises(FteError, match="coefficients"):
        rotate_sh(np.zeros((2, 5, 3)), np.eye(3))
    with pytest.raises(FteError, match="shape"):
        eval_sh(np.zeros((2, 4)), np.zeros((2, 3)))
    with pytest.raises(FteError, match="dirs"):
        eval_sh(np.zeros((2, 4, 3)), np.zeros((3, 3)))
