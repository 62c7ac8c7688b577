"""Camera models (OpenCV conventions) shared by the renderers: pinhole and fisheye.

Conventions (see DESIGN.md):

* Camera frame: OpenCV, x right, y down, z forward (the optical axis).
* ``K`` (3, 3) intrinsics; ``viewmat`` (4, 4) world-to-camera (gsplat's ``viewmats``), so a world point
  ``p`` has camera coordinates ``viewmat[:3, :3] @ p + viewmat[:3, 3]``.
* Image size ``(height, width)`` in pixels.
* Pixel coordinates are continuous, ``u = fx x/z + cx``, ``v = fy y/z + cy``; pixel ``(row i, col j)``
  covers ``[j, j+1) x [i, i+1)`` and its centre is ``(j + 0.5, i + 0.5)`` (as in gsplat). A centred
  principal point is therefore ``(W/2, H/2)``; ``floor(u), floor(v)`` is the pixel a point falls in.
* ``model="fisheye"``: the Kannala-Brandt / OpenCV fisheye model (``cv2.fisheye``; Spot's
  ``kannala_brandt`` body cameras): ``theta = atan2(r, z)`` with ``r = sqrt(x^2 + y^2)``,
  ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``,
  ``u = fx theta_d x / r + cx``, ``v = fy theta_d y / r + cy`` (the same ``K``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError, input_error

__all__ = [
    "Camera",
    "intrinsics_from_fov",
    "look_at_viewmats",
    "stack_cameras",
    "perturb_viewmats",
    "project_points",
    "fisheye_project",
    "CAMERA_MODELS",
]

#: Projection models a :class:`Camera` (and both renderers) know.
CAMERA_MODELS = ("pinhole", "fisheye")


def _distortion(model: str, distortion, where: str) -> tuple[float, float, float, float]:
    if model not in CAMERA_MODELS:
        raise input_error(where, "model", f"expected one of {CAMERA_MODELS}, got {model!r}")
    if distortion is None:
        return (0.0, 0.0, 0.0, 0.0)
    d = np.asarray(distortion, dtype=np.float64).reshape(-1)
    if d.shape != (4,) or not np.all(np.isfinite(d)):
        raise input_error(where, "distortion", f"expected 4 finite fisheye coefficients k1..k4, got {distortion}")
    if model == "pinhole" and np.any(d != 0):
        raise input_error(where, "distortion", "a pinhole camera takes no distortion (use model: fisheye)")
    return tuple(float(x) for x in d)


def fisheye_project(points_cam: np.ndarray, K: np.ndarray, distortion=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """Kannala-Brandt (OpenCV fisheye) projection of camera-frame points.

    Parameters
    ----------
    points_cam : (..., 3) camera frame (OpenCV axes), m
    K : (3, 3) intrinsics, pixels
    distortion : (4,) k1..k4

    Returns
    -------
    (..., 2) float64 continuous pixel coordinates (as ``cv2.fisheye.projectPoints`` for points with
    z > 0; defined for every direction but the backward axis, as the model is).
    """
    p = np.asarray(points_cam, dtype=np.float64)
    k1, k2, k3, k4 = _distortion("fisheye", distortion, "fisheye_project")
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    r = np.hypot(x, y)
    th = np.arctan2(r, z)
    t2 = th * th
    thd = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    with np.errstate(divide="ignore", invalid="ignore"):
        # on the axis theta_d / r -> 1 / z
        s = np.where(r > 1e-12 * np.abs(z), thd / np.where(r > 0, r, 1.0), 1.0 / z)
    K = np.asarray(K, dtype=np.float64)
    return np.stack([K[0, 0] * s * x + K[0, 2], K[1, 1] * s * y + K[1, 2]], axis=-1)


def intrinsics_from_fov(
    width: int, height: int, fov_y: float, fov_x: float | None = None
) -> np.ndarray:
    """Pinhole ``K`` (3, 3) float64 from a field of view, principal point at the image centre.

    Parameters
    ----------
    width, height : int
        Image size in pixels.
    fov_y : float
        Full vertical field of view, rad, in (0, pi).
    fov_x : float, optional
        Full horizontal field of view, rad; default: square pixels (``fx = fy``).
    """
    if not (0.0 < fov_y < np.pi):
        raise input_error("intrinsics_from_fov", "fov_y", f"expected a field of view in (0, pi) rad, got {fov_y}")
    if width <= 0 or height <= 0:
        raise input_error("intrinsics_from_fov", "width/height", f"expected positive sizes, got {width}x{height}")
    fy = 0.5 * height / np.tan(0.5 * fov_y)
    if fov_x is None:
        fx = fy
    else:
        if not (0.0 < fov_x < np.pi):
            raise input_error("intrinsics_from_fov", "fov_x", f"expected a field of view in (0, pi) rad, got {fov_x}")
        fx = 0.5 * width / np.tan(0.5 * fov_x)
    return np.array([[fx, 0.0, 0.5 * width], [0.0, fy, 0.5 * height], [0.0, 0.0, 1.0]])


def look_at_viewmats(
    eyes: np.ndarray, targets: np.ndarray, up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """World-to-camera matrices of cameras at ``eyes`` looking at ``targets`` (OpenCV axes).

    The camera z axis points from eye to target, x = z cross up (right), y = z cross x (down), so
    the world ``up`` direction appears upwards (towards -v) in the image.

    Parameters
    ----------
    eyes, targets : (C, 3) or (3,) array, m, world frame
    up : (3,) or (C, 3) array
        World up direction (need not be unit; must not be parallel to the viewing direction).

    Returns
    -------
    viewmats : (C, 4, 4) float64 (or (4, 4) if both inputs were (3,))
    """
    eyes = np.asarray(eyes, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    single = eyes.ndim == 1 and targets.ndim == 1
    eyes2, targets2 = np.broadcast_arrays(np.atleast_2d(eyes), np.atleast_2d(targets))
    if eyes2.shape[-1] != 3:
        raise input_error("look_at", "eye/target", f"expected (3,) or (C, 3) points, got {eyes.shape}")
    up2 = np.broadcast_to(np.asarray(up, dtype=np.float64), eyes2.shape)
    fwd = targets2 - eyes2
    norm = np.linalg.norm(fwd, axis=-1, keepdims=True)
    if np.any(norm < 1e-12):
        raise input_error("look_at", "target", "target coincides with the eye")
    z = fwd / norm
    x = np.cross(z, up2)
    xn = np.linalg.norm(x, axis=-1, keepdims=True)
    if np.any(xn < 1e-9 * np.linalg.norm(up2, axis=-1, keepdims=True)):
        raise input_error("look_at", "up", "up direction is parallel to the viewing direction")
    x = x / xn
    y = np.cross(z, x)
    r = np.stack([x, y, z], axis=-2)  # rows: camera axes in world coordinates
    vm = np.zeros(eyes2.shape[:-1] + (4, 4))
    vm[..., :3, :3] = r
    vm[..., :3, 3] = -np.einsum("...ij,...j->...i", r, eyes2)
    vm[..., 3, 3] = 1.0
    return vm[0] if single else vm


def _check_viewmats(viewmats: np.ndarray, where: str) -> np.ndarray:
    v = np.asarray(viewmats, dtype=np.float64)
    if v.shape[-2:] != (4, 4):
        raise input_error(where, "viewmat", f"expected (..., 4, 4) world-to-camera matrices, got {v.shape}")
    r = v[..., :3, :3]
    err = np.abs(np.einsum("...ji,...jk->...ik", r, r) - np.eye(3)).max(initial=0.0)
    if err > 1e-5 or np.any(np.linalg.det(r) < 0):
        raise input_error(where, "viewmat", "rotation block is not a proper rotation (R^T R = I, det R = 1)")
    if np.any(np.abs(v[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])) > 1e-9):
        raise input_error(where, "viewmat", "last row must be [0, 0, 0, 1]")
    return v


def _invert_rigid(v: np.ndarray) -> np.ndarray:
    """Inverse of rigid 4x4 transforms ``(..., 4, 4)``."""
    r = v[..., :3, :3]
    rt = np.swapaxes(r, -1, -2)
    out = np.zeros_like(v)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, v[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def perturb_viewmats(
    viewmats: np.ndarray,
    trans: np.ndarray,
    rotvecs: np.ndarray,
    frame: Literal["world", "camera"] = "world",
) -> np.ndarray:
    """Move cameras about their own optical centres (vectorised).

    The new camera centre is ``c + trans`` (``trans`` in the world frame, or in the camera's own axes
    with ``frame="camera"``); the new orientation is the old one rotated by ``rotvec`` about axes
    fixed in the camera (``R_wc' = R_wc Exp(rotvec)``), about the centre, so a pure rotation leaves
    the centre in place.

    Parameters
    ----------
    viewmats : (4, 4) or (C, 4, 4) world-to-camera
    trans : (3,) or (M, 3) m
    rotvecs : (3,) or (M, 3) rad, rotation vector in camera axes
    frame : "world" or "camera"
        Frame ``trans`` is expressed in.

    Returns
    -------
    (M, 4, 4) world-to-camera matrices (broadcast over C and M), or (4, 4) if all inputs were single.
    """
    v = _check_viewmats(viewmats, "perturb_viewmats")
    trans = np.asarray(trans, dtype=np.float64)
    rotvecs = np.asarray(rotvecs, dtype=np.float64)
    single = v.ndim == 2 and trans.ndim == 1 and rotvecs.ndim == 1
    if trans.shape[-1] != 3 or rotvecs.shape[-1] != 3:
        raise input_error("perturb_viewmats", "trans/rotvec", f"expected (3,) or (M, 3), got {trans.shape}, {rotvecs.shape}")
    v3 = v.reshape(-1, 4, 4)
    t2, r2 = np.atleast_2d(trans), np.atleast_2d(rotvecs)
    m = np.broadcast_shapes((len(v3),), (len(t2),), (len(r2),))[0]
    v3 = np.array(np.broadcast_to(v3, (m, 4, 4)))
    t2 = np.array(np.broadcast_to(t2, (m, 3)))
    r2 = np.array(np.broadcast_to(r2, (m, 3)))
    c2w = _invert_rigid(v3)
    r_wc = c2w[:, :3, :3]
    centre = c2w[:, :3, 3]
    if frame == "camera":
        dt = np.einsum("mij,mj->mi", r_wc, t2)
    elif frame == "world":
        dt = t2
    else:
        raise input_error("perturb_viewmats", "frame", f"expected 'world' or 'camera', got {frame!r}")
    new = np.zeros((m, 4, 4))
    new[:, :3, :3] = r_wc @ Rotation.from_rotvec(r2).as_matrix()
    new[:, :3, 3] = centre + dt
    new[:, 3, 3] = 1.0
    out = _invert_rigid(new)
    return out[0] if single else out


def project_points(viewmats: np.ndarray, Ks: np.ndarray, points: np.ndarray, model: str = "pinhole",
                   distortion=None) -> tuple[np.ndarray, np.ndarray]:
    """Project world points into many cameras (of one model).

    Parameters
    ----------
    viewmats : (C, 4, 4) world-to-camera
    Ks : (C, 3, 3) or (3, 3) intrinsics
    points : (N, 3) world frame, m
    model : "pinhole" or "fisheye"
    distortion : (4,) fisheye k1..k4 (default zeros)

    Returns
    -------
    uv : (C, N, 2) float64, continuous pixel coordinates (pixel centres at +0.5); ``nan`` where the
        point is not in front of the camera (z <= 0)
    depth : (C, N) float64, camera z, m
    """
    v = np.asarray(viewmats, dtype=np.float64).reshape(-1, 4, 4)
    k = np.broadcast_to(np.asarray(Ks, dtype=np.float64).reshape(-1, 3, 3), (len(v), 3, 3))
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise input_error("project_points", "points", f"expected (N, 3), got {p.shape}")
    dist = _distortion(model, distortion, "project_points")
    pc = np.einsum("cij,nj->cni", v[:, :3, :3], p) + v[:, None, :3, 3]
    z = pc[..., 2]
    if model == "fisheye":
        uv = np.stack([fisheye_project(pc[c], k[c], dist) for c in range(len(v))]) if len(v) else np.zeros((0, len(p), 2))
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = np.einsum("cij,cnj->cni", k, pc)
            uv = uvw[..., :2] / z[..., None]
    uv[z <= 0] = np.nan
    return uv, z


@dataclass(frozen=True, eq=False)
class Camera:
    """A pinhole or fisheye camera (OpenCV axes), as used by every renderer.

    Attributes
    ----------
    K : (3, 3) float64
        Intrinsics ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (no skew), pixels; pixel centres at +0.5.
    viewmat : (4, 4) float64
        World-to-camera rigid transform.
    height, width : int
        Image size, pixels.
    name : str
        Camera name (used for output keys such as ``images_0`` or ``rgb_<name>``).
    model : {"pinhole", "fisheye"}
        Projection model (see the module docstring); ``K`` is used by both.
    distortion : (4,) tuple of float
        Fisheye coefficients k1..k4 (zeros: the equidistant model); a pinhole camera has none.
    """

    K: np.ndarray
    viewmat: np.ndarray
    height: int
    width: int
    name: str = "camera"
    model: str = "pinhole"
    distortion: tuple = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        k = np.array(self.K, dtype=np.float64)
        if k.shape != (3, 3):
            raise input_error(f"Camera {self.name!r}", "K", f"expected (3, 3), got {k.shape}")
        # no skew: the splatting Jacobian (as the reference's) assumes none
        if k[0, 0] <= 0 or k[1, 1] <= 0 or np.any(k[2] != (0.0, 0.0, 1.0)) or k[1, 0] != 0 or k[0, 1] != 0:
            raise input_error(f"Camera {self.name!r}", "K", "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
        v = _check_viewmats(self.viewmat, f"Camera {self.name!r}")
        if v.shape != (4, 4):
            raise input_error(f"Camera {self.name!r}", "viewmat", f"expected (4, 4), got {v.shape}")
        if int(self.height) <= 0 or int(self.width) <= 0:
            raise input_error(f"Camera {self.name!r}", "height/width", f"expected positive, got {self.height}x{self.width}")
        object.__setattr__(self, "distortion", _distortion(self.model, self.distortion, f"Camera {self.name!r}"))
        k.flags.writeable = False
        v = v.copy()
        v.flags.writeable = False
        object.__setattr__(self, "K", k)
        object.__setattr__(self, "viewmat", v)
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "width", int(self.width))

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def from_fov(
        cls,
        width: int,
        height: int,
        fov_y: float,
        viewmat: np.ndarray | None = None,
        *,
        fov_x: float | None = None,
        name: str = "camera",
    ) -> "Camera":
        """Camera with a centred principal point from a vertical field of view (rad).

        ``viewmat`` (4, 4) world-to-camera defaults to the identity (camera at the origin looking
        along +z, y down).
        """
        k = intrinsics_from_fov(width, height, fov_y, fov_x)
        return cls(K=k, viewmat=np.eye(4) if viewmat is None else viewmat, height=height, width=width, name=name)

    @classmethod
    def look_at(
        cls,
        eye: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray,
        up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
        *,
        width: int = 320,
        height: int = 240,
        fov_y: float = np.deg2rad(60.0),
        K: np.ndarray | None = None,
        name: str = "camera",
        model: str = "pinhole",
        distortion=None,
    ) -> "Camera":
        """Camera at ``eye`` (3,) looking at ``target`` (3,), world ``up`` shown upwards (-v).

        ``K`` (3, 3) overrides the field of view ``fov_y`` (rad); ``model``/``distortion`` as the
        class's.
        """
        vm = look_at_viewmats(np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64), up)
        k = intrinsics_from_fov(width, height, fov_y) if K is None else K
        return cls(K=k, viewmat=vm, height=height, width=width, name=name, model=model,
                   distortion=(0.0, 0.0, 0.0, 0.0) if distortion is None else tuple(distortion))

    # -- frames -------------------------------------------------------------------------------
    @property
    def cam_from_world(self) -> np.ndarray:
        """(4, 4) world-to-camera transform (the same as ``viewmat``)."""
        return self.viewmat

    @property
    def world_from_cam(self) -> np.ndarray:
        """(4, 4) camera-to-world transform (the camera pose)."""
        return _invert_rigid(self.viewmat)

    @property
    def center(self) -> np.ndarray:
        """(3,) optical centre in the world frame, m."""
        r = self.viewmat[:3, :3]
        return -r.T @ self.viewmat[:3, 3]

    @property
    def image_size(self) -> tuple[int, int]:
        """``(height, width)``."""
        return (self.height, self.width)

    @property
    def fov(self) -> tuple[float, float]:
        """Full ``(fov_x, fov_y)`` fields of view, rad (for a centred principal point)."""
        if self.model == "fisheye":
            return (2.0 * _fisheye_theta(0.5 * self.width / self.K[0, 0], self.distortion),
                    2.0 * _fisheye_theta(0.5 * self.height / self.K[1, 1], self.distortion))
        return (
            float(2.0 * np.arctan(0.5 * self.width / self.K[0, 0])),
            float(2.0 * np.arctan(0.5 * self.height / self.K[1, 1])),
        )

    def to_camera(self, points: np.ndarray) -> np.ndarray:
        """World points (N, 3) -> camera-frame points (N, 3), m."""
        p = np.asarray(points, dtype=np.float64)
        return p @ self.viewmat[:3, :3].T + self.viewmat[:3, 3]

    def to_world(self, points_cam: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3) -> world points (N, 3), m."""
        p = np.asarray(points_cam, dtype=np.float64)
        return (p - self.viewmat[:3, 3]) @ self.viewmat[:3, :3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project world points (N, 3).

        Returns
        -------
        uv : (N, 2) float64, continuous pixel coordinates (pixel ``(i, j)`` centre at
            ``(j + 0.5, i + 0.5)``); ``nan`` for points with z <= 0
        depth : (N,) float64, camera z, m
        """
        uv, z = project_points(self.viewmat[None], self.K[None], np.atleast_2d(points), self.model, self.distortion)
        return uv[0], z[0]

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """(N,) bool: continuous pixel coordinates ``uv`` (N, 2) inside ``[0, W) x [0, H)``."""
        uv = np.asarray(uv)
        with np.errstate(invalid="ignore"):
            return (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)

    # -- variations ---------------------------------------------------------------------------
    def perturbed(
        self,
        trans: Sequence[float] | np.ndarray,
        rotvec: Sequence[float] | np.ndarray,
        frame: Literal["world", "camera"] = "world",
        name: str | None = None,
    ) -> "Camera":
        """This camera moved by ``trans`` (3,) m and rotated by ``rotvec`` (3,) rad about its centre.

        See :func:`perturb_viewmats` for the exact composition; intrinsics are kept.
        """
        vm = perturb_viewmats(self.viewmat, np.asarray(trans, float), np.asarray(rotvec, float), frame)
        return Camera(K=self.K, viewmat=vm, height=self.height, width=self.width, name=name or self.name,
                      model=self.model, distortion=self.distortion)

    def perturbed_many(
        self,
        trans: np.ndarray,
        rotvecs: np.ndarray,
        frame: Literal["world", "camera"] = "world",
    ) -> list["Camera"]:
        """``M`` perturbed copies from ``trans`` (M, 3) m and ``rotvecs`` (M, 3) rad (one vectorised op)."""
        vms = perturb_viewmats(self.viewmat[None], np.atleast_2d(trans), np.atleast_2d(rotvecs), frame)
        return [self.with_viewmat(v) for v in vms]

    def with_viewmat(self, viewmat: np.ndarray) -> "Camera":
        """Same intrinsics, model and size, another (4, 4) world-to-camera pose."""
        return Camera(K=self.K, viewmat=viewmat, height=self.height, width=self.width, name=self.name,
                      model=self.model, distortion=self.distortion)

    def scaled(self, factor: float) -> "Camera":
        """Same pose, image resized by ``factor`` (intrinsics scaled so the view is unchanged)."""
        h, w = max(1, round(self.height * factor)), max(1, round(self.width * factor))
        k = self.K.copy()
        k[0] *= w / self.width
        k[1] *= h / self.height
        k[2] = (0.0, 0.0, 1.0)
        # both models are linear in K after the (size-independent) angular part
        return Camera(K=k, viewmat=self.viewmat, height=h, width=w, name=self.name, model=self.model,
                      distortion=self.distortion)


def _fisheye_theta(theta_d: float, distortion) -> float:
    """The angle ``theta`` whose distorted angle is ``theta_d`` (Newton on the K-B polynomial)."""
    k1, k2, k3, k4 = distortion
    th = float(theta_d)
    for _ in range(30):
        t2 = th * th
        f = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) - theta_d
        df = 1 + t2 * (3 * k1 + t2 * (5 * k2 + t2 * (7 * k3 + t2 * 9 * k4)))
        th -= f / df
    return float(th)


def stack_cameras(cameras: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """Batch arrays of cameras: ``viewmats`` (C, 4, 4) and ``Ks`` (C, 3, 3), float64.

    Raises unless all cameras share one image size (a batched render needs one).
    """
    if len(cameras) == 0:
        raise FteError("stack_cameras: no cameras")
    sizes = {c.image_size for c in cameras}
    if len(sizes) != 1:
        raise FteError(f"stack_cameras: cameras differ in image size {sorted(sizes)}")
    return np.stack([c.viewmat for c in cameras]), np.stack([c.K for c in cameras])
