"""Gaussian-splat renderers behind one signature.

Every renderer is a function ``render(means (N,3), quats_wxyz (N,4), scales (N,3), opacities (N,),
sh (N,K,3), viewmat (4,4), K (3,3), width, height, *, background, near, far, sh_degree, antialiased,
camera_model, distortion) ->
RenderResult`` (``rgb`` (H,W,3), ``alpha`` (H,W), ``depth`` (H,W) expected view z). See
:mod:`fte.scene.render.cpu` for the conventions (OpenCV cameras, pixel centres at +0.5).

* ``"cpu"``: numba tile rasterizer, any machine.
* ``"gsplat"``: ``gsplat.rasterization()`` on a CUDA GPU (torch and gsplat imported lazily).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

from ...errors import FteError
from .cpu import RenderResult
from .cpu import render as render_cpu

if TYPE_CHECKING:  # pragma: no cover
    from ...gaussians import GaussianScene
    from ..cameras import Camera

__all__ = ["RenderResult", "get_renderer", "available_renderers", "render_cpu", "render_scene"]

RenderFn = Callable[..., RenderResult]


def available_renderers() -> list[str]:
    """Names of the renderers that can run here (``"cpu"`` always; ``"gsplat"`` with CUDA)."""
    from .gsplat_backend import is_available

    names = ["cpu"]
    if is_available()[0]:
        names.append("gsplat")
    return names


def get_renderer(name: str = "auto") -> RenderFn:
    """The render function called ``name``: ``"cpu"``, ``"gsplat"`` or ``"auto"``.

    ``"auto"`` is gsplat when torch sees a CUDA device and gsplat imports, else the CPU renderer.
    Asking for ``"gsplat"`` where it cannot run raises :class:`~fte.errors.FteError` with the reason.
    """
    from . import gsplat_backend

    if name == "cpu":
        return render_cpu
    if name == "gsplat":
        ok, why = gsplat_backend.is_available()
        if not ok:
            raise FteError(f"renderer 'gsplat' unavailable: {why}")
        return gsplat_backend.render
    if name == "auto":
        return gsplat_backend.render if gsplat_backend.is_available()[0] else render_cpu
    raise FteError(f"unknown renderer {name!r}: expected 'auto', 'cpu' or 'gsplat'")


def render_scene(scene: "GaussianScene", camera: "Camera", renderer: str = "auto", **kw) -> RenderResult:
    """Render ``scene`` into ``camera`` with the renderer named ``renderer`` (kwargs as ``render``;
    ``antialiased`` defaults to the scene's own flag)."""
    fn = get_renderer(renderer)
    kw.setdefault("antialiased", bool(getattr(scene, "antialiased", False)))
    kw.setdefault("camera_model", getattr(camera, "model", "pinhole"))
    kw.setdefault("distortion", getattr(camera, "distortion", None))
    return fn(scene.means, scene.quats_wxyz, scene.scales, scene.opacities, scene.sh,
              camera.viewmat, camera.K, camera.width, camera.height, **kw)
