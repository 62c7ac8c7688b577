"""Robot model: options, URDF loading with pinocchio, and the kinematic chain for the numba kernels.

Frames (see DESIGN.md): the *task frame* is the frame of the demos (``Demo.pos``, ``SynthBatch.pos``);
the robot's *base frame* is the URDF root link, placed in the task frame by ``RobotOptions.base``.
The *tool frame* is fte's end-effector frame (z along the tool axis towards what is grasped, y along
the closing direction, :mod:`fte.scene.gripper`): a URDF frame composed with a fixed offset.

The kinematics are pinocchio's (PyPI ``pin``): the URDF is parsed by ``pinocchio.buildModelFromUrdf``
and the chain (parents, joint placements, joint axes) is read from the parsed model into flat arrays
(:class:`Chain`) that :mod:`fte.robot.kinematics` evaluates in numba; the tests check those kernels
against ``pinocchio.forwardKinematics`` / ``computeFrameJacobian``.
"""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import ConfigDict, Field, field_validator
from pydantic.dataclasses import dataclass as pdataclass
from scipy.spatial.transform import Rotation

from ..errors import FteError, input_error

__all__ = [
    "PoseOptions", "RobotOptions", "Chain", "Robot", "load_robot", "spot_arm_options", "spot_arm_urdf",
    "panda_options", "panda_urdf", "PRESETS", "robot_preset", "urdf_options", "JOINT_FIXED", "JOINT_REVOLUTE", "JOINT_PRISMATIC",
]

JOINT_FIXED, JOINT_REVOLUTE, JOINT_PRISMATIC = 0, 1, 2

_OPTS = ConfigDict(extra="forbid")

Vec3 = Annotated[tuple[float, float, float], Field(description="x, y, z, m")]
Quat = Annotated[tuple[float, float, float, float], Field(description="unit quaternion, scalar-last")]


@pdataclass(frozen=True, config=_OPTS)
class PoseOptions:
    """A rigid pose: ``pos`` (m) and ``quat_xyzw`` (unit, scalar-last; renormalised, zero rejected)."""

    pos: Vec3 = (0.0, 0.0, 0.0)
    quat_xyzw: Quat = (0.0, 0.0, 0.0, 1.0)

    @field_validator("quat_xyzw")
    @classmethod
    def _unit(cls, v):
        q = np.asarray(v, dtype=np.float64)
        n = float(np.linalg.norm(q))
        if not np.all(np.isfinite(q)) or n < 1e-6:
            raise ValueError(f"expected a non-zero quaternion (x, y, z, w), got {tuple(v)}")
        return tuple(float(x) for x in q / n)

    def matrix(self) -> np.ndarray:
        """(4, 4) homogeneous transform."""
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(self.quat_xyzw).as_matrix()
        m[:3, 3] = self.pos
        return m


