r"""The obstacle field the end effector feels: the scene's Gaussians at the gripper's scale.

A well-captured splat is a thin shell of millimetre Gaussians (the houseplant's leaves are
0.5 mm Gaussians once scaled to 0.3 m), so the paper's density at a single point is almost
always zero a few millimetres from a leaf, and an end effector a few centimetres across passes
"between" Gaussians it would in fact sweep through. The obstacle field therefore

1. reduces the Gaussians to clusters on a voxel grid of side ``voxel_m`` (moment-matched mean
   and covariance; opacity :math:`1 - \prod_i (1 - \alpha_i)`, the chance that the cluster's
   material blocks a ray, so a voxel of leaf reads as occupied however finely it was captured);
2. inflates every cluster by the end-effector radius ``r``: :math:`\Sigma_c + s^2 I` with
   :math:`s = r / \sqrt{2 \ln(1/0.3)}`, so an opaque cluster reads 0.3 (the default collision
   threshold) at distance ``r`` from its centre;
3. combines the clusters' terms :math:`w_c = \alpha_c e^{-d_c^2/2}` (the paper's kernel) by a
   p-norm instead of a sum,

.. math:: \rho_b(x) = \Big(\sum_c w_c(x)^p\Big)^{1/p}, \qquad p = 8,

which is smooth, close to the largest term (a wall of many clusters reads about as high as one
cluster, instead of growing with its area), and has the analytic gradient
:math:`\nabla\rho_b = \rho_b^{1-p} \sum_c w_c^{p-1}\nabla w_c`.

Because :math:`w_c^p` is again a Gaussian kernel (covariance :math:`\Sigma/p`, opacity
:math:`\alpha^p`), :math:`S = \sum_c w_c^p` is the ordinary density of those transformed
Gaussians: the index is a plain :class:`~fte.scene.density.DensityIndex` (its cutoff scaled by
:math:`\sqrt p` so it stays at ``k`` sigma of the clusters), and :func:`from_power_sum` turns
``S, grad S`` into :math:`\rho_b, \nabla\rho_b`. ``p = 1``, ``r = 0``, ``voxel_m = 0`` give back
the paper's field on the raw Gaussians.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ..gaussians import GaussianScene
from .density import DensityIndex, build_density_index

__all__ = ["reduce_gaussians", "obstacle_index", "from_power_sum", "INFLATE_PER_RADIUS", "DEFAULT_POWER"]

#: s = INFLATE_PER_RADIUS * r: an opaque cluster reads 0.3 at distance r from its centre.
INFLATE_PER_RADIUS = 1.0 / np.sqrt(2.0 * np.log(1.0 / 0.3))
#: The p of the p-norm.
DEFAULT_POWER = 8.0


def reduce_gaussians(means: np.ndarray, covs: np.ndarray, opacities: np.ndarray, voxel_m: float,
                     opacity_min: float = 1.0 / 255.0):
    """Merge the Gaussians of each voxel into one (moment matching).

    Parameters
    ----------
    means : (N, 3) array, m
    covs : (N, 3, 3) array, m^2
    opacities : (N,) array, 0..1
    voxel_m : float
        Voxel side, m (<= 0: no merging).
    opacity_min : float
        Gaussians below this opacity are dropped first.

    Returns
    -------
    means (M, 3), covs (M, 3, 3), opacities (M,): per voxel the opacity-weighted mean, the
    weighted covariance of the mixture (members' covariances plus the spread of their means),
    and ``1 - prod(1 - alpha_i)``.
    """
    keep = np.asarray(opacities) >= opacity_min
    mu = np.asarray(means, dtype=np.float64)[keep]
    cv = np.asarray(covs, dtype=np.float64)[keep]
    a = np.clip(np.asarray(opacities, dtype=np.float64)[keep], 0.0, 1.0 - 1e-9)
    if voxel_m <= 0 or len(mu) == 0:
        return mu, cv, a
    key = np.floor(mu / voxel_m).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    m = int(inv.max()) + 1
    w = np.bincount(inv, weights=a, minlength=m)
    mean = np.stack([np.bincount(inv, weights=a * mu[:, k], minlength=m) for k in range(3)], 1) / w[:, None]
    d = mu - mean[inv]
    second = cv + d[:, :, None] * d[:, None, :]
    cov = np.empty((m, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            cov[:, i, j] = cov[:, j, i] = np.bincount(inv, weights=a * second[:, i, j], minlength=m) / w
    occ = 1.0 - np.exp(np.bincount(inv, weights=np.log1p(-a), minlength=m))
    return mean, cov, occ


def obstacle_index(scene: GaussianScene, *, ee_radius_m: float = 0.02, voxel_m: float = 0.01,
                   opacity_min: float = 0.02, power: float = DEFAULT_POWER, k_sigma: float = 3.0) -> DensityIndex:
    """The :class:`DensityIndex` whose density is the power sum ``S`` of the obstacle field.

    Parameters
    ----------
    scene : GaussianScene
    ee_radius_m : float
        End-effector radius ``r``, m.
    voxel_m : float
        Cluster size, m.
    opacity_min : float
        Gaussians fainter than this are ignored.
    power : float
        ``p``.
    k_sigma : float
        Cutoff, in standard deviations of the inflated clusters.

    Returns
    -------
    DensityIndex
        Query it, then apply :func:`from_power_sum` with the same ``power``.
    """
    if scene.n == 0:
        mu, cv, a = np.zeros((0, 3)), np.zeros((0, 3, 3)), np.zeros(0)
    else:
        mu, cv, a = reduce_gaussians(scene.means, scene.covariances(), scene.opacities, voxel_m, opacity_min)
    s = INFLATE_PER_RADIUS * ee_radius_m
    cv = (cv + (s * s) * np.eye(3)) / power
    return build_density_index({"means": mu, "opacities": a**power, "covariances": cv},
                               k_sigma=k_sigma * np.sqrt(power), opacity_min=0.0)


@nb.njit(cache=True)
def from_power_sum(s, gx, gy, gz, power):
    """``rho_b = S^(1/p)`` and ``grad rho_b = (1/p) S^(1/p - 1) grad S``; ``@njit``."""
    if s <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    rho = s ** (1.0 / power)
    f = rho / (power * s)
    return rho, f * gx, f * gy, f * gz
