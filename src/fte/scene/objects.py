"""Named objects in a Gaussian scene: a static background plus rigid objects that can be moved.

An :class:`ObjectScene` holds the static part of a scene (in the world frame, i.e. the robot base
frame once aligned) and a tuple of :class:`SceneObject` s, each a set of Gaussians in the object's
own frame with its ``world_from_object`` pose at capture time. :meth:`ObjectScene.compose` places
every object at a (new) pose and returns one :class:`~fte.gaussians.GaussianScene` whose
``labels`` / ``label_names`` name the object each Gaussian belongs to, ready for rendering or for
:class:`~fte.scene.density.DensityField` (see :meth:`ObjectScene.density_field`, which indexes each
movable object in its own frame so that moving it rebuilds nothing).

Objects come from a captured scene by per-Gaussian labels (:func:`objects_from_labels`), by
oriented boxes (:func:`objects_from_boxes`, :func:`select_box`), or from separate files, one per
object (:func:`objects_from_files`); procedural ones from :mod:`fte.scene.procedural`.

Poses are (4, 4) rigid ``world_from_object`` transforms in m.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError, input_error
from ..gaussians import GaussianScene
from .transform import Sim3, transform_scene

__all__ = [
    "SceneObject",
    "ObjectScene",
    "ROLES",
    "as_rigid_pose",
    "empty_scene",
    "select_box",
    "objects_from_labels",
    "objects_from_boxes",
    "objects_from_files",
    "read_labels",
]

#: Object roles, as in :class:`fte.config.ObjectConfig`.
ROLES = ("manipulated", "target", "obstacle", "fixture")

# Tolerance on a pose's scale and orthonormality: poses come from configs and float32 files.
_RIGID_TOL = 1e-5


def as_rigid_pose(pose: Any, where: str = "pose") -> np.ndarray:
    """Validate a rigid ``world_from_object`` transform: (4, 4) float64, ``[[R, t], [0, 1]]``.

    Also accepts a :class:`~fte.scene.transform.Sim3` of scale 1. Raises :class:`FteError`
    naming ``where`` otherwise.
    """
    if isinstance(pose, Sim3):
        pose = pose.matrix()
    m = np.asarray(pose, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise input_error(where, None, f"expected a finite (4, 4) rigid transform, got shape {m.shape}")
    if np.abs(m[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise input_error(where, "last row", f"expected [0, 0, 0, 1], got {m[3].tolist()}")
    r = m[:3, :3]
    err = np.abs(r @ r.T - np.eye(3)).max()
    if err > _RIGID_TOL or np.linalg.det(r) <= 0:
        raise input_error(where, None, f"not a rigid transform (max |R R^T - I| = {err:.3g}, "
                                       f"det = {np.linalg.det(r):.6g}); expected a rotation and a translation")
    return m.copy()


def _sim3(pose: np.ndarray) -> Sim3:
    return Sim3(1.0, pose[:3, :3], pose[:3, 3])


def empty_scene(sh_k: int = 1) -> GaussianScene:
    """A scene with no Gaussians (``sh`` of shape ``(0, sh_k, 3)``)."""
    z = np.zeros
    return GaussianScene(z((0, 3), np.float32), z((0, 4), np.float32), z((0, 3), np.float32),
                         z((0,), np.float32), z((0, sh_k, 3), np.float32))


def _unlabelled(scene: GaussianScene) -> GaussianScene:
    return replace(scene, labels=np.full(scene.n, -1, np.int32), label_names=())


@dataclass(frozen=True, eq=False)
class SceneObject:
    """A rigid object: its Gaussians in its own frame and where it was at capture time.

    Attributes
    ----------
    name : str
        Unique within a scene; the label its Gaussians get when composed.
    gaussians : GaussianScene
        In the object frame (m). Its own labels are ignored.
    pose : (4, 4) float64
        ``world_from_object`` at capture time (rigid, m).
    role : str
        One of :data:`ROLES`.
    movable : bool
        Whether the object moves between / during demos (it then gets its own density layer);
        static objects (the plant, obstacles) stay at ``pose`` unless a pose is given anyway.
    """

    name: str
    gaussians: GaussianScene
    pose: np.ndarray = None  # type: ignore[assignment]
    role: str = "manipulated"
    movable: bool = True

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise input_error("SceneObject", "name", f"expected a non-empty string, got {self.name!r}")
        if not isinstance(self.gaussians, GaussianScene):
            raise input_error(f"SceneObject {self.name!r}", "gaussians", "expected a GaussianScene")
        pose = np.eye(4) if self.pose is None else as_rigid_pose(self.pose, f"SceneObject {self.name!r}: pose")
        pose.setflags(write=False)
        object.__setattr__(self, "pose", pose)
        if self.role not in ROLES:
            raise input_error(f"SceneObject {self.name!r}", "role", f"expected one of {ROLES}, got {self.role!r}")
        object.__setattr__(self, "movable", bool(self.movable))
        object.__setattr__(self, "_at_pose", None)

    # The placement at the capture pose is cached (a 100k-Gaussian capture takes ~0.1 s to turn,
    # and static objects are composed at that pose every frame); it is not pickled.
    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_at_pose"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.__dict__["_at_pose"] = None

    @property
    def n(self) -> int:
        return self.gaussians.n

    def placed(self, pose: Any = None) -> GaussianScene:
        """The object's Gaussians in the world frame at ``pose`` (default: its capture pose).

        Means, orientations and SH coefficients are transformed (rigid
        :func:`~fte.scene.transform.transform_scene`); every Gaussian is labelled ``name``.
        The result at the capture pose is cached and read-only.
        """
        m = self.pose if pose is None else as_rigid_pose(pose, f"pose of {self.name!r}")
        at_capture = np.array_equal(m, self.pose)
        if at_capture and self._at_pose is not None:
            return self._at_pose
        g = self.gaussians
        if not np.array_equal(m, np.eye(4)):
            g = transform_scene(g, _sim3(m))
        g = replace(g, labels=np.zeros(g.n, np.int32), label_names=(self.name,))
        if at_capture:
            if g.means is self.gaussians.means:  # identity pose: do not freeze the caller's arrays
                g = replace(g, means=g.means.copy(), quats_wxyz=g.quats_wxyz.copy(), scales=g.scales.copy(),
                            opacities=g.opacities.copy(), sh=g.sh.copy())
            for a in (g.means, g.quats_wxyz, g.scales, g.opacities, g.sh, g.labels):
                a.setflags(write=False)
            object.__setattr__(self, "_at_pose", g)
        return g

    def with_pose(self, pose: Any) -> "SceneObject":
        """The same object, captured at another pose (its Gaussians are unchanged)."""
        return replace(self, pose=pose)


@dataclass(frozen=True, eq=False)
class ObjectScene:
    """A static background and named rigid objects.

    Attributes
    ----------
    background : GaussianScene
        World frame (m). May carry labels of its own (e.g. ``"table"``, static obstacles); they
        are kept by :meth:`compose`.
    objects : tuple of SceneObject
        Unique names.
    """

    background: GaussianScene
    objects: tuple[SceneObject, ...] = ()

    def __post_init__(self):
        if not isinstance(self.background, GaussianScene):
            raise input_error("ObjectScene", "background", "expected a GaussianScene")
        objs = tuple(self.objects)
        for o in objs:
            if not isinstance(o, SceneObject):
                raise input_error("ObjectScene", "objects", f"expected SceneObjects, got {type(o).__name__}")
        names = [o.name for o in objs]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise input_error("ObjectScene", "objects", f"duplicate object names {dup}")
        object.__setattr__(self, "objects", objs)

    # -- access ----------------------------------------------------------------------------------

    @property
    def object_names(self) -> tuple[str, ...]:
        """Names of the objects, in order."""
        return tuple(o.name for o in self.objects)

    @property
    def movable_names(self) -> tuple[str, ...]:
        """Names of the objects with ``movable=True``."""
        return tuple(o.name for o in self.objects if o.movable)

    @property
    def poses(self) -> dict[str, np.ndarray]:
        """Capture pose of every object, name -> (4, 4)."""
        return {o.name: o.pose for o in self.objects}

    @property
    def n(self) -> int:
        """Total number of Gaussians (background and all objects)."""
        return self.background.n + sum(o.n for o in self.objects)

    def get(self, name: str) -> SceneObject:
        """The object called ``name`` (raises :class:`FteError` naming the known ones)."""
        for o in self.objects:
            if o.name == name:
                return o
        raise input_error("ObjectScene", "name", f"no object {name!r}; objects: {list(self.object_names)}")

    def __contains__(self, name: object) -> bool:
        return name in self.object_names

    def with_objects(self, objects: Iterable[SceneObject]) -> "ObjectScene":
        """A scene with these objects added (replacing objects of the same name)."""
        new = list(objects)
        names = {o.name for o in new}
        return replace(self, objects=tuple(o for o in self.objects if o.name not in names) + tuple(new))

    def _selection(self, include, exclude, who: str) -> list[SceneObject]:
        known = set(self.object_names)
        for field, group in (("include", include or ()), ("exclude", exclude or ())):
            if isinstance(group, str):
                raise input_error(who, field, f"expected a collection of names, got the string {group!r}")
            bad = sorted(set(group) - known)
            if bad:
                raise input_error(who, field, f"unknown objects {bad}; objects: {list(self.object_names)}")
        inc = None if include is None else set(include)
        exc = set(exclude or ())
        return [o for o in self.objects if (inc is None or o.name in inc) and o.name not in exc]

    # -- composition -----------------------------------------------------------------------------

    def compose(self, poses: Mapping[str, Any] | None = None, include: Iterable[str] | None = None,
                exclude: Iterable[str] = (), *, background: bool = True) -> GaussianScene:
        """One world-frame scene with every selected object at its pose.

        Parameters
        ----------
        poses : mapping name -> (4, 4), optional
            ``world_from_object`` per object (rigid, m); objects not named stay at their capture
            pose. Naming an object that is not in the scene is an error.
        include : names, optional
            Only these objects (default: all).
        exclude : names
            Leave these out (e.g. the grasped object, for a render without it).
        background : bool
            Include the static background (default).

        Returns
        -------
        GaussianScene
            Background first, then the objects in order. ``label_names`` are the background's
            names followed by the objects' names; each object's Gaussians carry its label.
        """
        who = "ObjectScene.compose"
        poses = dict(poses or {})
        bad = sorted(set(poses) - set(self.object_names))
        if bad:
            raise input_error(who, "poses", f"unknown objects {bad}; objects: {list(self.object_names)}")
        parts = [self.background] if background else []
        parts += [o.placed(poses.get(o.name)) for o in self._selection(include, exclude, who)]
        if not parts:
            return empty_scene(self.background.sh.shape[1])
        # Background label names first, then objects, so a background label keeps its number.
        return GaussianScene.concat(parts)

    def density_field(self, poses: Mapping[str, Any] | None = None, *, static_layer: str = "static",
                      **build_kwargs: Any):
        """A :class:`~fte.scene.density.DensityField`: one static layer, one per movable object.

        The static layer holds the background and the non-movable objects (placed at their poses);
        each movable object is indexed in its own frame with its pose (``poses`` or the capture
        pose), so moving it later is :meth:`DensityField.with_pose` and rebuilds nothing.
        ``build_kwargs`` go to :func:`~fte.scene.density.build_density_index`.
        """
        from .density import DensityField, build_density_index

        who = "ObjectScene.density_field"
        if static_layer in self.movable_names:
            raise input_error(who, "static_layer", f"{static_layer!r} is also an object's name")
        poses = dict(poses or {})
        bad = sorted(set(poses) - set(self.movable_names))
        if bad:
            raise input_error(who, "poses", f"not movable objects of the scene: {bad}; "
                                            f"movable: {list(self.movable_names)}")
        static = GaussianScene.concat([self.background] + [o.placed() for o in self.objects if not o.movable])
        layers = {static_layer: build_density_index(static, **build_kwargs)}
        layer_poses = {}
        for o in self.objects:
            if o.movable:
                layers[o.name] = build_density_index(o.gaussians, **build_kwargs)
                layer_poses[o.name] = as_rigid_pose(poses.get(o.name, o.pose), f"{who}: poses[{o.name!r}]")
        return DensityField.from_layers(layers, layer_poses)


# ----------------------------------------------------------------------------------------------
# selecting objects in a captured scene
# ----------------------------------------------------------------------------------------------


def _rotation_matrix(rotation: Any, where: str) -> np.ndarray:
    """None, a scipy Rotation, a (3, 3) matrix or a (4,) quat_xyzw -> (3, 3)."""
    if rotation is None:
        return np.eye(3)
    if isinstance(rotation, Rotation):
        if not rotation.single:
            raise input_error(where, "rotation", "expected a single rotation")
        return rotation.as_matrix()
    r = np.asarray(rotation, dtype=np.float64)
    if r.shape == (4,):
        if not np.all(np.isfinite(r)) or np.linalg.norm(r) < 1e-12:
            raise input_error(where, "rotation", "expected a non-zero finite quat_xyzw")
        return Rotation.from_quat(r).as_matrix()
    if r.shape == (3, 3):
        return as_rigid_pose(np.block([[r, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]),
                             f"{where}: rotation")[:3, :3]
    raise input_error(where, "rotation", f"expected None, a Rotation, a 3x3 matrix or quat_xyzw (4,), "
                                         f"got shape {r.shape}")


def select_box(scene: GaussianScene | np.ndarray, center: Sequence[float], size: Sequence[float],
               rotation: Any = None) -> np.ndarray:
    """Which Gaussians have their centre inside an oriented box.

    Parameters
    ----------
    scene : GaussianScene or (N, 3) points
        World frame (m).
    center : (3,) m
        Box centre.
    size : (3,) m
        Full edge lengths along the box's own axes (``>= 0``).
    rotation : None, scipy Rotation, (3, 3) matrix or (4,) quat_xyzw
        ``world_from_box`` rotation (its columns are the box axes); default axis-aligned.

    Returns
    -------
    (N,) bool
        ``|R^T (mu - center)|_i <= size_i / 2`` for every axis (boundary included).
    """
    who = "select_box"
    pts = scene.means if isinstance(scene, GaussianScene) else np.asarray(scene)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise input_error(who, "scene", f"expected a GaussianScene or (N, 3) points, got shape {pts.shape}")
    c = np.asarray(center, dtype=np.float64)
    s = np.asarray(size, dtype=np.float64)
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise input_error(who, "center", f"expected 3 finite numbers, got {center!r}")
    if s.shape != (3,) or not np.all(np.isfinite(s)) or s.min() < 0:
        raise input_error(who, "size", f"expected 3 lengths >= 0, got {size!r}")
    r = _rotation_matrix(rotation, who)
    local = (pts.astype(np.float64) - c) @ r   # row-wise R^T (p - c)
    return np.all(np.abs(local) <= s / 2, axis=1)


def read_labels(path: str | os.PathLike, n: int | None = None) -> np.ndarray:
    """Per-Gaussian integer labels from ``.npy`` or ``.txt`` (one integer a line).

    Parameters
    ----------
    path : path-like
    n : int, optional
        Expected number of labels (the scene's Gaussians).

    Returns
    -------
    (N,) int64
    """
    p = Path(path)
    if not p.is_file():
        raise input_error(p, None, "no such label file")
    ext = p.suffix.lower()
    try:
        if ext == ".npy":
            a = np.load(p, allow_pickle=False)
        elif ext == ".txt":
            a = np.loadtxt(p, dtype=np.float64, ndmin=1, comments="#")
        else:
            raise input_error(p, None, f"unknown label file type {ext!r}; expected .npy or .txt")
    except (ValueError, OSError) as e:
        if isinstance(e, FteError):
            raise
        raise input_error(p, "labels", f"not readable as integers: {e}") from None
    return _check_labels(p, a, n)


def _check_labels(source, a: Any, n: int | None) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise input_error(source, "labels", f"expected one label per Gaussian, shape (N,), got {a.shape}")
    if n is not None and len(a) != n:
        raise input_error(source, "labels", f"{len(a)} labels for a scene of {n} Gaussians")
    if a.dtype.kind == "f":
        if not np.all(np.isfinite(a)) or np.any(a != np.round(a)):
            raise input_error(source, "labels", "expected integers")
    elif a.dtype.kind not in "iub":
        raise input_error(source, "labels", f"expected integers, got dtype {a.dtype}")
    return a.astype(np.int64)


def _default_frame(means: np.ndarray, quantile: float = 0.01) -> np.ndarray:
    """Axis-aligned frame at the centroid of ``means`` (x, y) with z at their low quantile."""
    m = np.eye(4)
    if len(means):
        p = means.astype(np.float64)
        m[:3, 3] = (p[:, 0].mean(), p[:, 1].mean(), np.quantile(p[:, 2], quantile))
    return m


def _to_object_frame(g: GaussianScene, pose: np.ndarray) -> GaussianScene:
    return _unlabelled(transform_scene(g, _sim3(pose).inverse()))


def _roles(roles: Mapping[str, str] | str | None, names: Iterable[str], who: str) -> dict[str, str]:
    names = list(names)
    if roles is None or isinstance(roles, str):
        r = {nm: roles or "manipulated" for nm in names}
    else:
        bad = sorted(set(roles) - set(names))
        if bad:
            raise input_error(who, "roles", f"unknown objects {bad}")
        r = {nm: roles.get(nm, "manipulated") for nm in names}
    for nm, v in r.items():
        if v not in ROLES:
            raise input_error(who, f"roles[{nm!r}]", f"expected one of {ROLES}, got {v!r}")
    return r


def objects_from_labels(scene: GaussianScene, labels: np.ndarray | str | os.PathLike | None = None,
                        names: Mapping[int, str] | None = None, poses: Mapping[str, Any] | None = None, *,
                        roles: Mapping[str, str] | str | None = None, quantile: float = 0.01) -> ObjectScene:
    """Split a captured scene into objects by a per-Gaussian label.

    Parameters
    ----------
    scene : GaussianScene
        World frame (m).
    labels : (N,) int array, or a path to ``.npy`` / ``.txt`` (one integer a line), optional
        Default: ``scene.labels`` (with ``names`` defaulting to ``scene.label_names``), so a
        composed scene splits back into its objects.
    names : mapping int -> str
        The labels that are objects, and their names. Gaussians with any other label (e.g. -1)
        form the background.
    poses : mapping name -> (4, 4), optional
        ``world_from_object`` of each object at capture time. Default: axis-aligned, at the
        centroid of the object's Gaussian centres in x and y and at the ``quantile`` (1 %) of
        their z (the object's bottom), so an object placed at a new pose stands on what it
        stood on.
    roles : mapping name -> role, or one role for all, optional
        Default ``"manipulated"``.
    quantile : float

    Returns
    -------
    ObjectScene
        The background keeps no labels; each object's Gaussians are in its frame.
    """
    who = "objects_from_labels"
    if not isinstance(scene, GaussianScene):
        raise input_error(who, "scene", "expected a GaussianScene")
    if labels is None:
        lab = scene.labels.astype(np.int64)
        if names is None:
            names = dict(enumerate(scene.label_names))
    elif isinstance(labels, (str, os.PathLike)):
        lab = read_labels(labels, scene.n)
    else:
        lab = _check_labels(who, labels, scene.n)
    if names is None:
        raise input_error(who, "names", "expected a mapping label -> object name")
    names = dict(names)
    for k, v in names.items():
        if not isinstance(v, str) or not v:
            raise input_error(who, f"names[{k!r}]", f"expected a non-empty name, got {v!r}")
    vals = list(names.values())
    dup = sorted({v for v in vals if vals.count(v) > 1})
    if dup:
        raise input_error(who, "names", f"several labels share the names {dup}")
    poses = dict(poses or {})
    bad = sorted(set(poses) - set(vals))
    if bad:
        raise input_error(who, "poses", f"unknown objects {bad}; objects: {vals}")
    role = _roles(roles, vals, who)
    is_obj = np.isin(lab, np.array(list(names), dtype=np.int64))
    objects = []
    for k, nm in names.items():
        g = scene.subset(lab == k)
        pose = as_rigid_pose(poses[nm], f"{who}: poses[{nm!r}]") if nm in poses else _default_frame(g.means, quantile)
        objects.append(SceneObject(nm, _to_object_frame(g, pose), pose, role[nm]))
    return ObjectScene(_unlabelled(scene.subset(~is_obj)), tuple(objects))


def objects_from_boxes(scene: GaussianScene, boxes: Mapping[str, Sequence[Any]],
                       poses: Mapping[str, Any] | None = None, *,
                       roles: Mapping[str, str] | str | None = None, quantile: float = 0.01) -> ObjectScene:
    """Split a captured scene into objects by oriented boxes (see :func:`select_box`).

    Parameters
    ----------
    scene : GaussianScene
    boxes : mapping name -> (center (3,), size (3,)[, rotation])
        A Gaussian inside several boxes goes to the first of them (in mapping order).
    poses, roles, quantile
        As in :func:`objects_from_labels` (default frame: centroid, bottom quantile, axis-aligned).
    """
    who = "objects_from_boxes"
    if not isinstance(scene, GaussianScene):
        raise input_error(who, "scene", "expected a GaussianScene")
    lab = np.full(scene.n, -1, np.int64)
    names = {}
    for i, (nm, box) in enumerate(boxes.items()):
        if not isinstance(box, (tuple, list)) or len(box) not in (2, 3):
            raise input_error(who, f"boxes[{nm!r}]", "expected (center, size) or (center, size, rotation)")
        m = select_box(scene, box[0], box[1], box[2] if len(box) == 3 else None)
        lab[m & (lab < 0)] = i
        names[i] = nm
    return objects_from_labels(scene, lab, names, poses, roles=roles, quantile=quantile)


def objects_from_files(background_path: str | os.PathLike | None, objects: Mapping[str, str | os.PathLike],
                       poses: Mapping[str, Any] | None = None, *, roles: Mapping[str, str] | str | None = None,
                       movable: Mapping[str, bool] | None = None, **read_kwargs: Any) -> ObjectScene:
    """An object scene from files: the background and each object in its own (``.ply``/``.splat``/``.spz``).

    Parameters
    ----------
    background_path : path-like or None
        The static scene, world frame (None: no background).
    objects : mapping name -> path
        Each object's Gaussians in the object's own frame.
    poses : mapping name -> (4, 4), optional
        ``world_from_object`` at capture time (default identity).
    roles : mapping name -> role, or one role for all, optional
    movable : mapping name -> bool, optional
        Default True.
    **read_kwargs
        Passed to :func:`fte.io.splat.read_scene`.
    """
    from ..io.splat import read_scene

    who = "objects_from_files"
    poses = dict(poses or {})
    movable = dict(movable or {})
    names = list(objects)
    for field, d in (("poses", poses), ("movable", movable)):
        bad = sorted(set(d) - set(names))
        if bad:
            raise input_error(who, field, f"unknown objects {bad}; objects: {names}")
    role = _roles(roles, names, who)
    bg = empty_scene() if background_path is None else _unlabelled(read_scene(background_path, **read_kwargs))
    objs = []
    for nm, path in objects.items():
        g = _unlabelled(read_scene(path, **read_kwargs))
        pose = as_rigid_pose(poses[nm], f"{who}: poses[{nm!r}]") if nm in poses else np.eye(4)
        objs.append(SceneObject(nm, g, pose, role[nm], movable.get(nm, True)))
    return ObjectScene(bg, tuple(objs))