@pdataclass(frozen=True, config=_OPTS)
class RobotOptions:
    """What fte needs to know about a robot (the task config's ``robot:`` section).

    Attributes
    ----------
    urdf : str
        URDF file; relative paths resolve against ``base_dir`` of :func:`load_robot` (the task file's
        folder). Meshes resolve against the URDF's folder, then ``package_dirs`` (``package://``).
    package_dirs : tuple of str
        Extra folders for ``package://NAME/...`` mesh paths (relative ones against ``base_dir``).
    base : PoseOptions
        ``task_from_base``: the URDF root link in the task frame.
    tool_frame : str
        URDF frame (link or joint name) of the tool.
    tool_offset : PoseOptions
        ``urdf_tool_from_fte_tool``: fixed offset from that frame to fte's end-effector frame.
    arm_joints : tuple of str
        The joints IK moves, in the order of ``q`` (``arm_q`` columns).
    gripper_joints : tuple of str
        Joints set from fte's gripper value (all by the same map; empty: no gripper joint).
    gripper_map : (float, float)
        Joint value at gripper 0 (open) and at 1 (closed); linear in between.
    rest_q : tuple of float, optional
        Rest configuration of the arm joints (IK of a first pose starts here); default: the middle
        of each joint's range.
    ik_tol_pos_m, ik_tol_rot_deg : float
        IK success tolerances on the tool pose (defaults 1 mm, 0.5 deg).
    ik_max_iter : int
        LM iterations per sample at most when tracking (the first sample gets ``4 x`` this).
    ik_restarts : int
        Extra starts near ``rest_q`` tried for a first pose that fails from ``rest_q`` itself.
    velocity_limits, acceleration_limits : tuple of float, optional
        Per arm joint, rad/s and rad/s^2 (m/s, m/s^2 for prismatic); default: the URDF's velocity
        limits, and no acceleration check (URDFs carry none).
    reject_infeasible : bool
        Synthesis with the robot (:mod:`fte.joint_space`): redraw a demo whose joint path is
        infeasible (IK failure, joint limit, speed, acceleration); False keeps it, flagged.
    max_redraws : int
        Redraws per demo at most; a demo still infeasible after them is left out.
    reject_arm_collisions : bool
        Also redraw a demo whose arm (not only the end effector) meets an obstacle.
    collision_points : int
        Points sampled on the collision meshes for the arm collision check.
    collision_margin_m : float
        Inflation of the obstacle field the arm's surface points are checked against, m. The end
        effector's field is inflated by ``avoid.ee_radius_m`` because it is queried at the
        gripper's centre; points *on* the arm's surface need only a small safety margin
        (:mod:`fte.joint_space` builds that field once per run from the same layers).
    avoid_with_hand : bool
        With obstacle avoidance on, the coupling keeps points on the hand and gripper (the links
        rigid with the tool frame, :func:`fte.robot.hand_body`) clear of obstacles, not only the
        tool point.
    hand_spacing_m : float
        Spacing of those points, m.
    dataset_frame : {"task", "base"}
        The frame files store positions in: fte's task frame, or the robot's base (the URDF root
        link; the Spot's ``body``), which is what the robot reports and is commanded in.
    ee_frame : str, optional
        URDF frame (link or joint name) of the end effector the files store, composed with
        ``ee_offset``; it must be rigid with ``tool_frame``. None: fte's tool frame.
    ee_offset : PoseOptions
        ``urdf_ee_frame_from_ee``.
    ee_name : str, optional
        The stored end-effector frame's name, recorded in every file (default ``ee_frame``, or
        ``tool``).
    gripper_value : {"closed_fraction", "open_fraction"}
        What files store as the gripper value: fte's closed fraction (0 open, 1 closed), or the
        open fraction of the finger joint's range, ``(q - q_closed) / (q_full_open - q_closed)``
        with ``q_closed = gripper_map[1]`` and ``q_full_open`` the joint's URDF limit on the open
        side (the Spot's ``gripper_open_percentage / 100``). Experts without recorded conventions
        are read in these conventions (:mod:`fte.io.conventions`).
    """

    urdf: Annotated[str, Field(min_length=1)]
    arm_joints: Annotated[tuple[str, ...], Field(min_length=1)]
    tool_frame: Annotated[str, Field(min_length=1)]
    base: PoseOptions = PoseOptions()
    tool_offset: PoseOptions = PoseOptions()
    gripper_joints: tuple[str, ...] = ()
    gripper_map: tuple[float, float] = (0.0, 0.0)
    rest_q: Optional[tuple[float, ...]] = None
    package_dirs: tuple[str, ...] = ()
    ik_tol_pos_m: Annotated[float, Field(gt=0, le=0.1)] = 1e-3
    ik_tol_rot_deg: Annotated[float, Field(gt=0, le=30)] = 0.5
    ik_max_iter: Annotated[int, Field(ge=1, le=10_000)] = 40
    ik_restarts: Annotated[int, Field(ge=0, le=64)] = 8
    velocity_limits: Optional[tuple[Annotated[float, Field(gt=0)], ...]] = None
    acceleration_limits: Optional[tuple[Annotated[float, Field(gt=0)], ...]] = None
    reject_infeasible: bool = True
    max_redraws: Annotated[int, Field(ge=0, le=1000)] = 10
    reject_arm_collisions: bool = False
    collision_points: Annotated[int, Field(ge=1, le=100_000)] = 512
    collision_margin_m: Annotated[float, Field(ge=0, le=0.2)] = 0.005
    avoid_with_hand: bool = True
    hand_spacing_m: Annotated[float, Field(gt=0.002, le=0.5)] = 0.045
    dataset_frame: Literal["task", "base"] = "task"
    ee_frame: Optional[str] = None
    ee_offset: PoseOptions = PoseOptions()
    ee_name: Optional[str] = Field(None, pattern=r"^[A-Za-z0-9_.\-]+$")
    gripper_value: Literal["closed_fraction", "open_fraction"] = "closed_fraction"

    @field_validator("gripper_joints", mode="before")
    @classmethod
    def _one_name(cls, v):
        return (v,) if isinstance(v, str) else v


