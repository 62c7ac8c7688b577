"""Write a synthesized batch: demos.h5, and (optionally) rendered images and training datasets.

Demos are streamed one at a time: each is resampled to the dataset rate when it is rendered or
exported, rendered, and appended to every open writer, so memory does not grow with the number
of demos. The writes of a demo run in one background thread (:mod:`fte.io.background`: the
same calls in the same order) while the next demo renders; at most two demos' images wait.
Every writer writes to a temporary name and renames on success; if anything fails (or the run
is interrupted) all of them are aborted and nothing that looks finished is left.

Each camera has one dataset key (``cameras[i].key``, default ``images_<i>``): demos.h5
``obs/<key>``, zarr ``data/rgb_<key>``; LeRobot names its video ``observation.images.<name>``.
Images are stored once: in the datasets, and in demos.h5 only with ``output.h5_images: true``
(or when no dataset is written, so that rendered images are not thrown away). Arm joints, when
the batch carries them (``batch.extras["arm_q"]`` (N, T, J) rad, names in
:attr:`OutputPlan.joint_names`), go to demos.h5 ``obs/arm_q`` + ``arm_joint_names``, zarr
``data/lowdim_joint_states`` and LeRobot ``observation.state.joint_position``; without them every
file says the joint states are absent. ``output.rot6d`` / ``output.action`` choose the layout of
states and actions in all three files (:mod:`fte.io.actions`), recorded in their attributes.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..config import TaskConfig
from ..demo import Demo
from ..errors import FteError
from ..io.actions import actions_from_poses, convention_attrs
from ..io.background import BackgroundWriter
from ..io.episode import Episode, resample_episode, resample_poses
from ..io.teleop_h5 import TeleopH5Writer
from ..methods import SynthResult
from ..outcomes import expert_outcome, object_motion_of
from ..robot.conventions import stored_ee_states
from .plan import plan_task
from .robot import task_conventions, task_robot

__all__ = ["OutputPlan", "write_outputs", "stored_samples", "stored_twin_poses", "dp_zarr_writer", "lerobot_writer",
           "FORMATS", "conventions_summary"]

#: Dataset formats besides demos.h5.
FORMATS = ("dp-zarr", "lerobot")


@dataclass(frozen=True)
class OutputPlan:
    """What to write.

    Attributes
    ----------
    out_dir : Path
    formats : tuple of str
        Subset of :data:`FORMATS`.
    render : bool
        Render camera images (needs a scene and cameras).
    include_expert : bool
        Also write the expert as ``data/demo_0`` of demos.h5.
    method : str
        Recorded in every demo's attributes.
    renderer : str or None
        Override of ``render.renderer``.
    contact_demos : int
        How many demos to sample frames from for the contact sheets.
    extra_attrs : dict
        Extra attributes of demos.h5's ``data`` group.
    joint_names : tuple of str
        Names of the arm joints in ``batch.extras["arm_q"]`` (default ``joint_<j>``).
    total_demos : int or None
        Demos in the whole run when the batch is one shard of it (contact-sheet demos are
        picked by their run index); None: the batch is the run.
    defer : tuple of str
        Formats of ``formats`` whose writer is not opened here: everything else is written as if
        they were (images stay out of demos.h5), and the episodes go to ``sink``, from which a
        merge writes them (a shard of a sharded run defers ``lerobot``).
    demo_attrs : callable, optional
        ``demo_attrs(i) -> dict``: extra attributes of demo ``i`` (the robot stage's feasibility flags).
    robot : fte.robot.Robot, optional
        Render this robot (posed by ``arm_q``) instead of the procedural gripper.
    object_motion : fte.motion.attach.ObjectMotion, optional
        The objects' poses of the batch at its (full-rate) samples, as the task stage computed
        them (the kinematic model's, or with the physics twin its full-rate replay's; default:
        the kinematic model's, :func:`fte.outcomes.object_motion_of`).
    twin : fte.sim.TwinScene, optional
        The physics twin's scene: at the dataset rate, the objects it has bodies for are stored
        and rendered where the twin puts them when each demo's stored actions are executed as the
        closed-loop environment executes them (:func:`stored_twin_poses`), so that replaying them
        in :class:`fte.env.TaskEnv` reproduces the stored observations. None: ``object_motion``
        resampled. Without a dataset rate ``object_motion`` is stored as given (the pipeline
        passes the twin's full-rate replay); demos.h5 records ``fte_object_motion``.
    """

    out_dir: Path
    formats: tuple[str, ...] = ()
    render: bool = False
    include_expert: bool = False
    method: str = "fte"
    renderer: str | None = None
    contact_demos: int = 6
    extra_attrs: dict = field(default_factory=dict)
    joint_names: tuple[str, ...] = ()
    total_demos: int | None = None
    defer: tuple[str, ...] = ()
    demo_attrs: object = None
    robot: object = None
    object_motion: object = None
    twin: object = None


def _nearest(t_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    i = np.clip(np.searchsorted(t_src, t_dst), 1, len(t_src) - 1)
    return np.where(np.abs(t_src[i - 1] - t_dst) <= np.abs(t_src[i] - t_dst), i - 1, i)


def _mats(xyzw: np.ndarray) -> np.ndarray:
    """(T, 7) ``[x, y, z, qx, qy, qz, qw]`` -> (T, 4, 4)."""
    from scipy.spatial.transform import Rotation

    m = np.tile(np.eye(4), (len(xyzw), 1, 1))
    m[:, :3, :3] = Rotation.from_quat(xyzw[:, 3:]).as_matrix()
    m[:, :3, 3] = xyzw[:, :3]
    return m


def stored_samples(t: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray, gripper: np.ndarray, bounds: np.ndarray,
                   rate_hz: float | None, joints: np.ndarray | None = None, gripper_joints: int = 0):
    """One synthesized demo as demos.h5 and the datasets store it.

    Parameters
    ----------
    t : (T,) s, pos : (T, 3) m, quat_xyzw : (T, 4), gripper : (T,), joints : (T, J) rad or None
        The demo as synthesized (full rate).
    bounds : (K + 1,) int
        Its segment boundary samples.
    rate_hz : float or None
        The dataset rate of a rendered or exported run (``render.rate_hz``); None: stored as
        synthesized.
    gripper_joints : int
        The last ``gripper_joints`` columns of ``joints`` are the gripper's joints: held with the
        gripper (zero-order hold) instead of interpolated, so the stored joint states, the
        gripper value computed from them and the fingers the frames draw (at the held gripper
        value) agree at every sample, a gripper transition included.

    Returns
    -------
    t, pos, quat_xyzw, gripper, joints, bounds, near
        The stored samples (:func:`fte.io.episode.resample_episode`), the boundaries mapped to
        the nearest stored samples (what ``fte_segment_bounds`` records) and, per stored sample,
        the nearest full-rate sample (None without resampling). metrics.json is computed on
        these samples, so ``fte eval`` of the file gives its numbers.
    """
    if rate_hz is None:
        return t, pos, quat_xyzw, gripper, joints, np.asarray(bounds), None
    tr, pr, qr, gr, jr = resample_episode(t, pos, quat_xyzw, gripper, rate_hz, joints=joints,
                                          hold_joints=gripper_joints if joints is not None else 0)
    return tr, pr, qr, gr, jr, np.unique(_nearest(tr, t[np.asarray(bounds)])), _nearest(t, tr)


def _xyzw_of(m: np.ndarray) -> np.ndarray:
    """(T, 4, 4) -> (T, 7) ``[x, y, z, qx, qy, qz, qw]``."""
    from scipy.spatial.transform import Rotation

    return np.concatenate([m[:, :3, 3], Rotation.from_matrix(m[:, :3, :3]).as_quat()], axis=1)


def stored_twin_poses(twin, robot, conventions, actions: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray,
                      gripper: np.ndarray, joints: np.ndarray | None, rate_hz: float, initial: dict, *,
                      kind: str, rot6d: str) -> dict[str, np.ndarray]:
    """The physics twin's object poses along a stored demo: its stored actions executed as the
    closed-loop environment executes them.

    From the demo's first stored state (the arm at its first joints, the gripper at its first
    value, the objects at ``initial``), each stored action but the last is decoded and reached
    through the robot's IK (:func:`fte.robot.control.execute_actions`, the environment's step),
    and the twin is driven one control period ``1 / rate_hz`` towards each reached tool pose
    (:func:`fte.sim.replay_steps`). These are the calls :class:`fte.env.TaskEnv` makes replaying
    the actions, on the same float32 actions: the replay reproduces the poses exactly (the
    twin's contacts amplify differences in the commands far below what the 1e-6 m IK tolerance
    leaves, so driving it with the stored joints instead would not be reproducible).

    Parameters
    ----------
    twin : fte.sim.Twin
    robot : fte.robot.Robot or None
    conventions : fte.io.conventions.Conventions
        The files' frames and gripper value (the actions').
    actions : (T, 10) float32
        The stored actions (``output.action`` / ``output.rot6d`` layout).
    pos : (T, 3) m task frame, quat_xyzw : (T, 4), gripper : (T,) 0 open .. 1 closed
        The stored samples (:func:`stored_samples`); only the first is used (without a robot
        its pose, with one the joints').
    joints : (T, J) rad or None
        The stored joints (arm then gripper); the first row is the start.
    rate_hz : float
        The dataset (control) rate.
    initial : dict name -> (4, 4)
        The demo's initial object poses (task frame).
    kind, rot6d : str
        The actions' layout.

    Returns
    -------
    dict name -> (T, 4, 4)
        Every body of the twin, task frame.
    """
    from scipy.spatial.transform import Rotation

    from ..robot.control import execute_actions
    from ..sim import replay_steps

    dt = 1.0 / float(rate_hz)
    g0 = float(gripper[0])
    q0 = None
    p0, r0 = np.asarray(pos[0], dtype=np.float64).copy(), np.asarray(quat_xyzw[0], dtype=np.float64).copy()
    if robot is not None and joints is not None:
        from ..robot import tool_poses

        q0 = np.asarray(joints[0, :robot.n], dtype=np.float64).copy()
        m = tool_poses(robot, q0, g0)  # as the environment's reset places the arm
        p0, r0 = m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat()
    else:
        robot = None
    p, q, g = execute_actions(np.asarray(actions)[:-1], p0, r0, q0, robot=robot, kind=kind, rot6d=rot6d,
                              conventions=conventions, dt=dt)
    return replay_steps(twin, p, q, np.concatenate([[g0], g]), dt, initial)


def conventions_summary(cfg: TaskConfig, formats: tuple[str, ...], render: bool) -> list[str]:
    """Lines for the run's summary: the stored conventions, and what a Spot user must know.

    The Spot fork of Diffusion Policy (``SpotZarrImageDataset``) never registers image codecs, so
    a JPEG XL zarr fails to load in its training as it is: said whenever both are on.
    """
    conv = task_conventions(cfg)
    lines = [f"files: {conv.describe()}"]
    if render and cfg.cameras:
        order = cfg.output.channel_order.upper()
        lines[0] += f"; images {order} in dataset.zarr / demos.h5" + (", RGB in lerobot/" if "lerobot" in formats else "")
    if "dp-zarr" in formats and render and cfg.output.image_codec == "jpegxl" and (conv.frame, conv.ee_frame) == (
            "body", "hand"):
        lines.append("warning: dataset.zarr stores JPEG XL images, and the Spot fork's SpotZarrImageDataset does not "
                     "register image codecs: its training fails to read them unless its process first calls "
                     "imagecodecs.numcodecs.register_codecs() (or fte.io.image_codecs.register_codecs()); "
                     "output.image_codec: blosc (the default) needs nothing")
    return lines


def _frame_progress(bar, i: int, n: int):
    # Progress inside a demo while it renders (a demo takes seconds): "demo 3/8, frame 40/137".
    if bar is None:
        return None
    return lambda k, t_n: bar.set_postfix_str(f"demo {i + 1}/{n}, frame {k}/{t_n}", refresh=k == t_n or k % 5 == 0)


def dp_zarr_writer(cfg: TaskConfig, path: Path, cams: tuple[str, ...], shape, has_joints: bool,
                   joint_names: tuple[str, ...], conventions=None):
    """The :class:`~fte.io.zarr_dp.DPZarrWriter` of a task's run (also the merge's of a sharded run)."""
    from ..io.image_codecs import image_compressor
    from ..io.zarr_dp import DPZarrWriter

    oc = cfg.output
    key_of = dict(zip((c.name for c in cfg.cameras), cfg.camera_keys))
    return DPZarrWriter(path, cameras=cams, camera_keys=tuple(key_of[c] for c in cams), image_shape=shape,
                        has_joints=has_joints, joint_names=joint_names or None,
                        image_compressor=image_compressor(oc.image_codec, oc.image_quality) if cams else None,
                        attrs={"fte_task": cfg.name,
                               "fte_conventions": (conventions or task_conventions(cfg)).record()},
                        channel_order=oc.channel_order)


def lerobot_writer(cfg: TaskConfig, root: Path, cams: tuple[str, ...], shape, has_joints: bool,
                   joint_names: tuple[str, ...], conventions=None):
    """The :class:`~fte.io.lerobot.LeRobotWriter` of a task's run (also the merge's of a sharded run)."""
    from ..io.lerobot import LeRobotWriter

    rate = float(cfg.render.rate_hz)
    if abs(rate - round(rate)) > 1e-9:
        raise FteError(f"render.rate_hz: LeRobot needs a whole number of frames per second, got {rate}")
    key_of = dict(zip((c.name for c in cfg.cameras), cfg.camera_keys))
    return LeRobotWriter(root, fps=int(round(rate)), cameras=cams, camera_keys=tuple(key_of[c] for c in cams),
                         image_shape=shape, default_task=cfg.output.task_text or cfg.description or cfg.name,
                         codec=cfg.output.lerobot_codec, has_joints=has_joints, joint_names=joint_names or None,
                         extra_meta={"conventions": (conventions or task_conventions(cfg)).record()})


def _stage(stack: contextlib.ExitStack, writer, staged: list | None):
    # With ``staged``: finish the writer at the end (published later by the caller, with every
    # other output of the run); abort it on any failure either way.
    if staged is None:
        return stack.enter_context(writer)
    staged.append(writer)
    stack.push(lambda et, ev, tb: writer.finish() if et is None else writer.abort())
    return writer


def _write_demo(h5, zw, lw, sink, index: int, ep_in: dict | None, ep: Episode | None, h5_args: tuple,
                h5_kw: dict) -> None:
    """Every write of one demo, in the order the writers have always seen: the shard's sink, the
    zarr, the LeRobot dataset (with ``ep``, the resampled episode), then demos.h5."""
    if ep is not None:
        if sink is not None:
            sink(index, ep_in, ep.images)
        if zw is not None:
            zw.add_episode(ep)
        if lw is not None:
            lw.add_episode(ep)
    h5.add_demo(*h5_args, **h5_kw)


def write_outputs(cfg: TaskConfig, expert: Demo, model, res: SynthResult, plan: OutputPlan, *, scene=None,
                  reporter=None, staged: list | None = None, sink=None) -> dict:
    """Stream every demo of ``res`` into demos.h5 and the requested datasets.

    ``staged``: a list that receives the writers, finished but not published (the caller
    publishes them together with the run's other outputs); default: each is published when done.
    ``sink``: called as ``sink(index, episode_inputs, frames)`` for every resampled demo (the
    keyword arguments its :class:`~fte.io.episode.Episode` was built from, and its images), as a
    shard keeps what the merge needs to write the run's LeRobot dataset.

    Returns
    -------
    dict with the written paths (``demos_h5``, ``dp_zarr``, ``lerobot``), the dataset rate, the
    camera names and, when rendering, contact-sheet frames per camera (for :mod:`fte.plots`).
    """
    b = res.batch
    n = b.n
    out = Path(plan.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rate = float(cfg.render.rate_hz)
    renderer = None
    cams: tuple[str, ...] = ()
    if plan.render:
        from ..scene.render.demos import camera_perturbations
        from .render import demo_renderer

        renderer = demo_renderer(cfg, scene, plan.renderer, robot=plan.robot)
        cams = renderer.camera_names
    resample = plan.render or bool(plan.formats)
    key_of = dict(zip((c.name for c in cfg.cameras), cfg.camera_keys))
    keys = tuple(key_of[c] for c in cams)
    oc = cfg.output
    h5_images = bool(oc.h5_images) or not plan.formats
    arm_q = b.extras.get("arm_q")
    if arm_q is not None:
        arm_q = np.asarray(arm_q, dtype=np.float64)
        if arm_q.ndim != 3 or arm_q.shape[:2] != b.pos.shape[:2]:
            raise FteError(f"batch.extras['arm_q']: expected (N, T, J) = {b.pos.shape[:2]} + (J,), got {arm_q.shape}")
    joint_names = tuple(plan.joint_names) or (
        () if arm_q is None else tuple(f"joint_{j}" for j in range(arm_q.shape[2])))
    conv = {"kind": oc.action, "rot6d": oc.rot6d}
    # The files speak the robot's conventions (frames, end effector, gripper value); the renderer
    # and everything computed here keep fte's own.
    robot = plan.robot if plan.robot is not None else task_robot(cfg)
    fc = task_conventions(cfg, robot)
    bgr = oc.channel_order == "bgr"
    # Every object's pose at every sample, by the task's semantics (fte.outcomes, the same the
    # task stage checks); demos.h5 stores them at the stored samples and the renderer draws them.
    motion = plan.object_motion
    if motion is None:
        motion = object_motion_of(plan_task(cfg), model, b.pos, b.quat_xyzw, b.gripper, b.t, b.bounds,
                                  res.object_poses)
    obj_xyzw = motion.xyzw()
    obj_names = tuple(obj_xyzw)
    obj_all = np.stack([obj_xyzw[nm] for nm in obj_names], axis=2) if obj_names else None  # (N, T, M, 7)
    movable = tuple(renderer.movable) if renderer is not None else ()
    twin = None
    if resample and plan.twin is not None:
        from ..sim import Twin

        twin = Twin(plan.twin)  # one model for every demo (each replay resets it)
    # the robot's gripper joints, when arm_q ends with them by name (held with the gripper when resampled)
    n_grip = 0
    if arm_q is not None and robot is not None:
        gj = tuple(robot.options.gripper_joints)
        if gj and joint_names[-len(gj):] == gj and arm_q.shape[2] == robot.n + len(gj):
            n_grip = len(gj)
    task_text = cfg.output.task_text or cfg.description or cfg.name
    info = {"demos_h5": out / "demos.h5", "rate_hz": rate if resample else None, "cameras": cams,
            "camera_keys": keys, "contact": {c: [] for c in cams}}
    contact_every = max(1, (plan.total_demos or n) // max(plan.contact_demos, 1))
    bar = reporter.bar(n, "rendering and writing demos" if plan.render else "writing demos") if reporter else None
    with contextlib.ExitStack() as stack:
        h5 = _stage(stack, TeleopH5Writer(out / "demos.h5", joint_names=joint_names or None, attrs={
            "fte_task": cfg.name, "fte_seed": res.perturbations.seed, "fte_expert": str(cfg.expert_path),
            "fte_rate_hz": rate if resample else 0.0, "fte_cameras": list(cams), "fte_camera_keys": list(keys),
            "fte_h5_images": bool(h5_images and cams),
            **{f"fte_{k}": v for k, v in convention_attrs(oc.action, oc.rot6d).items()},
            "fte_joint_states": "obs/arm_q" if arm_q is not None else "absent",
            # where obs/objects (and the objects in the images) come from
            "fte_object_motion": "physics twin" if plan.twin is not None else "kinematic",
            "fte_channel_order": oc.channel_order if h5_images and cams else "none",
            **fc.attrs(), **plan.extra_attrs}), staged)
        shape = (cfg.cameras[0].height, cfg.cameras[0].width) if cams else None
        if plan.render and len({(c.height, c.width) for c in cfg.cameras}) > 1 and plan.formats:
            raise FteError("datasets need all cameras at one image size; give every camera the same width/height")
        zw = lw = None
        if "dp-zarr" in plan.formats:
            zw = _stage(stack, dp_zarr_writer(cfg, out / "dataset.zarr", cams, shape, arm_q is not None, joint_names,
                                              fc),
                        staged)
            info["dp_zarr"] = out / "dataset.zarr"
        if "lerobot" in plan.formats and "lerobot" not in plan.defer:
            lw = _stage(stack, lerobot_writer(cfg, out / "lerobot", cams, shape, arm_q is not None, joint_names, fc),
                        staged)
            info["lerobot"] = out / "lerobot"
        offset = 0
        if plan.include_expert:
            eo = expert_outcome(plan_task(cfg), model).motion.xyzw()
            ep_, eq_ = fc.poses_to_file(expert.pos, expert.quat_xyzw)
            eg_ = fc.gripper_to_file(expert.gripper)
            h5.add(replace(expert, pos=ep_, quat_xyzw=eq_, gripper=eg_), key="demo_0", attrs={"fte_expert": True},
                   actions=actions_from_poses(ep_, eq_, eg_, **conv),
                   objects={nm: fc.objects_to_file(v[0]) for nm, v in eo.items()} or None)
            offset = 1
        # Entered last, so left first: its writes are done (or dropped) before any writer is
        # finished or aborted; an exception of a write is raised here and aborts every writer.
        bg = stack.enter_context(BackgroundWriter(depth=1))
        for i in range(n):
            idx = int(res.perturbations.index[i])
            attrs = {
                "fte_seed": int(res.perturbations.seed),
                "fte_index": idx,
                "fte_perturbation": res.perturbations.record(i),
                "fte_goals_pos": b.goals.pos[i],
                "fte_goals_quat_xyzw": b.goals.quat_xyzw[i],
                "fte_object_poses": {nm: res.object_poses[nm][i].round(9).tolist() for nm in res.object_poses},
                "fte_method": plan.method,
                **(plan.demo_attrs(i) if plan.demo_attrs is not None else {}),
            }
            t, p, q, g = b.t[i], b.pos[i], b.quat_xyzw[i], b.gripper[i]
            jq = None if arm_q is None else arm_q[i]
            bounds = b.bounds
            objs = {nm: v[i] for nm, v in obj_xyzw.items()}
            images = {}
            if resample:
                tr, pr, qr, gr, jr, bounds, near = stored_samples(t, p, q, g, b.bounds, rate, joints=jq,
                                                                  gripper_joints=n_grip)
                oa = None
                if obj_all is not None:  # at the dataset's samples, as the hand is resampled
                    oa = resample_poses(t, obj_all[i], tr)
                    objs = {nm: oa[:, j] for j, nm in enumerate(obj_names)}
                    if twin is not None:  # the twin's bodies where the environment's replay puts them
                        if jr is not None and robot is not None:  # the stored states and their actions
                            fp, fq, fg = stored_ee_states(robot, fc, jr)
                        else:
                            fp, fq = fc.poses_to_file(pr, qr)
                            fg = fc.gripper_to_file(gr)
                        acts = Episode(t=tr, eef_pos=fp, eef_quat_xyzw=fq, gripper=fg, rot6d=oc.rot6d,
                                       action_kind=oc.action).actions
                        sim = stored_twin_poses(twin, robot if jr is not None else None, fc, acts, pr, qr, gr, jr,
                                                rate, {nm: v[i] for nm, v in res.object_poses.items()},
                                                kind=oc.action, rot6d=oc.rot6d)
                        for j, nm in enumerate(obj_names):
                            if nm in sim:
                                oa[:, j] = _xyzw_of(sim[nm])
                        objs = {nm: oa[:, j] for j, nm in enumerate(obj_names)}
                if renderer is not None:
                    traj = {nm: _mats(objs[nm]) for nm in movable if nm in objs}
                    pert = camera_perturbations(renderer.rig, res.perturbations.seed, idx)
                    frames = renderer.render_episode(pr, qr, gr, traj, perturbation=pert,
                                                     jitter_seed=[res.perturbations.seed, idx, 0x1D],
                                                     progress=_frame_progress(bar, i, n), joints=jr)
                    images = {k: (np.ascontiguousarray(frames[c][..., ::-1]) if bgr else frames[c])
                              for k, c in zip(keys, cams)} if h5_images else {}
                    attrs["fte_camera_perturbation"] = {c: {"trans_m": pt[0].round(6).tolist(),
                                                            "rotvec_rad": pt[1].round(6).tolist()}
                                                        for c, pt in zip(cams, pert)}
                    if idx % contact_every == 0 and idx // contact_every < plan.contact_demos:
                        pick = np.linspace(0, len(tr) - 1, 6).astype(int)
                        for c in cams:
                            info["contact"][c].append((idx, [frames[c][j] for j in pick], tr[pick] - tr[0]))
                t, p, q, g, jq = tr, pr, qr, gr, jr
            # What the robot reports: with joints, its end-effector frame by forward kinematics and
            # the finger joint's gripper value (what its rollout feeds a policy); else the
            # synthesized pose in the stored frames.
            if jq is not None and robot is not None:
                p, q, g = stored_ee_states(robot, fc, jq)
            else:
                p, q = fc.poses_to_file(p, q)
                g = fc.gripper_to_file(g)
            objs = {nm: fc.objects_to_file(v) for nm, v in objs.items()}
            if resample:
                oa_f = None if oa is None else np.stack([objs[nm] for nm in obj_names], axis=1)
                ep_in = dict(t=t, eef_pos=p, eef_quat_xyzw=q, gripper=g, joints=jq, joint_names=joint_names,
                             task=task_text, attrs={"fte_index": idx}, rot6d=oc.rot6d, action_kind=oc.action,
                             objects=oa_f, object_names=obj_names if oa_f is not None else ())
                ep = Episode(images={c: frames[c] for c in cams} if renderer is not None else {}, **ep_in)
            attrs["fte_segment_bounds"] = np.asarray(bounds, dtype=np.int64)
            act = ep.actions if resample else actions_from_poses(p, q, g, **conv)
            # written in the writer thread while the next demo renders
            bg.submit(_write_demo, h5, zw, lw, sink, idx, ep_in if resample else None, ep if resample else None,
                      (f"demo_{i + offset}", t, p, q, g),
                      {"attrs": attrs, "marks": bounds[1:-1], "images": images or None, "joints": jq, "actions": act,
                       "objects": objs or None})
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    return info
