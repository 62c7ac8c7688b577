"""Similarity transforms (Sim(3)) of points and of whole Gaussian scenes.

A :class:`Sim3` maps ``x -> s R x + t``. Applied to a Gaussian scene it moves the means,
turns each Gaussian's orientation by ``R`` (``q' = R * q``, quaternions wxyz), multiplies
the scales by ``s`` (so covariances become ``s^2 R Sigma R^T``) and rotates the SH colour
coefficients by ``R`` (see :func:`fte.sh.rotate_sh`), so view-dependent colour turns
with the object.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError, input_error
from ..gaussians import GaussianScene
from ..rotations import minimal_rotation, wxyz_to_xyzw
from ..sh import rotate_sh as _rotate_sh

__all__ = ["Sim3", "transform_scene", "normalize_capture"]


def _as_rotation_matrix(r: Any, where: str) -> np.ndarray:
    m = np.array(r, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        raise input_error(where, "rotation", f"expected a finite 3x3 matrix, got shape {m.shape}")
    err = np.abs(m @ m.T - np.eye(3)).max()
    det = np.linalg.det(m)
    if err > 1e-5 or det < 0:
        raise input_error(where, "rotation",
                          f"not a rotation (max |R R^T - I| = {err:.3g}, det = {det:.6g})")
    # Project onto SO(3) so repeated composition does not drift.
    u, _, vt = np.linalg.svd(m)
    return u @ vt


@dataclass(frozen=True, eq=False)
class Sim3:
    """A similarity transform ``x -> scale * rotation @ x + translation``.

    Attributes
    ----------
    scale : float
        Positive, unitless (``> 1`` enlarges).
    rotation : (3, 3) float64
        Proper rotation matrix.
    translation : (3,) float64, m
    """

    scale: float = 1.0
    rotation: np.ndarray = None  # type: ignore[assignment]
    translation: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self):
        s = float(self.scale)
        if not np.isfinite(s) or s <= 0:
            raise input_error("Sim3", "scale", f"expected a positive finite number, got {self.scale!r}")
        r = np.eye(3) if self.rotation is None else _as_rotation_matrix(self.rotation, "Sim3")
        t = np.zeros(3) if self.translation is None else np.array(self.translation, dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise input_error("Sim3", "translation", f"expected 3 finite numbers, got shape {t.shape}")
        r.setflags(write=False)
        t.setflags(write=False)
        object.__setattr__(self, "scale", s)
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "translation", t)

    @classmethod
    def identity(cls) -> "Sim3":
        return cls()

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points ``(..., 3)`` -> ``(..., 3)`` float64."""
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,):
            raise FteError(f"Sim3.apply: points have shape {p.shape}, expected (..., 3)")
        return self.scale * (p @ self.rotation.T) + self.translation

    def apply_vectors(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate and scale directions/displacements ``(..., 3)`` (no translation)."""
        v = np.asarray(vectors, dtype=np.float64)
        return self.scale * (v @ self.rotation.T)

    def inverse(self) -> "Sim3":
        """The transform undoing this one."""
        rt = self.rotation.T
        return Sim3(1.0 / self.scale, rt, -(rt @ self.translation) / self.scale)

    def compose(self, other: "Sim3") -> "Sim3":
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        return Sim3(
            self.scale * other.scale,
            self.rotation @ other.rotation,
            self.scale * (self.rotation @ other.translation) + self.translation,
        )

    def matrix(self) -> np.ndarray:
        """Homogeneous 4x4 ``[[s R, t], [0, 1]]`` float64."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    @classmethod
    def from_matrix(cls, m: np.ndarray) -> "Sim3":
        """From a homogeneous 4x4 ``[[s R, t], [0, 1]]`` (raises if not a similarity)."""
        a = np.asarray(m, dtype=np.float64)
        if a.shape != (4, 4) or not np.all(np.isfinite(a)):
            raise input_error("Sim3.from_matrix", None, f"expected a finite 4x4 matrix, got shape {a.shape}")
        if np.abs(a[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
            raise input_error("Sim3.from_matrix", "last row", f"expected [0, 0, 0, 1], got {a[3].tolist()}")
        det = np.linalg.det(a[:3, :3])
        if det <= 0:
            raise input_error("Sim3.from_matrix", None, f"linear part has det {det:.6g}, expected > 0")
        s = float(np.cbrt(det))
        return cls(s, a[:3, :3] / s, a[:3, 3])

    @classmethod
    def from_rotation(cls, rotation: Rotation, translation: np.ndarray | None = None,
                      scale: float = 1.0) -> "Sim3":
        """From a scipy :class:`Rotation` (single), optional translation (m) and scale."""
        return cls(scale, rotation.as_matrix(), translation)

    def to_dict(self) -> dict:
        """JSON-able: ``{"scale", "rotation_matrix" (3x3 rows), "translation_m", "quat_xyzw"}``."""
        return {
            "scale": self.scale,
            "rotation_matrix": self.rotation.tolist(),
            "translation_m": self.translation.tolist(),
            "quat_xyzw": Rotation.from_matrix(self.rotation).as_quat().tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Sim3":
        """Inverse of :meth:`to_dict`; the rotation may be given as ``rotation_matrix`` or
        ``quat_xyzw`` (the matrix wins when both are present); missing fields default to
        identity / zero / 1."""
        if not isinstance(d, dict):
            raise input_error("Sim3.from_dict", None, f"expected a dict, got {type(d).__name__}")
        try:
            if "rotation_matrix" in d:
                r = np.array(d["rotation_matrix"], dtype=np.float64)
            elif "quat_xyzw" in d:
                q = np.array(d["quat_xyzw"], dtype=np.float64)
                if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-12:
                    raise input_error("Sim3.from_dict", "quat_xyzw", "expected 4 finite numbers, not all zero")
                r = Rotation.from_quat(q).as_matrix()
            else:
                r = np.eye(3)
            return cls(float(d.get("scale", 1.0)), r, d.get("translation_m", d.get("translation", None)))
        except (TypeError, ValueError) as e:
            if isinstance(e, FteError):
                raise
            raise input_error("Sim3.from_dict", None, f"malformed transform: {e}") from e

    def __repr__(self) -> str:
        rv = Rotation.from_matrix(self.rotation).as_rotvec()
        return (f"Sim3(scale={self.scale:.6g}, rotvec_rad={np.round(rv, 6).tolist()}, "
                f"translation_m={np.round(self.translation, 6).tolist()})")


def _rotate_quats(r: np.ndarray, quats_wxyz: np.ndarray) -> np.ndarray:
    """``R * q`` for each (normalised) orientation, wxyz, float32 (N, 4).

    The arithmetic of ``Rotation.from_matrix(r) * Rotation.from_quat(q)`` (normalise, Hamilton
    product ``p q`` with ``p`` the rotation's quaternion, normalise), written out in numpy: the
    same float32 values (checked against scipy in the tests) at a tenth of the cost, which
    matters for a gripper moved every frame.
    """
    q = wxyz_to_xyzw(np.asarray(quats_wxyz, dtype=np.float64))
    n = np.sqrt(np.einsum("ij,ij->i", q, q))
    if not np.all(n > 0):
        raise input_error("transform_scene", "quats_wxyz", f"{int(np.sum(~(n > 0)))} orientation(s) of zero norm")
    q = q / n[:, None]
    px, py, pz, pw = Rotation.from_matrix(r).as_quat()
    qx, qy, qz, qw = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty((len(q), 4))
    out[:, 1] = pw * qx + qw * px + (py * qz - pz * qy)
    out[:, 2] = pw * qy + qw * py + (pz * qx - px * qz)
    out[:, 3] = pw * qz + qw * pz + (px * qy - py * qx)
    out[:, 0] = pw * qw - px * qx - py * qy - pz * qz
    out /= np.sqrt(np.einsum("ij,ij->i", out, out))[:, None]
    return out.astype(np.float32)


def transform_scene(scene: GaussianScene, sim3: Sim3, rotate_sh: bool = True) -> GaussianScene:
    """Move a whole Gaussian scene by a similarity transform.

    Parameters
    ----------
    scene : GaussianScene
    sim3 : Sim3
        ``x -> s R x + t``.
    rotate_sh : bool
        Rotate the SH coefficients of bands 1-3 with the Gaussians (default). Without it the
        view-dependent colour stays fixed to the old frame (cheaper; exact for degree 0).

    Returns
    -------
    GaussianScene
        means ``s R x + t``; orientations ``R * q``; scales ``s * scales``; SH rotated;
        opacities, labels and label names unchanged. Float32 arrays.
    """
    r = sim3.rotation
    means = sim3.apply(scene.means).astype(np.float32)
    if scene.n:
        quats = _rotate_quats(r, scene.quats_wxyz)
    else:
        quats = scene.quats_wxyz.astype(np.float32)
    scales = (scene.scales.astype(np.float64) * sim3.scale).astype(np.float32)
    sh = _rotate_sh(scene.sh, r).astype(np.float32) if rotate_sh else scene.sh.astype(np.float32)
    return replace(scene, means=means, quats_wxyz=quats, scales=scales, sh=sh,
                   opacities=scene.opacities.astype(np.float32))


def normalize_capture(
    scene: GaussianScene,
    *,
    up: tuple[float, float, float] | np.ndarray = (0.0, -1.0, 0.0),
    target_height_m: float = 0.3,
    base_at_origin: bool = True,
    opacity_min: float = 0.1,
    quantile: float = 0.01,
    rotate_sh: bool = True,
) -> tuple[Sim3, GaussianScene]:
    """Turn a captured object upright (its ``up`` to +z) and scale it to a target height.

    The extent is measured robustly: only Gaussians with opacity ``>= opacity_min`` count
    (all of them when fewer than 10 pass), and the object spans the ``quantile`` to
    ``1 - quantile`` quantiles of their centres, so stray floaters do not set the size.

    Parameters
    ----------
    scene : GaussianScene
        A capture in its own frame and units.
    up : (3,) array
        The capture's up direction in its own frame (3DGS captures from COLMAP are usually
        ``(0, -1, 0)``). Need not be unit.
    target_height_m : float
        Height of the robust extent along the new +z, m.
    base_at_origin : bool
        Put the bottom of the robust extent at z = 0 and its horizontal centre at x = y = 0
        (an object ready to stand on a table at the origin); otherwise centre the robust
        box at the origin.
    opacity_min : float, 0..1
    quantile : float, 0 <= q < 0.5
    rotate_sh : bool
        Passed to :func:`transform_scene`.

    Returns
    -------
    sim3 : Sim3
        The transform from the capture frame to the normalised frame (keep it: it maps
        anything else given in capture coordinates, e.g. a grasp point).
    scene : GaussianScene
        The transformed scene.
    """
    u = np.asarray(up, dtype=np.float64)
    if u.shape != (3,) or not np.all(np.isfinite(u)) or np.linalg.norm(u) < 1e-12:
        raise input_error("normalize_capture", "up", f"expected a non-zero 3-vector, got {up!r}")
    if not (np.isfinite(target_height_m) and target_height_m > 0):
        raise input_error("normalize_capture", "target_height_m", f"expected > 0, got {target_height_m!r}")
    if not 0.0 <= quantile < 0.5:
        raise input_error("normalize_capture", "quantile", f"expected 0 <= quantile < 0.5, got {quantile!r}")
    if scene.n == 0:
        raise input_error("normalize_capture", "scene", "has no Gaussians")
    keep = scene.opacities >= opacity_min
    pts = scene.means[keep] if keep.sum() >= 10 else scene.means
    r = minimal_rotation(u, np.array([0.0, 0.0, 1.0]))
    p = pts.astype(np.float64) @ r.T
    lo, hi = np.quantile(p, [quantile, 1.0 - quantile], axis=0)
    height = hi[2] - lo[2]
    if not height > 0:
        raise input_error("normalize_capture", "scene", "has no extent along the up axis")
    s = target_height_m / height
    centre = 0.5 * (lo + hi)
    anchor = np.array([centre[0], centre[1], lo[2] if base_at_origin else centre[2]])
    sim3 = Sim3(s, r, -s * anchor)
    return sim3, transform_scene(scene, sim3, rotate_sh=rotate_sh)
