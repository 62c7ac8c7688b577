"""The packaged houseplant capture: a real 3DGS scan, scaled and placed into the robot frame.

"Houseplant" by Marcel Padilla (CC-BY-4.0, see ``fte/examples/assets/PLANT_LICENSE.txt``).
"""

from __future__ import annotations

import functools
import os
from collections.abc import Sequence
from dataclasses import replace
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import input_error
from ..gaussians import GaussianScene
from .objects import SceneObject, as_rigid_pose
from .procedural import positive_number
from .transform import Sim3, normalize_capture

__all__ = ["plant_path", "load_plant", "place_plant", "yaw_pose"]


# ----------------------------------------------------------------------------------------------
# the plant (a real capture)
# ----------------------------------------------------------------------------------------------


def plant_path() -> Path:
    """Path of the packaged houseplant capture, ``fte/examples/assets/plant.splat``.

    "Houseplant" by Marcel Padilla (marcelpadilla/splats), CC-BY-4.0: see ``PLANT_LICENSE.txt``
    beside it; keep that attribution with anything made from it.
    """
    p = resources.files("fte.examples").joinpath("assets", "plant.splat")
    return Path(str(p))


@functools.lru_cache(maxsize=4)
def _unit_plant(path: str, mtime_ns: int, size: int, up: tuple[float, float, float]):
    from ..io.splat import read_scene

    raw = read_scene(path)
    # Upright, base at z = 0, 1 m tall; a height is then a plain scale.
    sim, g = normalize_capture(raw, up=up, target_height_m=1.0, base_at_origin=True)
    # normalize_capture centres the whole plant's box, which the leaves skew; a plant stands on
    # its pot, so centre the footprint instead: the opaque Gaussians of the bottom 5 %.
    foot = (g.opacities >= 0.3) & (g.means[:, 2] < 0.05)
    if foot.sum() >= 20:
        lo, hi = np.quantile(g.means[foot, :2].astype(np.float64), [0.02, 0.98], axis=0)
        shift = Sim3(1.0, None, (-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, 0.0))
        g = replace(g, means=shift.apply(g.means).astype(np.float32))
        sim = shift.compose(sim)
    return sim, g


def load_plant(path: str | os.PathLike | None = None, *, height_m: float = 0.3,
               up: Sequence[float] = (0.0, -1.0, 0.0), max_gaussians: int | None = None,
               min_opacity: float = 0.0) -> GaussianScene:
    """The houseplant capture, upright (+z), ``height_m`` tall, base centre at the origin.

    Parameters
    ----------
    path : path-like, optional
        A capture of a plant (or any object) in any supported format; default :func:`plant_path`.
    height_m : float, m
        Height of the robust extent (1 % to 99 % quantiles of the opaque Gaussians' centres, see
        :func:`~fte.scene.transform.normalize_capture`); its bottom is at z = 0, and the centre
        of the pot's footprint (the opaque Gaussians of the bottom 5 %) at x = y = 0.
    up : (3,)
        The capture's up axis (the shared plant: -y).
    max_gaussians : int, optional
        Keep at most this many Gaussians: those of largest ``opacity * s_1 * s_2`` (their two
        largest scales: what they cover on screen and add to the density), so the plant keeps its
        silhouette while fine, faint detail goes first. The size is measured on the full capture.
    min_opacity : float
        Also drop Gaussians fainter than this.

    Returns
    -------
    GaussianScene
        Object frame of the plant (m), unlabelled. The normalised capture is cached per process
        (read once: about 0.1 s).
    """
    who = "load_plant"
    p = Path(plant_path() if path is None else path)
    if not p.is_file():
        raise input_error(p, None, "no such plant capture")
    h = positive_number(who, "height_m", height_m)
    u = tuple(float(x) for x in np.asarray(up, dtype=np.float64).reshape(-1))
    if len(u) != 3:
        raise input_error(who, "up", f"expected a 3-vector, got {up!r}")
    st = p.stat()
    _, unit = _unit_plant(str(p.resolve()), st.st_mtime_ns, st.st_size, u)
    keep = np.ones(unit.n, bool) if min_opacity <= 0 else unit.opacities >= min_opacity
    idx = np.flatnonzero(keep)
    if max_gaussians is not None:
        k = int(max_gaussians)
        if k < 1:
            raise input_error(who, "max_gaussians", f"expected a positive count, got {max_gaussians!r}")
        if k < len(idx):
            s = np.sort(unit.scales[idx].astype(np.float64), axis=1)
            score = unit.opacities[idx] * s[:, 1] * s[:, 2]
            idx = np.sort(idx[np.argpartition(-score, k - 1)[:k]])
    return GaussianScene(
        means=(unit.means[idx] * np.float32(h)).astype(np.float32),
        quats_wxyz=unit.quats_wxyz[idx].copy(),
        scales=(unit.scales[idx] * np.float32(h)).astype(np.float32),
        opacities=unit.opacities[idx].copy(),
        sh=unit.sh[idx].copy(),
    )


def yaw_pose(position: Sequence[float], yaw: float) -> np.ndarray:
    m = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    m[:2, :2] = [[c, -s], [s, c]]
    m[:3, 3] = position
    return m


def place_plant(height_m: float = 0.3, position: Sequence[float] = (0.56, -0.13, 0.0), yaw: float = 0.0, *,
                path: str | os.PathLike | None = None, max_gaussians: int | None = None,
                min_opacity: float = 0.0, pose: Any = None, name: str = "plant", role: str = "obstacle",
                movable: bool = False, up: Sequence[float] = (0.0, -1.0, 0.0)) -> SceneObject:
    """The houseplant as a scene object standing on a table.

    Parameters
    ----------
    height_m : float, m
    position : (3,) m
        Where the base centre of the pot stands (x, y on the table, z = the table top).
    yaw : float, rad
        Turn about +z.
    path, max_gaussians, min_opacity, up
        See :func:`load_plant`.
    pose : (4, 4), optional
        ``world_from_plant`` (base centre frame); overrides ``position`` and ``yaw``.
    name, role, movable
        Of the returned object (default: ``"plant"``, an obstacle that stays where it is).

    Returns
    -------
    SceneObject
        Gaussians in the plant frame (base centre at the origin, +z up), ``pose`` on the table.
    """
    who = "place_plant"
    if pose is None:
        pos = np.asarray(position, dtype=np.float64)
        if pos.shape != (3,) or not np.all(np.isfinite(pos)):
            raise input_error(who, "position", f"expected (x, y, z) in m, got {position!r}")
        if not np.isfinite(yaw):
            raise input_error(who, "yaw", f"expected an angle in rad, got {yaw!r}")
        pose = yaw_pose(pos, float(yaw))
    g = load_plant(path, height_m=height_m, up=up, max_gaussians=max_gaussians, min_opacity=min_opacity)
    return SceneObject(name, g, as_rigid_pose(pose, f"{who}: pose"), role, movable)
