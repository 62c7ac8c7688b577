"""A task's scene as the core sees it: its Gaussians and density layers (no config here).

:class:`TaskScene` holds an :class:`~fte.scene.objects.ObjectScene` and its
:class:`~fte.scene.density.DensityField`; :func:`task_density_field` indexes the scene in layers
(static obstacles, fixtures, one per movable object). Building a scene from a task config is
:func:`fte.task.scene.build_task_scene`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FteError
from ..gaussians import GaussianScene
from .density import DensityField
from .objects import ObjectScene

__all__ = ["TaskScene", "task_density_field", "labelled", "FIXTURES_LAYER", "STATIC_LAYER"]

#: Layer of supporting surfaces (role ``fixture``: the table), never an obstacle.
FIXTURES_LAYER = "fixtures"
#: Layer of everything static that is an obstacle (clutter, the plant, a cup).
STATIC_LAYER = "static"


@dataclass(frozen=True, eq=False)
class TaskScene:
    """A task's scene and its density field.

    Attributes
    ----------
    objects : ObjectScene
        Background plus movable objects, in the robot base frame.
    field : DensityField
        Layers ``static``, ``fixtures`` and one per movable object.
    fixtures : tuple of str
        Names whose Gaussians form the fixtures layer.
    """

    objects: ObjectScene
    field: DensityField
    fixtures: tuple[str, ...]

    def composed(self, poses: dict | None = None) -> GaussianScene:
        """All Gaussians with objects at ``poses`` (default: their capture poses)."""
        return self.objects.compose(poses)

    def obstacle_points(self, max_points: int = 20000, seed: int = 0) -> np.ndarray:
        """A subsample of the obstacle Gaussians' centres (not fixtures, opacity > 0.3), for plots."""
        sc = self.composed()
        keep = ~labelled(sc, self.fixtures) & (sc.opacities > 0.3)
        pts = sc.means[keep]
        if len(pts) > max_points:
            pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
        return np.asarray(pts, dtype=np.float64)


def labelled(scene: GaussianScene, names) -> np.ndarray:
    """(N,) bool: Gaussians whose label is one of ``names``."""
    idx = [i for i, nm in enumerate(scene.label_names) if nm in set(names)]
    return np.isin(scene.labels, idx)


def task_density_field(obj: ObjectScene, fixtures: tuple[str, ...] = (), *, ee_radius_m: float = 0.02,
                       voxel_m: float = 0.01, opacity_min: float = 0.02, k_sigma: float = 3.0) -> DensityField:
    """Obstacle layers: ``static``, ``fixtures`` and one per movable object.

    Background Gaussians labelled with a fixture's name go to the fixtures layer; the rest of the
    background and the non-movable objects (the plant) to the static layer; every movable object
    is indexed in its own frame so that moving it rebuilds nothing. Each layer is the
    :func:`~fte.scene.obstacles.obstacle_index` of its Gaussians (reduced to ``voxel_m``,
    inflated by ``ee_radius_m``).
    """
    from .obstacles import obstacle_index

    def build(g):
        return obstacle_index(g, ee_radius_m=ee_radius_m, voxel_m=voxel_m, opacity_min=opacity_min, k_sigma=k_sigma)

    bg = obj.background
    is_fix = labelled(bg, fixtures)
    static = GaussianScene.concat([bg.subset(~is_fix)] + [o.placed() for o in obj.objects
                                                           if not o.movable and o.name not in fixtures])
    # Fixtures selected as objects of a captured scene (the table, by label or box) join the layer.
    fix = GaussianScene.concat([bg.subset(is_fix)] + [o.placed() for o in obj.objects if o.name in fixtures])
    layers = {STATIC_LAYER: build(static), FIXTURES_LAYER: build(fix)}
    poses = {}
    for o in obj.objects:
        if o.movable and o.name not in fixtures:
            if o.name in layers:
                raise FteError(f"scene: an object may not be called {o.name!r}")
            layers[o.name] = build(o.gaussians)
            poses[o.name] = o.pose
    return DensityField.from_layers(layers, poses)
