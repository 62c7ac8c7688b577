"""A task's scene from its config: the Gaussians (procedural or captured) and the density layers.

``build_task_scene`` makes an :class:`~fte.scene.objects.ObjectScene` (procedural for the
built-in examples, or a captured splat aligned to the robot frame with its objects selected) and
indexes it in layers with :func:`fte.scene.layers.task_density_field`.
"""

from __future__ import annotations

from ..config import TaskConfig
from ..errors import FteError
from ..io.splat import read_scene
from ..scene.align import load_transform
from ..scene.layers import TaskScene, task_density_field
from ..scene.objects import (
    ObjectScene,
    objects_from_boxes,
    objects_from_files,
    objects_from_labels,
)
from ..scene.transform import transform_scene

__all__ = ["build_task_scene", "fixture_names"]


def fixture_names(cfg: TaskConfig) -> tuple[str, ...]:
    return tuple(nm for nm, oc in cfg.objects.items() if oc.role == "fixture")


def build_task_scene(cfg: TaskConfig) -> TaskScene | None:
    """The scene of a task (None when the config has no ``scene`` section)."""
    sc = cfg.scene
    if sc is None:
        return None
    if sc.source == "procedural":
        from .example_scene import build_example_scene

        obj = build_example_scene(cfg, plant="plant" in cfg.objects, seed=sc.seed)
    else:
        obj = _captured_scene(cfg)
    fixtures = fixture_names(cfg)
    field = task_density_field(obj, fixtures, ee_radius_m=cfg.avoid.ee_radius_m, voxel_m=cfg.avoid.obstacle_voxel_m,
                               opacity_min=sc.density_opacity_min, k_sigma=sc.density_k_sigma)
    return TaskScene(objects=obj, field=field, fixtures=fixtures)


def _captured_scene(cfg: TaskConfig) -> ObjectScene:
    sc = cfg.scene
    path = cfg.resolve(sc.source)
    if not path.is_file():
        raise FteError(f"scene.source: no such file {path}")
    scene = read_scene(path)
    if scene.n == 0:
        raise FteError(f"scene.source: {path} holds no Gaussians; rendering and obstacle avoidance need a scene")
    if sc.transform is not None:
        scene = transform_scene(scene, load_transform(cfg.resolve(sc.transform)))
    poses = {nm: oc.pose.matrix() for nm, oc in cfg.objects.items()}
    roles = {nm: oc.role for nm, oc in cfg.objects.items()}
    n_sel = sum(bool(x) for x in (sc.object_boxes, sc.object_files, sc.labels))
    if n_sel > 1:
        raise FteError("scene: give objects by one of object_boxes, object_files or labels, not several")
    if sc.object_boxes:
        boxes = {nm: (b.center, b.size_m, b.quat_xyzw) for nm, b in sc.object_boxes.items()}
        return objects_from_boxes(scene, boxes, {k: v for k, v in poses.items() if k in boxes},
                                  roles={k: v for k, v in roles.items() if k in boxes})
    if sc.labels is not None:
        return objects_from_labels(scene, cfg.resolve(sc.labels), dict(sc.label_names),
                                   {v: poses[v] for v in sc.label_names.values() if v in poses},
                                   roles={v: roles.get(v, "obstacle") for v in sc.label_names.values()})
    if sc.object_files:
        files = {nm: cfg.resolve(p) for nm, p in sc.object_files.items()}
        obj = objects_from_files(None, files, {k: poses[k] for k in files if k in poses})
        return ObjectScene(scene, obj.objects)
    return ObjectScene(scene, ())
