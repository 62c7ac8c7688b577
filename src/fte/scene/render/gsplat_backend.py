"""The same ``render(...)`` as :mod:`fte.scene.render.cpu`, on a CUDA GPU through gsplat.

``torch`` and ``gsplat`` are imported inside the functions, so this module imports without them.
:func:`to_gsplat_args` is a pure conversion of our arrays into the keyword arguments of
``gsplat.rasterization()`` (gsplat >= 1.0 signature: ``rasterization(means [N,3], quats [N,4] wxyz,
scales [N,3], opacities [N], colors [N,K,3], viewmats [C,4,4], Ks [C,3,3], width, height,
near_plane, far_plane, radius_clip, eps2d, sh_degree, packed, tile_size, backgrounds [C,D],
render_mode, rasterize_mode, camera_model, ...) -> (render_colors [C,H,W,X], render_alphas
[C,H,W,1], meta)``), testable without CUDA.

Fisheye cameras (``camera_model="fisheye"``): without distortion, gsplat's classic EWA fisheye
projection (equidistant, ``r = f theta``; the CPU renderer's with k1..k4 = 0). With k1..k4, gsplat
takes them only through its unscented-transform path, ``rasterization(..., camera_model="fisheye",
radial_coeffs=[C, 4], with_ut=True, with_eval3d=True)`` (gsplat >= 1.5: "Distortion ... require
``with_ut=True``"), which places and shapes each Gaussian by sigma points through the same
Kannala-Brandt model instead of one Jacobian: centres land at the same pixels, footprints differ
slightly (``benchmarks/gpu_fisheye_check.py`` measures both).

Differences from the CPU renderer that remain (gsplat's kernel constants): gsplat clamps the
per-Gaussian alpha at 0.999 (INRIA and ours: 0.99) and stops a pixel at ``T <= 1e-4`` (ours
``T < 1e-4``). Pixel centres (+0.5), eps2d = 0.3, the Jacobian clamp, SH ``+0.5`` and clamp at 0, and
"ED" depth are the same.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np

from ...errors import FteError
from .cpu import (
    EPS2D,
    FAR_PLANE,
    NEAR_PLANE,
    TILE_SIZE,
    RenderResult,
    _check_args,
    camera_model_args,
    scene_antialiased,
)

if TYPE_CHECKING:  # pragma: no cover
    from ...gaussians import GaussianScene
    from ..cameras import Camera

__all__ = ["render", "render_scene", "to_gsplat_args", "is_available"]


@functools.lru_cache(maxsize=1)
def is_available() -> tuple[bool, str]:
    """``(True, "")`` if torch with CUDA and gsplat import here, else ``(False, reason)`` (cached)."""
    try:
        import torch
    except Exception as e:  # noqa: BLE001 - any import failure means unavailable
        return False, f"torch not importable ({type(e).__name__}: {e})"
    if not torch.cuda.is_available():
        return False, "torch.cuda.is_available() is False"
    try:
        import gsplat  # noqa: F401
    except Exception as e:  # noqa: BLE001
        return False, f"gsplat not importable ({type(e).__name__}: {e})"
    return True, ""


def to_gsplat_args(
    means: np.ndarray,
    quats_wxyz: np.ndarray,
    scales: np.ndarray,
    opacities: np.ndarray,
    sh: np.ndarray,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    sh_degree: int | None = None,
    antialiased: bool = False,
    camera_model: str = "pinhole",
    distortion: Sequence[float] | np.ndarray | None = None,
    torch_module: Any = None,
    device: str = "cuda",
) -> dict[str, Any]:
    """Keyword arguments for ``gsplat.rasterization()`` equivalent to our :func:`render` call.

    Arguments are those of :func:`fte.scene.render.cpu.render` (same shapes and checks). With
    ``torch_module=None`` the array values are numpy arrays (float32); pass the imported ``torch``
    to get tensors on ``device``.

    Returns
    -------
    dict with ``means [N,3]``, ``quats [N,4]`` (wxyz), ``scales [N,3]``, ``opacities [N]``,
    ``colors [N,K,3]`` (SH coefficients), ``viewmats [1,4,4]``, ``Ks [1,3,3]``, ``width``,
    ``height``, ``near_plane``, ``far_plane``, ``radius_clip=0.0``, ``eps2d=0.3``, ``sh_degree``,
    ``packed=False``, ``tile_size=16``, ``backgrounds [1,3]``, ``render_mode="RGB+ED"``,
    ``rasterize_mode`` (``"antialiased"`` if ``antialiased`` else ``"classic"``),
    ``camera_model`` (``"pinhole"`` or ``"fisheye"``); a fisheye with non-zero k1..k4 adds
    ``radial_coeffs [1,4]``, ``with_ut=True`` and ``with_eval3d=True``.
    """
    (means, quats, scales, opacities, sh, deg, viewmat, K, width, height, bg) = _check_args(
        means, quats_wxyz, scales, opacities, sh, viewmat, K, width, height, background, near, far,
        sh_degree)
    fisheye, dist = camera_model_args(camera_model, distortion)
    arrays = {
        "means": means,
        "quats": quats,
        "scales": scales,
        "opacities": opacities,
        "colors": sh,
        "viewmats": viewmat.astype(np.float32)[None],
        "Ks": K.astype(np.float32)[None],
        "backgrounds": bg.astype(np.float32)[None],
    }
    distorted = fisheye and bool(np.any(dist != 0))
    if distorted:
        arrays["radial_coeffs"] = dist.astype(np.float32)[None]
    if torch_module is not None:
        arrays = {k: torch_module.from_numpy(np.ascontiguousarray(v)).to(device) for k, v in arrays.items()}
    return {
        **arrays,
        "width": width,
        "height": height,
        "near_plane": float(near),
        "far_plane": float(far),
        "radius_clip": 0.0,
        "eps2d": EPS2D,
        "sh_degree": deg,
        "packed": False,
        "tile_size": TILE_SIZE,
        "render_mode": "RGB+ED",
        "rasterize_mode": "antialiased" if antialiased else "classic",
        "camera_model": "fisheye" if fisheye else "pinhole",
        **({"with_ut": True, "with_eval3d": True} if distorted else {}),
    }


def render(
    means: np.ndarray,
    quats_wxyz: np.ndarray,
    scales: np.ndarray,
    opacities: np.ndarray,
    sh: np.ndarray,
    viewmat: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    background: Sequence[float] | np.ndarray = (0.0, 0.0, 0.0),
    near: float = NEAR_PLANE,
    far: float = FAR_PLANE,
    sh_degree: int | None = None,
    antialiased: bool = False,
    camera_model: str = "pinhole",
    distortion: Sequence[float] | np.ndarray | None = None,
    device: str = "cuda",
) -> RenderResult:
    """Render with ``gsplat.rasterization()`` on a CUDA device; same arguments and result as
    :func:`fte.scene.render.cpu.render` (``rgb`` (H, W, 3), ``alpha`` (H, W), ``depth`` (H, W)
    expected z; numpy float32, copied back to the host).

    Raises :class:`~fte.errors.FteError` if torch with CUDA or gsplat is missing.
    """
    ok, why = is_available()
    if not ok:
        raise FteError(f"gsplat renderer unavailable: {why}")
    import torch
    from gsplat import rasterization

    kw = to_gsplat_args(means, quats_wxyz, scales, opacities, sh, viewmat, K, width, height,
                        background=background, near=near, far=far, sh_degree=sh_degree, antialiased=antialiased,
                        camera_model=camera_model, distortion=distortion, torch_module=torch, device=device)
    with torch.no_grad():
        colors, alphas, _meta = rasterization(**kw)
    out = colors[0].float().cpu().numpy()
    return RenderResult(
        rgb=np.ascontiguousarray(out[..., :3]),
        alpha=np.ascontiguousarray(alphas[0, ..., 0].float().cpu().numpy()),
        depth=np.ascontiguousarray(out[..., 3]),
    )


def render_scene(scene: "GaussianScene", camera: "Camera", **kw) -> RenderResult:
    """:func:`render` of a :class:`GaussianScene` into a :class:`Camera` (kwargs as :func:`render`;
    ``antialiased`` defaults to the scene's flag)."""
    kw.setdefault("antialiased", scene_antialiased(scene))
    kw.setdefault("camera_model", getattr(camera, "model", "pinhole"))
    kw.setdefault("distortion", getattr(camera, "distortion", None))
    return render(scene.means, scene.quats_wxyz, scene.scales, scene.opacities, scene.sh,
                  camera.viewmat, camera.K, camera.width, camera.height, **kw)
