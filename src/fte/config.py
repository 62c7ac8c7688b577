"""The task configuration (pydantic), loaded from YAML: the top layer's one reading of a task.

Paths in a config file are relative to the file's directory. Unknown keys are errors, so a typo
never silently falls back to a default. Angles are in degrees where the field name says so
(``rot_sigma_deg``); everything else is SI (m, s, rad).

Sections that a lower layer consumes are that layer's own option types, embedded here
unchanged (one definition per option set, see :mod:`fte.options`): ``segmentation`` is
:class:`~fte.motion.segment.SegmentOptions`, ``dmp`` :class:`~fte.motion.skill.DMPOptions`,
``avoid`` :class:`~fte.motion.avoid.AvoidOptions`, ``perturb``
:class:`~fte.motion.perturb.PerturbOptions`, ``writing`` :class:`~fte.evaluate.WritingOptions`,
``planner`` :class:`~fte.baselines.planner.PlannerOptions`, ``trajopt``
:class:`~fte.baselines.trajopt.TrajOptOptions`, ``success`` a list of
:class:`~fte.metrics.task.SuccessPredicate`, ``task_check``
:class:`~fte.metrics.task.TaskCheckOptions`. The rest (objects, segments, scene, cameras,
render, output, synth) is read by :mod:`fte.task`, which turns it into typed plans.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from .baselines.mplib import MplibOptions
from .baselines.planner import PlannerOptions
from .baselines.trajopt import TrajOptOptions
from .errors import FteError
from .evaluate import WritingOptions
from .io.atomic import atomic_path
from .metrics.task import SuccessPredicate, TaskCheckOptions
from .motion.avoid import AvoidOptions
from .motion.perturb import PerturbOptions, TimeScale
from .motion.retime import RetimeOptions
from .motion.segment import SegmentOptions
from .motion.skill import DMPOptions
from .options import Bounded, Pose, Vec3, format_validation
from .options import OptionsModel as _Model
from .robot.model import RobotOptions, robot_preset

__all__ = [
    "Pose",
    "Bounded",
    "TimeScale",
    "ObjectConfig",
    "SegmentConfig",
    "SynthConfig",
    "SegmentAvoid",
    "BoxSelect",
    "SceneConfig",
    "LookAt",
    "CameraConfig",
    "GripperRenderConfig",
    "RenderConfig",
    "OutputConfig",
    "RobotOptions",
    "TaskConfig",
    "load_config",
    "config_from_dict",
    "dump_config",
]

class ObjectConfig(_Model):
    """A named object of the task: its pose, and (for building scenes) its shape.

    ``moves_with``: another object whose perturbation this one shares (clutter around a box moves
    with the box, so a perturbed scene stays physically consistent).
    """

    pose: Pose = Pose()
    moves_with: str | None = None
    shape: Literal["box", "cylinder", "plane", "sphere", "none"] = "none"
    size_m: Vec3 = (0.0, 0.0, 0.0)
    color: tuple[float, float, float] = (0.6, 0.6, 0.6)
    role: Literal["manipulated", "target", "obstacle", "fixture"] = "fixture"


class SegmentAvoid(_Model):
    """Per-segment obstacle handling.

    enabled: the density coupling in this segment (None: the task's ``avoid.enabled``).
    exclude: objects that are not obstacles in this segment (None: the segment's own object, the
    previous segment's object, and manipulated objects while the gripper is closed).
    """

    enabled: bool | None = None
    exclude: list[str] | None = None


class SegmentConfig(_Model):
    """Per-segment settings (by segment index, in order)."""

    label: str = ""
    object: str | None = None
    goal_noise: Bounded | None = None
    avoid: SegmentAvoid = SegmentAvoid()
    attach: list[str] | None = None


class LookAt(_Model):
    """Camera placement by eye and target, robot base frame, m."""

    eye: Vec3
    target: Vec3
    up: Vec3 = (0.0, 0.0, 1.0)


class SensorSize(_Model):
    """The sensor's own image size, pixels (a camera rendered there and shrunk to its output size)."""

    width: int = Field(..., ge=8, le=8192)
    height: int = Field(..., ge=8, le=8192)


class CameraConfig(_Model):
    """A camera: scene-mounted (``mount: world``, placed by ``look_at`` or ``pose`` =
    world_from_camera), on the wrist (``mount: wrist``, ``pose`` = end_effector_from_camera, the
    hand-eye transform) or rigid with a robot link (``mount: link``, ``link`` a URDF link name,
    ``pose`` = link_from_camera; posed per frame by forward kinematics of the demo's joints, so it
    needs a ``robot``; the base link, e.g. the Spot's ``body``, is a fixed camera). OpenCV axes (x
    right, y down, z forward). ``perturb``: a bounded per-demo viewpoint change about the camera's
    centre (world cameras); ``jitter``: per-frame noise on top.

    ``model``: ``pinhole`` or ``fisheye`` (Kannala-Brandt / OpenCV fisheye, ``distortion`` =
    ``[k1, k2, k3, k4]``; Spot's ``kannala_brandt`` body cameras). ``sensor``: render at the
    sensor's size (``intrinsics`` are then the sensor's) and shrink to ``width x height`` by area
    averaging (OpenCV ``INTER_AREA``, as the Spot rollout does). ``color: gray``: the sensor gives
    luma (OpenCV ``RGB2GRAY``), stored in all three channels (``GRAY2BGR``), as a greyscale Spot
    body camera reaches a policy through the SDK and the authors' ``image_to_cv``.
    """

    name: str
    mount: Literal["world", "wrist", "link"] = "world"
    #: The robot link (URDF link name) a ``mount: link`` camera is fixed to.
    link: str | None = None
    width: int = Field(320, ge=8, le=4096)
    height: int = Field(240, ge=8, le=4096)
    fov_y_deg: float = Field(60.0, gt=1.0, lt=179.0)
    intrinsics: tuple[float, float, float, float] | None = None
    model: Literal["pinhole", "fisheye"] = "pinhole"
    distortion: tuple[float, float, float, float] | None = None
    sensor: SensorSize | None = None
    color: Literal["rgb", "gray"] = "rgb"
    look_at: LookAt | None = None
    pose: Pose | None = None
    perturb: Bounded | None = None
    jitter: Bounded | None = None
    #: Dataset key of the camera's images: demos.h5 ``obs/<key>``, zarr ``data/rgb_<key>``
    #: (default ``images_<i>``, i = the camera's position in ``cameras``).
    key: str | None = Field(None, pattern=r"^[A-Za-z0-9_.\-]+$")

    @model_validator(mode="after")
    def _placement(self):
        if self.mount == "world" and (self.look_at is None) == (self.pose is None):
            raise ValueError(f"camera {self.name!r}: give exactly one of look_at or pose")
        if self.mount in ("wrist", "link") and self.look_at is not None:
            raise ValueError(f"camera {self.name!r}: a {self.mount} camera is placed by pose "
                             f"({'end effector' if self.mount == 'wrist' else 'link'} to camera)")
        if (self.mount == "link") != (self.link is not None):
            raise ValueError(f"camera {self.name!r}: 'link' names the robot link of a 'mount: link' camera "
                             f"(and only of one)")
        if self.distortion is not None and self.model != "fisheye":
            raise ValueError(f"camera {self.name!r}: 'distortion' (k1..k4) is for model: fisheye")
        if self.sensor is not None and (self.sensor.width < self.width or self.sensor.height < self.height):
            raise ValueError(f"camera {self.name!r}: the output size {self.width}x{self.height} must not exceed "
                             f"the sensor's {self.sensor.width}x{self.sensor.height} (area resizing shrinks)")
        return self

    @property
    def render_size(self) -> tuple[int, int]:
        """``(width, height)`` the camera is rendered at: the sensor's, else the output's."""
        return (self.sensor.width, self.sensor.height) if self.sensor is not None else (self.width, self.height)


class GripperRenderConfig(_Model):
    """The rendered gripper: ``procedural`` or a splat file in the end-effector frame."""

    source: str = "procedural"
    open_m: float = Field(0.08, gt=0)
    closed_m: float = Field(0.012, ge=0)


class RenderConfig(_Model):
    """Rendering of camera images (needs ``scene`` and ``cameras``)."""

    enabled: bool = True
    rate_hz: float = Field(10.0, gt=0)
    renderer: Literal["auto", "cpu", "gsplat"] = "auto"
    background: tuple[float, float, float] = (0.93, 0.93, 0.95)
    gripper: GripperRenderConfig = GripperRenderConfig()
    #: Render the robot's arm (its URDF's visual meshes, posed per frame) and its own gripper
    #: instead of ``gripper`` (None: when the task has a ``robot``).
    robot: bool | None = None


class OutputConfig(_Model):
    """Dataset formats written besides demos.h5, and their layouts (:mod:`fte.io.actions`)."""

    formats: list[Literal["dp-zarr", "lerobot"]] = []
    lerobot_codec: Literal["h264", "av1"] = "h264"
    task_text: str | None = None
    #: 6D rotation layout of states and actions: first two columns of R (the paper's) or rows.
    rot6d: Literal["columns", "rows"] = "columns"
    #: Action layout: ``delta`` (the paper's) or ``absolute`` next target poses.
    action: Literal["delta", "absolute"] = "delta"
    #: Keep rendered images in demos.h5 too (the paper's HDF5-to-zarr converter reads them there).
    h5_images: bool = False
    #: Compressor of the zarr's images: lossless ``blosc`` or lossy ``jpegxl`` (needs imagecodecs).
    image_codec: Literal["blosc", "jpegxl"] = "blosc"
    #: JPEG XL quality, 1..100 (JPEG-style; default 92; 100 = lossless); only with ``jpegxl``.
    image_quality: int | None = Field(None, ge=1, le=100)
    #: Channel order of the images in dataset.zarr and demos.h5: ``rgb``, or ``bgr`` (OpenCV's, what
    #: the Spot recorder stores and the authors' rollout feeds its policy). LeRobot is always RGB.
    channel_order: Literal["rgb", "bgr"] = "rgb"

    @model_validator(mode="after")
    def _image_quality(self):
        if self.image_quality is not None and self.image_codec != "jpegxl":
            raise ValueError(f"image_quality applies to image_codec 'jpegxl', not {self.image_codec!r}")
        return self


class BoxSelect(_Model):
    """An oriented box selecting an object's Gaussians in a captured scene (scene frame after alignment)."""

    center: Vec3
    size_m: Vec3
    quat_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


class SceneConfig(_Model):
    """The 3DGS scene.

    source: ``procedural`` (built from ``objects``: the built-in examples) or a ``.ply`` /
    ``.splat`` / ``.spz`` file. ``transform``: the scene-to-robot Sim(3) written by ``fte align``.
    Objects of a captured scene come from ``object_boxes``, ``object_files`` (one splat per object,
    in the object's frame, placed at its ``objects.<name>.pose``), or ``labels`` (one integer per
    Gaussian, ``.npy`` or text) with ``label_names``. An object named ``plant`` in a procedural
    scene places the packaged houseplant capture (its ``size_m[2]`` is the height).
    """

    source: str = "procedural"
    transform: Path | None = None
    object_boxes: dict[str, BoxSelect] = {}
    object_files: dict[str, Path] = {}
    labels: Path | None = None
    label_names: dict[int, str] = {}
    density_k_sigma: float = Field(3.0, gt=0)
    density_opacity_min: float = Field(0.02, ge=0, lt=1)
    seed: int = 0


class SynthConfig(_Model):
    num_demos: int = Field(256, ge=1)
    seed: int = Field(0, ge=0, lt=2**63)  # stored as an int64 HDF5 attribute
    include_expert: bool = False
    batch_size: int = Field(256, ge=1)


class TaskConfig(_Model):
    """A task: the expert demo, how to segment and model it, and what to vary."""

    name: str = "task"
    description: str = ""
    expert: Path
    demo_key: str | None = None
    segmentation: SegmentOptions = SegmentOptions()
    retime: RetimeOptions = RetimeOptions()
    segments: list[SegmentConfig] = []
    dmp: DMPOptions = DMPOptions()
    objects: dict[str, ObjectConfig] = {}
    perturb: PerturbOptions = PerturbOptions()
    synth: SynthConfig = SynthConfig()
    writing: WritingOptions | None = None
    scene: SceneConfig | None = None
    avoid: AvoidOptions = AvoidOptions()
    cameras: list[CameraConfig] = []
    render: RenderConfig = RenderConfig()
    output: OutputConfig = OutputConfig()
    planner: PlannerOptions = PlannerOptions()
    mplib: MplibOptions = MplibOptions()
    trajopt: TrajOptOptions = TrajOptOptions()
    #: The robot (:class:`~fte.robot.RobotOptions`; ``urdf`` relative to this file), or a packaged
    #: one by name (``robot: spot_arm``, or ``{preset: spot_arm, base: ...}`` to replace fields).
    robot: RobotOptions | None = None
    #: What the task must achieve, checked on every demo (:class:`~fte.metrics.task.SuccessPredicate`).
    success: list[SuccessPredicate] = []
    #: The task stage: object semantics, validity, redraws, the physics twin
    #: (:class:`~fte.metrics.task.TaskCheckOptions`).
    task_check: TaskCheckOptions = TaskCheckOptions()
    base_dir: Path = Path(".")

    @field_validator("robot", mode="before")
    @classmethod
    def _robot_preset(cls, v):
        if isinstance(v, str):
            v = {"preset": v}
        if isinstance(v, dict) and "preset" in v:
            kw = {k: x for k, x in v.items() if k != "preset"}
            try:
                return robot_preset(str(v["preset"]), **kw)
            except FteError as e:
                raise ValueError(str(e)) from None
        return v

    @model_validator(mode="after")
    def _refs(self):
        for i, s in enumerate(self.segments):
            if s.object is not None and s.object not in self.objects:
                raise ValueError(f"segments[{i}].object: unknown object {s.object!r}; known: {sorted(self.objects)}")
        for name, oc in self.objects.items():
            if oc.moves_with is not None and oc.moves_with not in self.objects:
                raise ValueError(f"objects.{name}.moves_with: unknown object {oc.moves_with!r}")
            if oc.moves_with is not None and name in self.perturb.objects:
                raise ValueError(f"objects.{name}: has its own perturbation and moves_with; choose one")
        for name in self.perturb.objects:
            if name not in self.objects:
                raise ValueError(f"perturb.objects: unknown object {name!r}; known: {sorted(self.objects)}")
        if self.writing and self.writing.object and self.writing.object not in self.objects:
            raise ValueError(f"writing.object: unknown object {self.writing.object!r}")
        labels = [s.label for s in self.segments]
        for i, p in enumerate(self.success):
            for what, nm in (("object", p.object), ("target", p.target)):
                if nm is not None and nm not in self.objects:
                    raise ValueError(f"success[{i}].{what}: unknown object {nm!r}; known: {sorted(self.objects)}")
            if p.kind == "writing_error" and self.writing is None:
                raise ValueError(f"success[{i}]: writing_error needs a 'writing' section")
            if isinstance(p.segment, str) and not p.segment.lstrip("-").isdigit() and p.segment not in labels:
                raise ValueError(f"success[{i}].segment: no segment labelled {p.segment!r}; labels: {labels}")
            if isinstance(p.segment, int) and self.segments and not 0 <= p.segment < len(self.segments):
                raise ValueError(f"success[{i}].segment: {p.segment} is not a segment index (0..{len(self.segments) - 1})")
            if p.object is not None and self.objects[p.object].shape == "none":
                raise ValueError(f"success[{i}].object: {p.object!r} has no shape (shape: none); give it a shape and size_m")
        if self.render.robot and self.robot is None:
            raise ValueError("render.robot: true needs a 'robot' section")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"cameras: names must be unique, got {names}")
        for c in self.cameras:
            if c.mount == "link" and self.robot is None:
                raise ValueError(f"cameras: {c.name!r} is mounted on link {c.link!r}, which needs a 'robot' section")
        for i, s in enumerate(self.segments):
            for nm in s.attach or []:
                if nm not in self.objects:
                    raise ValueError(f"segments[{i}].attach: unknown object {nm!r}; known: {sorted(self.objects)}")
            for nm in s.avoid.exclude or []:
                if nm not in self.objects:
                    raise ValueError(f"segments[{i}].avoid.exclude: unknown object {nm!r}; known: {sorted(self.objects)}")
        return self

    def resolve(self, p: Path | str) -> Path:
        """A path from the config, relative to its file's directory."""
        p = Path(p)
        return p if p.is_absolute() else (self.base_dir / p)

    @model_validator(mode="after")
    def _unique_camera_keys(self):
        keys = self.camera_keys
        if len(set(keys)) != len(keys):
            raise ValueError(f"cameras: dataset keys must be unique, got {list(keys)}")
        return self

    @property
    def camera_keys(self) -> tuple[str, ...]:
        """Each camera's dataset key: ``cameras[i].key``, default ``images_<i>``."""
        return tuple(c.key or f"images_{i}" for i, c in enumerate(self.cameras))

    @property
    def expert_path(self) -> Path:
        return self.resolve(self.expert)


def config_from_dict(data: dict, base_dir: Path | str = ".", source: str = "<config>") -> TaskConfig:
    """Validate a config mapping (as read from YAML)."""
    if not isinstance(data, dict):
        raise FteError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return TaskConfig(**{**data, "base_dir": Path(base_dir)})
    except ValidationError as e:
        raise FteError(f"{source}: {format_validation(e, TaskConfig)}") from None


class _UniqueKeyLoader(yaml.SafeLoader):
    """PyYAML's safe loader that refuses a key given twice in one mapping (PyYAML keeps the last)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            try:
                dup = key in seen
            except TypeError:  # an unhashable key: the base class reports it
                break
            if dup:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping", node.start_mark,
                    f"duplicate key {key!r} (first at line {seen[key].line + 1})", key_node.start_mark)
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _UniqueKeyLoader.construct_mapping)

# File signatures of things users pass where a task YAML goes.
_SIGNATURES = {b"\x89HDF\r\n\x1a\n": "an HDF5 file", b"PK\x03\x04": "a zip/.npz archive",
               b"\x1f\x8b": "a gzip file (.spz?)", b"ply": "a .ply point cloud/splat", b"\x93NUMPY": "a .npy array"}


def read_yaml(path: Path | str, what: str = "task config YAML"):
    """Parse a YAML file strictly: UTF-8 text, no duplicate keys; :class:`FteError` naming the file otherwise."""
    path = Path(path)
    raw = path.read_bytes()
    kind = next((k for sig, k in _SIGNATURES.items() if raw.startswith(sig)), None)
    if kind is not None:
        raise FteError(f"{path}: this is {kind}, expected a {what}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FteError(f"{path}: not UTF-8 text (byte {e.start}: {raw[e.start:e.start + 1]!r}); "
                       f"expected a {what}") from None
    if "\x00" in text:
        raise FteError(f"{path}: a binary file (NUL bytes), expected a {what}")
    try:
        return yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader subclass)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        raise FteError(f"{path}: not valid YAML: {e.problem}{where}") from None
    except yaml.YAMLError as e:
        raise FteError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None


def load_config(path: Path | str) -> TaskConfig:
    """Read and validate a task config YAML file (UTF-8, no key given twice in a mapping)."""
    path = Path(path)
    if not path.is_file():
        raise FteError(f"{path}: no such config file")
    data = read_yaml(path)
    return config_from_dict(data or {}, base_dir=path.parent, source=str(path))


def dump_config(cfg: TaskConfig, path: Path | str) -> None:
    """Write a config as YAML (without ``base_dir``), atomically."""
    data = cfg.model_dump(mode="json", exclude={"base_dir"}, exclude_defaults=False)
    with atomic_path(path) as tmp:
        Path(tmp).write_text(yaml.safe_dump(data, sort_keys=False))
