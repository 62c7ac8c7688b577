"""The 3D Gaussian Splatting scene data model, in activated form.

Conventions (see DESIGN.md): ``means (N, 3)`` m, ``quats_wxyz (N, 4)`` unit scalar-first,
``scales (N, 3)`` linear standard deviations along the Gaussian's local axes, ``opacities (N,)``
in 0..1, ``sh (N, K, 3)`` spherical-harmonic colour coefficients with ``K = (degree + 1)^2``
(``sh[:, 0]`` is the DC term; colour = 0.5 + SH_C0 * sh[:, 0] for degree 0). File formats store
logit opacities and log scales; readers convert once at load.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import FteError
from .rotations import wxyz_to_xyzw, xyzw_to_wxyz

__all__ = ["GaussianScene", "SH_C0", "sh_degree_from_k"]

#: Zeroth-order real spherical harmonic constant, 1 / (2 sqrt(pi)).
SH_C0 = 0.28209479177387814


def sh_degree_from_k(k: int) -> int:
    """SH degree for ``K`` coefficients per channel; raises unless ``K = (d+1)^2``, d <= 3."""
    for d in range(4):
        if (d + 1) ** 2 == k:
            return d
    raise FteError(f"{k} SH coefficients per channel is not (degree+1)^2 for a degree 0..3")


@dataclass(frozen=True, eq=False)
class GaussianScene:
    """A set of 3D Gaussians.

    Attributes
    ----------
    means : (N, 3) float32, scene frame (robot base frame once aligned), m
    quats_wxyz : (N, 4) float32, unit, scalar-first
    scales : (N, 3) float32, linear (activated), m
    opacities : (N,) float32, 0..1 (activated)
    sh : (N, K, 3) float32, K = (degree+1)^2
    labels : (N,) int32
        Object label per Gaussian (-1: background / static scene).
    label_names : tuple of str
        ``label_names[i]`` names label ``i``.
    antialiased : bool
        Trained with antialiasing (Mip-Splatting-style compensation, e.g. the spz header flag):
        renderers then default to gsplat's ``rasterize_mode="antialiased"``.
    """

    means: np.ndarray
    quats_wxyz: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    labels: np.ndarray = field(default=None)  # type: ignore[assignment]
    label_names: tuple[str, ...] = ()
    antialiased: bool = False

    def __post_init__(self):
        n = len(self.means)
        if self.labels is None:
            object.__setattr__(self, "labels", np.full(n, -1, dtype=np.int32))
        for name, a, shape in (
            ("means", self.means, (n, 3)),
            ("quats_wxyz", self.quats_wxyz, (n, 4)),
            ("scales", self.scales, (n, 3)),
            ("opacities", self.opacities, (n,)),
            ("labels", self.labels, (n,)),
        ):
            if a.shape != shape:
                raise FteError(f"GaussianScene: {name} has shape {a.shape}, expected {shape}")
        if self.sh.ndim != 3 or self.sh.shape[0] != n or self.sh.shape[2] != 3:
            raise FteError(f"GaussianScene: sh has shape {self.sh.shape}, expected ({n}, K, 3)")
        sh_degree_from_k(self.sh.shape[1])

    @property
    def n(self) -> int:
        """Number of Gaussians."""
        return int(len(self.means))

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_k(self.sh.shape[1])

    @property
    def colors(self) -> np.ndarray:
        """View-independent RGB in 0..1 from the DC term, (N, 3)."""
        return np.clip(0.5 + SH_C0 * self.sh[:, 0, :], 0.0, 1.0)

    def covariances(self) -> np.ndarray:
        """World-frame covariances ``R diag(s^2) R^T``, (N, 3, 3) float64."""
        r = Rotation.from_quat(wxyz_to_xyzw(self.quats_wxyz.astype(np.float64))).as_matrix()
        s2 = self.scales.astype(np.float64) ** 2
        return np.einsum("nij,nj,nkj->nik", r, s2, r)

    def subset(self, mask_or_index: np.ndarray) -> "GaussianScene":
        """The Gaussians selected by a boolean mask or an index array."""
        m = mask_or_index
        return replace(
            self, means=self.means[m], quats_wxyz=self.quats_wxyz[m], scales=self.scales[m],
            opacities=self.opacities[m], sh=self.sh[m], labels=self.labels[m],
        )

    @staticmethod
    def concat(scenes: "list[GaussianScene]") -> "GaussianScene":
        """Join scenes (SH padded with zeros to the highest degree; label names merged;
        antialiased if any part is)."""
        if not scenes:
            raise FteError("GaussianScene.concat: no scenes")
        k = max(s.sh.shape[1] for s in scenes)
        names: list[str] = []
        labels = []
        for s in scenes:
            remap = np.array([_index_of(names, nm) for nm in s.label_names] + [-1], dtype=np.int32)
            labels.append(np.where(s.labels >= 0, remap[s.labels], -1).astype(np.int32))
        sh = [np.pad(s.sh, ((0, 0), (0, k - s.sh.shape[1]), (0, 0))) for s in scenes]
        return GaussianScene(
            means=np.concatenate([s.means for s in scenes]).astype(np.float32),
            quats_wxyz=np.concatenate([s.quats_wxyz for s in scenes]).astype(np.float32),
            scales=np.concatenate([s.scales for s in scenes]).astype(np.float32),
            opacities=np.concatenate([s.opacities for s in scenes]).astype(np.float32),
            sh=np.concatenate(sh).astype(np.float32),
            labels=np.concatenate(labels),
            label_names=tuple(names),
            antialiased=any(s.antialiased for s in scenes),
        )


def _index_of(names: list[str], name: str) -> int:
    if name not in names:
        names.append(name)
    return names.index(name)


# Kept here so readers and writers share one conversion of the orientation convention.
def quats_wxyz_from_rotation(rot: Rotation) -> np.ndarray:
    """scipy Rotation -> (N, 4) wxyz."""
    return xyzw_to_wxyz(rot.as_quat())