@dataclass(frozen=True, eq=False)
class Chain:
    """The kinematic tree pinocchio parsed, as flat arrays for the numba kernels.

    Joint 0 is pinocchio's ``universe`` (the URDF root link, the robot base frame).

    Attributes
    ----------
    parent : (J,) int64, parent joint of each joint (``parent[0] = 0``)
    placement : (J, 3, 4) float64, ``parent_from_joint`` at q = 0 (pinocchio ``jointPlacements``)
    jtype : (J,) int64, JOINT_FIXED (universe) / JOINT_REVOLUTE / JOINT_PRISMATIC
    axis : (J, 3) float64, unit joint axis in the joint frame
    qidx : (J,) int64, index of the joint's coordinate in the full configuration (-1: none)
    """

    parent: np.ndarray
    placement: np.ndarray
    jtype: np.ndarray
    axis: np.ndarray
    qidx: np.ndarray

    @property
    def n_joints(self) -> int:
        return int(len(self.parent))


@dataclass(frozen=True, eq=False)
class Robot:
    """A loaded robot (see :func:`load_robot`). Plain data plus the pinocchio model.

    Attributes
    ----------
    options : RobotOptions
    urdf : Path
        Resolved URDF path.
    package_dirs : tuple of str
        Folders pinocchio searches for meshes.
    model : pinocchio.Model
    data : pinocchio.Data
    chain : Chain
    arm_joints : tuple of str
        ``n`` arm joint names (the IK variables, in ``q`` order).
    arm_qidx : (n,) int64, their indices in the full configuration (``nq`` values)
    arm_joint_ids : (n,) int64, their pinocchio joint ids
    gripper_qidx : (G,) int64
    lower, upper : (n,) float64, URDF position limits of the arm joints
    velocity_limit : (n,) float64, URDF (or configured) velocity limits
    acceleration_limit : (n,) float64 or None, configured acceleration limits
    q_default : (nq,) float64, full configuration used for the joints that are neither arm nor gripper
    rest_q : (n,) float64
    task_from_base : (4, 4) float64
    tool_joint : int, pinocchio joint the tool frame is attached to
    joint_from_tool : (4, 4) float64, tool frame (fte's, offset included) in that joint's frame
    tol_pos_m, tol_rot_rad : float
    base_link : str, the URDF root link (the base frame's name)
    ee_name : str, the name of the end-effector frame the files store
    tool_from_ee : (4, 4) float64, that frame in fte's tool frame (identity: the tool frame)
    gripper_full_open : float, the gripper joint's limit on the open side (joint value)
    """

    options: RobotOptions
    urdf: Path
    package_dirs: tuple[str, ...]
    model: object
    data: object
    chain: Chain
    arm_joints: tuple[str, ...]
    arm_qidx: np.ndarray
    arm_joint_ids: np.ndarray
    gripper_qidx: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    acceleration_limit: np.ndarray | None
    q_default: np.ndarray
    rest_q: np.ndarray
    task_from_base: np.ndarray
    tool_joint: int
    joint_from_tool: np.ndarray
    tol_pos_m: float
    tol_rot_rad: float
    base_link: str = "base"
    ee_name: str = "tool"
    tool_from_ee: np.ndarray = field(default_factory=lambda: np.eye(4))
    gripper_full_open: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def n(self) -> int:
        """Number of arm joints."""
        return int(len(self.arm_joints))

    @property
    def nq(self) -> int:
        """Size of the full configuration."""
        return int(self.model.nq)

    def gripper_joint_value(self, gripper: np.ndarray) -> np.ndarray:
        """Gripper joint value for fte's gripper value (0 open .. 1 closed, clipped), same shape."""
        g = np.clip(np.asarray(gripper, dtype=np.float64), 0.0, 1.0)
        a, b = self.options.gripper_map
        return a + g * (b - a)

    def full_q(self, q: np.ndarray, gripper: np.ndarray | float | None = None) -> np.ndarray:
        """Full configurations from arm joints and gripper values.

        Parameters
        ----------
        q : (..., n) arm joint values
        gripper : (...) fte gripper values (0 open .. 1 closed), optional (default open)

        Returns
        -------
        (..., nq) float64
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1] != self.n:
            raise input_error(self.urdf, "q", f"expected {self.n} arm joint values per row, got shape {q.shape}")
        out = np.empty(q.shape[:-1] + (self.nq,))
        out[...] = self.q_default
        out[..., self.arm_qidx] = q
        if len(self.gripper_qidx):
            g = np.zeros(q.shape[:-1]) if gripper is None else np.broadcast_to(gripper, q.shape[:-1])
            out[..., self.gripper_qidx] = self.gripper_joint_value(g)[..., None]
        return out


# ----------------------------------------------------------------------------------------------
# packaged robots


def spot_arm_urdf() -> Path:
    """Path of the packaged Spot Arm URDF (``fte/robots/spot_arm/spot_arm.urdf``, MIT + BSD notice)."""
    return Path(str(resources.files("fte").joinpath("robots", "spot_arm", "spot_arm.urdf")))


#: fte's tool frame in the Spot Arm's ``arm_tool_jaw_tip`` frame: fte z (tool axis) = jaw x (out of
#: the gripper), fte y (closing direction) = jaw z (towards the moving upper jaw), fte x = jaw y.
SPOT_TOOL_OFFSET_XYZW = tuple(float(x) for x in Rotation.from_matrix(
    np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])).as_quat())

#: Spot's ``hand`` frame in ``arm_link_wr1``: 0.19557 m along the wrist's x, no rotation (x out of the
#: gripper). Source: a robot state the authors' recorder logged (AssistiveRoboticsUNH/spot-meta-teleop,
#: ``state_example.json``: ``transforms_snapshot`` gives ``body_tform_link_wr1`` and ``body_tform_hand``;
#: ``inv(body_tform_link_wr1) @ body_tform_hand`` = (0.195570, 7e-13, 2e-9) m, identity rotation; the
#: packaged URDF's forward kinematics at that state's arm joints gives ``body_tform_link_wr1`` to 1e-7).
SPOT_HAND_IN_WR1 = (0.19557, 0.0, 0.0)

#: Spot Arm base (the ``body`` link) in the built-in examples' task frame (table top at z = 0, the
#: workspace around x 0.3..0.75 m): chosen so that every sample of the examples is reachable with the
#: tool pointing down (see ``benchmarks/bench_ik.py`` / the report of the robot work).
SPOT_EXAMPLE_BASE_POS = (-0.25, 0.0, 0.05)

#: Rest pose of the Spot Arm for the examples: the tool 0.2 m above the table centre, pointing down.
SPOT_EXAMPLE_REST_Q = (0.0, -1.2, 1.9, 0.0, 0.9, 1.5708)


def spot_arm_options(**overrides) -> RobotOptions:
    """The packaged Spot Arm as used by the built-in examples.

    Arm joints ``arm_sh0 .. arm_wr1`` (6), gripper ``arm_f1x`` (0 open -> -1.57 rad, 1 closed -> 0),
    tool ``arm_tool_jaw_tip`` turned so that fte's tool z is the jaw's x, base at
    :data:`SPOT_EXAMPLE_BASE_POS`. Files are in the Spot's own conventions: positions in ``body``,
    the ``hand`` frame (:data:`SPOT_HAND_IN_WR1`), the gripper as the open fraction (1 = open).
    Keyword arguments replace fields (e.g. ``base=PoseOptions(...)``).
    """
    kw = dict(
        urdf=str(spot_arm_urdf()),
        arm_joints=("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1"),
        gripper_joints=("arm_f1x",),
        gripper_map=(-1.57, 0.0),
        tool_frame="arm_tool_jaw_tip",
        tool_offset=PoseOptions(quat_xyzw=SPOT_TOOL_OFFSET_XYZW),
        base=PoseOptions(pos=SPOT_EXAMPLE_BASE_POS),
        rest_q=SPOT_EXAMPLE_REST_Q,
        dataset_frame="base",
        ee_frame="arm_link_wr1",
        ee_offset=PoseOptions(pos=SPOT_HAND_IN_WR1),
        ee_name="hand",
        gripper_value="open_fraction",
    )
    kw.update(overrides)
    return RobotOptions(**kw)


def _erd_share() -> Path | None:
    """``.../cmeel.prefix/share`` of the installed ``example-robot-data`` distribution, if any."""
    from importlib import metadata

    try:
        files = metadata.files("example-robot-data") or []
    except metadata.PackageNotFoundError:
        return None
    for f in files:
        s = str(f).replace("\\", "/")
        if s.endswith("robots/panda_description/urdf/panda.urdf"):
            p = Path(str(f.locate()))
            return p.parents[4]  # share/example-robot-data/robots/panda_description/urdf/panda.urdf
    return None


def panda_urdf() -> tuple[Path, Path]:
    """The Franka Panda of the optional ``example-robot-data`` package: (URDF, package dir).

    Raises
    ------
    FteError
        When ``example-robot-data`` is not installed (``pip install 'follow-the-expert[robots]'``).
    """
    share = _erd_share()
    if share is None:
        raise FteError("example-robot-data is not installed (pip install 'follow-the-expert[robots]'); "
                       "it ships the Franka Panda URDF")
    return share / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf", share


def panda_options(**overrides) -> RobotOptions:
    """The Franka Panda of ``example-robot-data``: 7 arm joints, both fingers from the gripper value
    (0.04 m open, 0 closed), tool ``panda_hand_tcp`` (z along the fingers, y along their closing
    direction: already fte's convention)."""
    urdf, share = panda_urdf()
    kw = dict(
        urdf=str(urdf), package_dirs=(str(share),),
        arm_joints=tuple(f"panda_joint{i}" for i in range(1, 8)),
        gripper_joints=("panda_finger_joint1", "panda_finger_joint2"),
        gripper_map=(0.04, 0.0),
        tool_frame="panda_hand_tcp",
        rest_q=(0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785398),
    )
    kw.update(overrides)
    return RobotOptions(**kw)


#: Packaged (and registry) robots by name: ``robot: spot_arm`` in a task config, or
#: ``robot: {preset: spot_arm, base: ...}`` with fields replaced.
PRESETS = {"spot_arm": spot_arm_options, "panda": panda_options}


def robot_preset(name: str, **overrides) -> RobotOptions:
    """The :class:`RobotOptions` of a named robot (:data:`PRESETS`), fields replaced by ``overrides``."""
    if name not in PRESETS:
        raise input_error("robot", "preset", f"unknown robot {name!r}; known: {sorted(PRESETS)}")
    return PRESETS[name](**overrides)


# ----------------------------------------------------------------------------------------------
# loading


def _resolve_mesh(filename: str, urdf_dir: Path, package_dirs: tuple[str, ...]) -> Path | None:
    """Where pinocchio will find a URDF mesh reference, or None."""
    if filename.startswith("file://"):
        p = Path(filename[len("file://"):])
        return p if p.is_file() else None
    if filename.startswith("package://"):
        rel = filename[len("package://"):]
        for d in package_dirs:
            p = Path(d) / rel
            if p.is_file():
                return p
        return None
    p = Path(filename)
    if not p.is_absolute():
        for d in (urdf_dir, *[Path(x) for x in package_dirs]):
            if (d / p).is_file():
                return d / p
        return None
    return p if p.is_file() else None


def _check_urdf_xml(path: Path, package_dirs: tuple[str, ...]) -> ET.Element:
    """Parse the URDF as XML and check every referenced mesh exists (clear errors before pinocchio's)."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise input_error(path, None, f"not a parsable URDF (XML error: {e})") from None
    if root.tag != "robot":
        raise input_error(path, None, f"not a URDF: the root element is <{root.tag}>, expected <robot>")
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for el in link.iter(kind):
                for mesh in el.iter("mesh"):
                    fn = mesh.get("filename", "")
                    if _resolve_mesh(fn, path.parent, package_dirs) is None:
                        hint = " (package:// paths need package_dirs)" if fn.startswith("package://") else ""
                        raise input_error(path, f"link {link.get('name')!r} {kind} mesh",
                                          f"mesh file {fn!r} not found{hint}")
    return root


def _import_pinocchio():
    try:
        import pinocchio as pin
    except ImportError as e:  # pragma: no cover - a core dependency
        raise FteError(f"the robot model needs pinocchio (pip install pin): {e}") from None
    return pin


def _chain_from_model(model, urdf: Path) -> Chain:
    nj = model.njoints
    parent = np.zeros(nj, np.int64)
    placement = np.zeros((nj, 3, 4))
    placement[0, :3, :3] = np.eye(3)
    jtype = np.zeros(nj, np.int64)
    axis = np.zeros((nj, 3))
    qidx = np.full(nj, -1, np.int64)
    named_axes = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
    for j in range(1, nj):
        jm = model.joints[j]
        name = model.names[j]
        short = jm.shortname()
        parent[j] = model.parents[j]
        M = model.jointPlacements[j]
        placement[j, :, :3] = M.rotation
        placement[j, :, 3] = M.translation
        m = re.fullmatch(r"JointModel(R|P)([XYZ])", short)
        if m:
            jtype[j] = JOINT_REVOLUTE if m.group(1) == "R" else JOINT_PRISMATIC
            axis[j] = named_axes[m.group(2)]
        elif short in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
            jtype[j] = JOINT_REVOLUTE if "Revolute" in short else JOINT_PRISMATIC
            a = np.asarray(jm.extract().axis, dtype=np.float64)
            axis[j] = a / np.linalg.norm(a)
        else:
            raise input_error(urdf, f"joint {name!r}",
                              f"joint type {short} is not supported (revolute and prismatic joints only)")
        if jm.nq != 1 or jm.nv != 1:
            raise input_error(urdf, f"joint {name!r}", f"joint with nq={jm.nq}, nv={jm.nv} is not supported")
        qidx[j] = jm.idx_q
    return Chain(parent=parent, placement=placement, jtype=jtype, axis=axis, qidx=qidx)


def load_robot(options: RobotOptions, base_dir: str | os.PathLike | None = None) -> Robot:
    """Load a robot's URDF with pinocchio and check the options against it.

    Parameters
    ----------
    options : RobotOptions
    base_dir : path, optional
        Folder that relative ``urdf`` / ``package_dirs`` resolve against (the task file's folder);
        default the current directory.

    Returns
    -------
    Robot

    Raises
    ------
    FteError
        A missing or unparsable URDF, a missing mesh, an unknown tool frame or joint name, a joint
        type that is not revolute/prismatic, option values of the wrong length: the message names
        the URDF file and the item.
    """
    if not isinstance(options, RobotOptions):
        raise input_error("load_robot", "options", f"expected RobotOptions, got {type(options).__name__}")
    base = Path(base_dir) if base_dir is not None else Path.cwd()
    urdf = Path(options.urdf)
    if not urdf.is_absolute():
        urdf = base / urdf
    if not urdf.is_file():
        raise input_error(urdf, None, "URDF file not found")
    pkg = tuple(str(p if Path(p).is_absolute() else base / p) for p in options.package_dirs)
    xml = _check_urdf_xml(urdf, pkg)
    children = {c.get("link") for j in xml.iter("joint") for c in j.iter("child")}
    roots = [lk.get("name") for lk in xml.iter("link") if lk.get("name") not in children]
    pin = _import_pinocchio()
    try:
        model = pin.buildModelFromUrdf(str(urdf))
    except Exception as e:  # pinocchio raises ValueError / RuntimeError with urdfdom's message
        raise input_error(urdf, None, f"pinocchio could not build a model from it: {e}") from None
    chain = _chain_from_model(model, urdf)
    names = list(model.names)

    def joint_id(nm: str, what: str) -> int:
        if nm not in names[1:]:
            raise input_error(urdf, what, f"no movable joint {nm!r}; the URDF's joints are {names[1:]}")
        return names.index(nm)

    arm_ids = np.array([joint_id(nm, "robot.arm_joints") for nm in options.arm_joints], np.int64)
    if len(set(options.arm_joints)) != len(options.arm_joints):
        raise input_error(urdf, "robot.arm_joints", f"joint names repeat: {list(options.arm_joints)}")
    grip_ids = np.array([joint_id(nm, "robot.gripper_joints") for nm in options.gripper_joints], np.int64)
    both = set(options.arm_joints) & set(options.gripper_joints)
    if both:
        raise input_error(urdf, "robot.gripper_joints", f"{sorted(both)} are also arm joints")
    if not model.existFrame(options.tool_frame):
        frames = [f.name for f in model.frames]
        raise input_error(urdf, "robot.tool_frame", f"no frame {options.tool_frame!r}; the URDF has {frames}")
    fr = model.frames[model.getFrameId(options.tool_frame)]
    tool_joint = int(fr.parentJoint)
    jft = np.eye(4)
    jft[:3, :3] = fr.placement.rotation
    jft[:3, 3] = fr.placement.translation
    jft = jft @ options.tool_offset.matrix()
    tool_from_ee = _tool_from_ee(model, options, urdf, tool_joint, jft)
    # The arm joints should move the tool.
    support = set()
    j = tool_joint
    while j > 0:
        support.add(j)
        j = int(model.parents[j])
    idle = [options.arm_joints[i] for i, jid in enumerate(arm_ids) if int(jid) not in support]
    if idle:
        raise input_error(urdf, "robot.arm_joints", f"{idle} do not move the tool frame {options.tool_frame!r}")

    arm_qidx = chain.qidx[arm_ids]
    lower = np.asarray(model.lowerPositionLimit, dtype=np.float64)[arm_qidx].copy()
    upper = np.asarray(model.upperPositionLimit, dtype=np.float64)[arm_qidx].copy()
    n = len(arm_ids)

    def per_joint(v, what):
        if v is None:
            return None
        a = np.asarray(v, dtype=np.float64)
        if a.shape != (n,):
            raise input_error(urdf, f"robot.{what}", f"expected {n} values (one per arm joint), got {len(a)}")
        return a

    vel = per_joint(options.velocity_limits, "velocity_limits")
    if vel is None:
        vel = np.asarray(model.velocityLimit, dtype=np.float64)[arm_qidx].copy()
        vel = np.where(vel > 0, vel, np.inf)  # a URDF without a velocity limit: no check
    acc = per_joint(options.acceleration_limits, "acceleration_limits")
    finite = np.isfinite(lower) & np.isfinite(upper) & (upper > lower)
    lower = np.where(finite, lower, -np.inf)
    upper = np.where(finite, upper, np.inf)
    rest = per_joint(options.rest_q, "rest_q")
    if rest is None:
        rest = np.where(finite, 0.5 * (lower + upper), 0.0)
    if np.any(rest < lower) or np.any(rest > upper):
        bad = [options.arm_joints[i] for i in np.flatnonzero((rest < lower) | (rest > upper))]
        raise input_error(urdf, "robot.rest_q", f"outside the joint limits for {bad}")
    lo_all = np.asarray(model.lowerPositionLimit, dtype=np.float64)
    hi_all = np.asarray(model.upperPositionLimit, dtype=np.float64)
    q_default = np.clip(np.zeros(model.nq), np.where(np.isfinite(lo_all), lo_all, -np.inf),
                        np.where(np.isfinite(hi_all), hi_all, np.inf))
    robot = Robot(
        options=options, urdf=urdf, package_dirs=tuple(dict.fromkeys(pkg + (str(urdf.parent),))),
        model=model, data=model.createData(), chain=chain, arm_joints=tuple(options.arm_joints),
        arm_qidx=arm_qidx, arm_joint_ids=arm_ids, gripper_qidx=chain.qidx[grip_ids] if len(grip_ids) else
        np.zeros(0, np.int64), lower=lower, upper=upper, velocity_limit=vel, acceleration_limit=acc,
        q_default=q_default, rest_q=rest, task_from_base=options.base.matrix(), tool_joint=tool_joint,
        joint_from_tool=jft, tol_pos_m=float(options.ik_tol_pos_m),
        tol_rot_rad=float(np.deg2rad(options.ik_tol_rot_deg)),
        base_link=roots[0] if roots else "base",
        ee_name=options.ee_name or options.ee_frame or "tool", tool_from_ee=tool_from_ee,
        gripper_full_open=_gripper_full_open(model, options, urdf, grip_ids, chain),
    )
    return robot


def _tool_from_ee(model, options: RobotOptions, urdf: Path, tool_joint: int, jft: np.ndarray) -> np.ndarray:
    # The stored end-effector frame must move with the tool (same pinocchio joint), so that one
    # constant transform converts between them at every configuration.
    if options.ee_frame is None:
        return options.ee_offset.matrix()
    if not model.existFrame(options.ee_frame):
        frames = [f.name for f in model.frames]
        raise input_error(urdf, "robot.ee_frame", f"no frame {options.ee_frame!r}; the URDF has {frames}")
    fr = model.frames[model.getFrameId(options.ee_frame)]
    if int(fr.parentJoint) != tool_joint:
        raise input_error(urdf, "robot.ee_frame", f"{options.ee_frame!r} does not move rigidly with the tool frame "
                          f"{options.tool_frame!r} (it hangs from another joint)")
    jfe = np.eye(4)
    jfe[:3, :3] = fr.placement.rotation
    jfe[:3, 3] = fr.placement.translation
    jfe = jfe @ options.ee_offset.matrix()
    out = np.eye(4)
    out[:3, :3] = jft[:3, :3].T @ jfe[:3, :3]
    out[:3, 3] = jft[:3, :3].T @ (jfe[:3, 3] - jft[:3, 3])
    return out


def _gripper_full_open(model, options: RobotOptions, urdf: Path, grip_ids: np.ndarray, chain: Chain) -> float:
    # The finger joint's widest opening: its URDF limit on the side of gripper_map's "open".
    a, b = options.gripper_map
    if not len(grip_ids) or not (np.isfinite(a) and np.isfinite(b)):
        return float(a)  # a non-finite map is the checks' to report (fte.task.preflight)
    qi = int(chain.qidx[grip_ids[0]])
    lo, hi = float(model.lowerPositionLimit[qi]), float(model.upperPositionLimit[qi])
    full = lo if a < b else hi
    if options.gripper_value == "open_fraction":
        if not np.isfinite(full) or abs(full - b) < 1e-9:
            raise input_error(urdf, "robot.gripper_value", "the open fraction needs a finite URDF limit of the "
                              f"gripper joint on the open side; {options.gripper_joints[0]!r} has [{lo}, {hi}]")
    return float(full) if np.isfinite(full) else float(a)


def urdf_options(urdf: str | os.PathLike, **overrides) -> RobotOptions:
    """:class:`RobotOptions` for a bare URDF: the tool is its last frame, the arm joints are the
    movable joints that move it (root to tip); other joints stay at zero (clipped to their limits).

    Raises
    ------
    FteError
        A missing or unparsable URDF, or one without a movable joint.
    """
    path = Path(urdf)
    if not path.is_file():
        raise input_error(path, None, "URDF file not found")
    _check_urdf_xml(path, ())
    pin = _import_pinocchio()
    try:
        model = pin.buildModelFromUrdf(str(path))
    except Exception as e:
        raise input_error(path, None, f"pinocchio could not build a model from it: {e}") from None
    fr = model.frames[len(model.frames) - 1]
    chain, j = [], int(fr.parentJoint)
    while j > 0:
        chain.append(model.names[j])
        j = int(model.parents[j])
    if not chain:
        raise input_error(path, None, "no movable joint moves its last frame")
    kw = dict(urdf=str(path), arm_joints=tuple(reversed(chain)), tool_frame=fr.name)
    kw.update(overrides)
    return RobotOptions(**kw)
