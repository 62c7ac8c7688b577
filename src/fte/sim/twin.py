"""The physics twin: a MuJoCo model of a task that a gripper path drives, and demo replays.

:class:`Twin` holds one model and its data: :meth:`Twin.reset` places the objects and the gripper,
:meth:`Twin.step` drives the gripper to a pose and opening over a time step (the closed-loop
environment's step), :meth:`Twin.object_poses` says where the objects are. :func:`replay_batch`
replays many demos at once with ``mujoco.rollout`` (threads, no Python per physics step) and
records the objects' poses at every demo sample; :func:`replay` is one demo. :func:`replay_steps`
drives a :class:`Twin` one :meth:`Twin.step` per sample, as the closed-loop environment does (the
datasets' object poses at their rate).

The gripper's palm follows the commanded path through a stiff weld to a mocap target (so the
contacts see its real velocity: friction carries a grasped object); between two commands the
target moves linearly in position and by normalised linear interpolation in orientation, the
opening linearly. The fingers are force-limited position servos. Objects move by physics only:
nothing attaches them to the gripper.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..errors import input_error
from ..extras import require
from .mjcf import PEN_NEAR_M, scene_xml
from .model import TwinScene

__all__ = ["Twin", "TwinReplay", "replay", "replay_batch", "replay_steps", "mujoco_available"]

_WHAT = "the physics twin (fte.sim)"

# The weld (time constant two steps) trails a target moving at constant speed by about three
# steps: the target is set that far ahead along the path (measured: the tracking error of a
# 0.3 m/s carry drops from 1.9 mm to 0.2 mm).
_LEAD_STEPS = 3


def mujoco_available() -> bool:
    """Whether MuJoCo can be imported (the ``sim`` extra)."""
    try:
        import mujoco  # noqa: F401
    except ImportError:
        return False
    return True


def _mujoco():
    return require("mujoco", "sim", _WHAT)


def _wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    return np.concatenate([q_xyzw[..., 3:], q_xyzw[..., :3]], axis=-1)


def _poses_from(pos: np.ndarray, q_wxyz: np.ndarray) -> np.ndarray:
    """(..., 4, 4) from positions (..., 3) and MuJoCo quaternions (..., 4) wxyz."""
    w, x, y, z = np.moveaxis(q_wxyz / np.linalg.norm(q_wxyz, axis=-1, keepdims=True), -1, 0)
    out = np.zeros(pos.shape[:-1] + (4, 4))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    out[..., :3, 3] = pos
    out[..., 3, 3] = 1.0
    return out


def _quat_wxyz_of(m: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return _wxyz(Rotation.from_matrix(np.asarray(m)[..., :3, :3]).as_quat())


def _nlerp(qa: np.ndarray, qb: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of quaternions (..., 4) by ``s`` (...), shortest arc."""
    sign = np.where(np.sum(qa * qb, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    q = (1 - s)[..., None] * qa + s[..., None] * sign * qb
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _interp_path(t: np.ndarray, pos: np.ndarray, quat_xyzw: np.ndarray, opening: np.ndarray,
                 ts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One demo's commanded pose and opening at times ``ts`` (held outside ``t``): pos (S, 3),
    quat wxyz (S, 4), opening (S,)."""
    ts = np.clip(ts, t[0], t[-1])
    i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    s = np.clip((ts - t[i]) / np.maximum(t[i + 1] - t[i], 1e-12), 0.0, 1.0)
    p = pos[i] + s[:, None] * (pos[i + 1] - pos[i])
    q = _nlerp(_wxyz(quat_xyzw[i]), _wxyz(quat_xyzw[i + 1]), s)
    w = opening[i] + s * (opening[i + 1] - opening[i])
    return p, q, w


class Twin:
    """One MuJoCo model and data of a :class:`TwinScene`.

    Parameters
    ----------
    scene : TwinScene

    Raises
    ------
    FteError
        MuJoCo is not installed (with the ``pip install`` line).
    """

    def __init__(self, scene: TwinScene):
        if not isinstance(scene, TwinScene):
            raise input_error("Twin", "scene", f"expected a TwinScene, got {type(scene).__name__}")
        mj = _mujoco()
        self._mj = mj
        self.scene = scene
        self.model = mj.MjModel.from_xml_string(scene_xml(scene))
        self.data = mj.MjData(self.model)
        m = self.model
        self.movable = scene.movable
        self.static = tuple(b.name for b in scene.bodies if not b.movable)
        #: qpos address of each movable body's free joint (pos 3 + quat wxyz 4).
        self.qadr = np.array([m.joint(f"obj_{n}").qposadr[0] for n in self.movable], np.int64)
        self.vadr = np.array([m.joint(f"obj_{n}").dofadr[0] for n in self.movable], np.int64)
        self.palm_qadr = int(m.joint("palm").qposadr[0])
        self.palm_vadr = int(m.joint("palm").dofadr[0])
        self.finger_qadr = np.array([m.joint(f"finger_{s}").qposadr[0] for s in "ab"], np.int64)
        self.ee_mocap = int(m.body("ee_target").mocapid[0])
        self.static_mocap = np.array([m.body(f"fix_{n}").mocapid[0] for n in self.static], np.int64)
        # Sensor addresses: depth (found, dist), touch a (found), touch b (found) per movable body.
        self.s_depth = np.array([m.sensor(f"depth_{n}").adr[0] for n in self.movable], np.int64)
        #: Touch sensors per movable body: pad a, pad b (and the pen).
        self.tools = ("a", "b") + (("pen",) if scene.gripper.pen is not None else ())
        self.s_touch = np.array([[m.sensor(f"touch_{s}_{n}").adr[0] for s in self.tools] for n in self.movable],
                                np.int64).reshape(-1, len(self.tools))
        self._cmd = None  # last commanded (pos (3,), quat wxyz (4,), opening)

    # -- state ------------------------------------------------------------------------------

    def _check_pose(self, who: str, pos, quat_xyzw) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(pos, dtype=np.float64)
        q = np.asarray(quat_xyzw, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise input_error(who, "pos", f"expected 3 finite numbers (m), got {pos!r}")
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
            raise input_error(who, "quat_xyzw", f"expected a quaternion of 4 finite numbers, got {quat_xyzw!r}")
        return p, _wxyz(q / np.linalg.norm(q))

    def reset(self, object_poses: dict | None = None, pos=(0.0, 0.0, 1.0), quat_xyzw=(1.0, 0.0, 0.0, 0.0),
              gripper: float = 0.0) -> None:
        """Place the objects and the gripper, at rest.

        Parameters
        ----------
        object_poses : dict name -> (4, 4), optional
            ``world_from_object`` of any body (movable or static); the others at their
            :attr:`TwinBody.pose`. Names the scene has no body for are ignored.
        pos : (3,) m, quat_xyzw : (4,)
            The end-effector pose (default: 1 m above the origin, pointing down).
        gripper : float
            0 open .. 1 closed.
        """
        mj, m, d = self._mj, self.model, self.data
        # Poses of objects the twin has no body for (a decal, the plant, the table plane) are
        # ignored: a demo's record of every configured object can be passed as it is.
        poses = dict(object_poses or {})
        mj.mj_resetData(m, d)
        for b in self.scene.bodies:
            M = np.asarray(poses.get(b.name, b.pose), dtype=np.float64)
            if M.shape != (4, 4) or not np.all(np.isfinite(M)):
                raise input_error("Twin.reset", f"object_poses[{b.name!r}]", f"expected a finite (4, 4), got {M.shape}")
            q = _quat_wxyz_of(M)
            if b.movable:
                a = self.qadr[self.movable.index(b.name)]
                d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = M[:3, 3], q
            else:
                k = self.static_mocap[self.static.index(b.name)]
                d.mocap_pos[k], d.mocap_quat[k] = M[:3, 3], q
        p, q = self._check_pose("Twin.reset", pos, quat_xyzw)
        w = float(self.scene.gripper.opening(gripper))
        a = self.palm_qadr
        d.qpos[a:a + 3], d.qpos[a + 3:a + 7] = p, q
        d.mocap_pos[self.ee_mocap], d.mocap_quat[self.ee_mocap] = p, q
        d.qpos[self.finger_qadr] = w / 2
        d.ctrl[:] = w / 2
        mj.mj_forward(m, d)
        self._cmd = (p, q, w)

    def step(self, pos, quat_xyzw, gripper: float, dt: float) -> None:
        """Drive the gripper to ``pos`` / ``quat_xyzw`` / ``gripper`` over ``dt`` seconds.

        The target moves from the last command to this one linearly over the physics steps of
        ``dt`` (``round(dt / timestep_s)``, at least one).
        """
        if self._cmd is None:
            raise input_error("Twin.step", None, "call reset() first")
        p1, q1 = self._check_pose("Twin.step", pos, quat_xyzw)
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise input_error("Twin.step", "dt", f"expected a positive time step in s, got {dt!r}")
        w1 = float(self.scene.gripper.opening(gripper))
        p0, q0, w0 = self._cmd
        n = max(1, int(round(dt / self.model.opt.timestep)))
        mj, m, d = self._mj, self.model, self.data
        s = np.arange(1, n + 1) / n
        # The pose target leads by the weld's lag, extrapolated along this step's motion.
        sl = s + _LEAD_STEPS / n
        qs = _nlerp(np.broadcast_to(q0, (n, 4)), np.broadcast_to(q1, (n, 4)), sl)
        for i in range(n):
            d.mocap_pos[self.ee_mocap] = p0 + sl[i] * (p1 - p0)
            d.mocap_quat[self.ee_mocap] = qs[i]
            d.ctrl[:] = (w0 + s[i] * (w1 - w0)) / 2
            mj.mj_step(m, d)
        self._cmd = (p1, q1, w1)

    @property
    def time(self) -> float:
        """Simulated time since reset, s."""
        return float(self.data.time)

    def object_poses(self) -> dict[str, np.ndarray]:
        """Every body's ``world_from_object`` now: name -> (4, 4)."""
        d = self.data
        out = {}
        for b in self.scene.bodies:
            if b.movable:
                a = self.qadr[self.movable.index(b.name)]
                out[b.name] = _poses_from(d.qpos[a:a + 3].copy(), d.qpos[a + 3:a + 7].copy())
            else:
                k = self.static_mocap[self.static.index(b.name)]
                out[b.name] = _poses_from(d.mocap_pos[k].copy(), d.mocap_quat[k].copy())
        return out

    def ee_pose(self) -> np.ndarray:
        """The palm's (end-effector frame's) actual pose, (4, 4)."""
        a = self.palm_qadr
        return _poses_from(self.data.qpos[a:a + 3].copy(), self.data.qpos[a + 3:a + 7].copy())

    def opening(self) -> float:
        """The fingers' actual opening, m."""
        return float(self.data.qpos[self.finger_qadr].sum())

    def touching(self, sensordata: np.ndarray) -> np.ndarray:
        """(..., B, tools) bool from sensor values (..., nsensordata): a pad touches a body (a
        contact found), the pen is within :data:`fte.sim.mjcf.PEN_NEAR_M` of it."""
        v = sensordata[..., self.s_touch]
        out = v > 0
        if len(self.tools) > 2:
            out[..., 2] = v[..., 2] < PEN_NEAR_M
        return out

    def finger_contact(self) -> dict[str, tuple[bool, ...]]:
        """Per movable body: whether it touches finger a, finger b (and the pen) now."""
        t = self.touching(self.data.sensordata)
        return {n: tuple(bool(x) for x in t[i]) for i, n in enumerate(self.movable)}

    def penetration(self) -> dict[str, float]:
        """Per movable body: depth of its deepest contact now, m (0 without contact)."""
        sd = self.data.sensordata
        return {n: float(max(0.0, -sd[self.s_depth[i] + 1]) if sd[self.s_depth[i]] > 0 else 0.0)
                for i, n in enumerate(self.movable)}


@dataclass(frozen=True, eq=False)
class TwinReplay:
    """One demo replayed in the twin, at the demo's samples.

    Attributes
    ----------
    t : (T,) float64, s
        The demo's sample times.
    object_poses : dict name -> (T, 4, 4) float64
        Every body's ``world_from_object`` (static bodies constant).
    finger_contact : dict name -> (T,) bool
        The movable body touched a finger pad during the physics steps up to this sample (since
        the previous one).
    grasped : dict name -> (T,) bool
        It touched both pads.
    pen_contact : dict name -> (T,) bool
        The held pen's tip came within 1 mm of it (:data:`fte.sim.mjcf.PEN_NEAR_M`; empty without a pen).
    max_penetration_m : float
        Deepest contact of any movable body over every physics step (model sanity: a few
        millimetres at most).
    initial_penetration_m : float
        Deepest contact at the start, before any step: objects placed into each other or into an
        obstacle (an invalid scene: the physics pushes them apart at once).
    max_tracking_error_m : float
        Largest distance of the simulated end-effector from the commanded one at the samples.
    opening_m : (T,) float64
        The fingers' simulated opening.
    """

    t: np.ndarray
    object_poses: dict
    finger_contact: dict
    grasped: dict
    pen_contact: dict
    max_penetration_m: float
    initial_penetration_m: float
    max_tracking_error_m: float
    opening_m: np.ndarray

    def final_poses(self) -> dict[str, np.ndarray]:
        """name -> (4, 4) at the last sample."""
        return {n: p[-1] for n, p in self.object_poses.items()}

    def gap(self, poses: dict) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """How far other poses of the bodies (the kinematic ones a demo stores) are from these.

        Parameters
        ----------
        poses : dict name -> (T, 4, 4)
            At the same samples; bodies missing from it are skipped.

        Returns
        -------
        dict name -> (position distance (T,) m, rotation angle (T,) rad)
        """
        out = {}
        for n, sim in self.object_poses.items():
            if n not in poses:
                continue
            k = np.asarray(poses[n], dtype=np.float64)
            if k.shape != sim.shape:
                raise input_error("TwinReplay.gap", f"poses[{n!r}]", f"expected shape {sim.shape}, got {k.shape}")
            d = np.linalg.norm(k[:, :3, 3] - sim[:, :3, 3], axis=1)
            c = (np.einsum("tij,tij->t", k[:, :3, :3], sim[:, :3, :3]) - 1) / 2
            out[n] = (d, np.arccos(np.clip(c, -1.0, 1.0)))
        return out


def _as_batch(t, pos, quat, gripper) -> tuple[np.ndarray, ...]:
    who = "replay_batch"
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3:
        raise input_error(who, "pos", f"expected (N, T, 3) positions, m, got shape {pos.shape}")
    n, T = pos.shape[:2]
    if T < 2:
        raise input_error(who, "pos", f"expected at least 2 samples, got {T}")
    t = np.asarray(t, dtype=np.float64)
    t = np.broadcast_to(t, (n, T)) if t.shape == (T,) else t
    quat = np.asarray(quat, dtype=np.float64)
    gripper = np.asarray(gripper, dtype=np.float64)
    for name, a, shape in (("t", t, (n, T)), ("quat_xyzw", quat, (n, T, 4)), ("gripper", gripper, (n, T))):
        if a.shape != shape:
            raise input_error(who, name, f"expected shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise input_error(who, name, "has non-finite values")
    if not np.all(np.isfinite(pos)):
        raise input_error(who, "pos", "has non-finite values")
    if np.any(np.diff(t, axis=1) <= 0):
        raise input_error(who, "t", "sample times must increase")
    return t, pos, quat, gripper


def replay_batch(scene: TwinScene, t, pos, quat_xyzw, gripper, object_poses0: dict | None = None, *,
                 threads: int | None = None, chunk_s: float = 1.0) -> list[TwinReplay]:
    """Replay ``N`` demos in the twin.

    Parameters
    ----------
    scene : TwinScene
    t : (T,) or (N, T) float, s
    pos : (N, T, 3) float, m, task frame
    quat_xyzw : (N, T, 4) float
    gripper : (N, T) float, 0 open .. 1 closed
    object_poses0 : dict name -> (N, 4, 4) or (4, 4), optional
        Each demo's initial body poses (default: the scene's); names with no body are ignored
        (``SynthResult.object_poses`` can be passed as it is).
    threads : int, optional
        Worker threads of ``mujoco.rollout`` (default: the CPUs this process may use, at most 8).
    chunk_s : float
        Simulated seconds per rollout call (bounds the memory of the recorded steps).

    Returns
    -------
    list of TwinReplay
        One per demo. Demos shorter than the longest keep their last command until the end.
    """
    mj = _mujoco()
    from mujoco import rollout as mj_rollout

    t, pos, quat, gripper = _as_batch(t, pos, quat_xyzw, gripper)
    n, T = pos.shape[:2]
    twin = Twin(scene)
    m = twin.model
    poses0 = {}
    bodies = {b.name for b in scene.bodies}
    for name, a in (object_poses0 or {}).items():
        if name not in bodies:
            continue  # an object with no body in the twin (see Twin.reset)
        a = np.asarray(a, dtype=np.float64)
        if a.shape == (4, 4):
            a = np.broadcast_to(a, (n, 4, 4))
        if a.shape != (n, 4, 4):
            raise input_error("replay_batch", f"object_poses0[{name!r}]", f"expected (N={n}, 4, 4) or (4, 4), got {a.shape}")
        poses0[name] = a
    spec_init = int(mj.mjtState.mjSTATE_FULLPHYSICS)
    init = np.zeros((n, mj.mj_stateSize(m, spec_init)))
    sens0 = np.zeros((n, m.nsensordata))
    # The static bodies' poses are mocap poses: constant controls of the rollout.
    static_pos = np.zeros((n, m.nmocap, 3))
    static_quat = np.zeros((n, m.nmocap, 4))
    for i in range(n):
        twin.reset({k: v[i] for k, v in poses0.items()}, pos[i, 0], quat[i, 0], gripper[i, 0])
        mj.mj_getState(m, twin.data, init[i], spec_init)
        sens0[i] = twin.data.sensordata
        static_pos[i], static_quat[i] = twin.data.mocap_pos, twin.data.mocap_quat
    # Controls: finger targets, the mocap positions and orientations (gripper target + static bodies).
    spec = int(mj.mjtState.mjSTATE_CTRL) | int(mj.mjtState.mjSTATE_MOCAP_POS) | int(mj.mjtState.mjSTATE_MOCAP_QUAT)
    ncontrol = mj.mj_stateSize(m, spec)
    assert ncontrol == m.nu + 7 * m.nmocap  # the order below: ctrl, mocap_pos, mocap_quat
    dt = float(m.opt.timestep)
    opening = scene.gripper.opening(gripper)
    dur = t[:, -1] - t[:, 0]
    nsteps = int(np.ceil(dur.max() / dt - 1e-9))
    # The physics step index whose end is nearest to each sample.
    k_of = np.clip(np.rint((t - t[:, :1]) / dt).astype(np.int64), 0, nsteps)
    nb = len(twin.movable)
    qpos_at = np.zeros((n, T, nb, 7))
    palm_at = np.zeros((n, T, 3))
    open_at = np.zeros((n, T))
    ntool = len(twin.tools)
    touch_cum = np.zeros((n, T, nb, ntool))
    # Sample 0: the reset state.
    qa = 1 + twin.qadr  # FULLPHYSICS: time, then qpos
    for j in range(7):
        qpos_at[:, 0, :, j] = init[:, qa + j]
    palm_at[:, 0] = init[:, 1 + twin.palm_qadr:1 + twin.palm_qadr + 3]
    open_at[:, 0] = init[:, 1 + twin.finger_qadr].sum(axis=1)
    touch0 = twin.touching(sens0).astype(np.float64)  # (n, nb, ntool)
    touch_cum[:, 0] = touch0
    running = touch0.copy()
    found0 = sens0[:, twin.s_depth] > 0
    init_pen = np.maximum(np.where(found0, -sens0[:, twin.s_depth + 1], 0.0).max(axis=1, initial=0.0), 0.0)
    max_pen = init_pen.copy()
    chunk = max(1, int(round(chunk_s / dt)))
    nthread = threads if threads is not None else min(8, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                                                     else (os.cpu_count() or 1))
    nthread = max(1, int(nthread))
    datas = [mj.MjData(m) for _ in range(nthread)]
    state = init.copy()
    emo = twin.ee_mocap
    with mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0) as ro:
        for c0 in range(0, nsteps, chunk):
            nc = min(chunk, nsteps - c0)
            # Step j (0-based overall) ends at time (j + 1) dt: its target is the path there.
            ts = (np.arange(c0, c0 + nc) + 1 + _LEAD_STEPS) * dt
            ctrl = np.zeros((n, nc, ncontrol))
            mp = np.repeat(static_pos[:, None], nc, axis=1)
            mq = np.repeat(static_quat[:, None], nc, axis=1)
            for i in range(n):
                p, q, w = _interp_path(t[i] - t[i, 0], pos[i], quat[i], opening[i], ts)
                ctrl[i, :, :m.nu] = (w / 2)[:, None]
                mp[i, :, emo], mq[i, :, emo] = p, q
            ctrl[:, :, m.nu:m.nu + 3 * m.nmocap] = mp.reshape(n, nc, -1)
            ctrl[:, :, m.nu + 3 * m.nmocap:] = mq.reshape(n, nc, -1)
            st, sd = ro.rollout(m, datas, state, ctrl, control_spec=spec, chunk_size=max(1, n // (nthread * 4)))
            # Contacts and depths over every step of the chunk.
            touch = twin.touching(sd).astype(np.float64)                    # (n, nc, nb, ntool)
            cum = running[:, None] + np.cumsum(touch, axis=1)
            found = sd[:, :, twin.s_depth] > 0
            depth = np.where(found, -sd[:, :, twin.s_depth + 1], 0.0)
            if nb:
                max_pen = np.maximum(max_pen, depth.max(axis=(1, 2)))
            # The samples that fall in this chunk: k in (c0, c0 + nc] -> row k - c0 - 1.
            sel = (k_of > c0) & (k_of <= c0 + nc)
            di, si = np.nonzero(sel)
            rows = k_of[di, si] - c0 - 1
            if len(di):
                qpos_at[di, si] = st[di, rows][:, qa[:, None] + np.arange(7)]
                palm_at[di, si] = st[di, rows][:, 1 + twin.palm_qadr + np.arange(3)]
                open_at[di, si] = st[di, rows][:, 1 + twin.finger_qadr].sum(axis=1)
                touch_cum[di, si] = cum[di, rows]
            running = cum[:, -1]
            state = st[:, -1].copy()
    out = []
    for i in range(n):
        poses = {}
        for b in scene.bodies:
            if b.movable:
                j = twin.movable.index(b.name)
                poses[b.name] = _poses_from(qpos_at[i, :, j, :3], qpos_at[i, :, j, 3:])
            else:
                k = twin.static_mocap[twin.static.index(b.name)]
                poses[b.name] = np.broadcast_to(_poses_from(static_pos[i, k], static_quat[i, k]), (T, 4, 4)).copy()
        # Touched since the previous sample: the running count went up (sample 0: touching at reset).
        tc = touch_cum[i]
        inc = np.concatenate([tc[:1], np.diff(tc, axis=0)], axis=0) > 0     # (T, nb, ntool)
        contact = {nm: inc[:, j, :2].any(axis=1) for j, nm in enumerate(twin.movable)}
        grasp = {nm: inc[:, j, :2].all(axis=1) for j, nm in enumerate(twin.movable)}
        pen = {nm: inc[:, j, 2] for j, nm in enumerate(twin.movable)} if ntool > 2 else {}
        err = float(np.linalg.norm(palm_at[i] - pos[i], axis=1).max())
        out.append(TwinReplay(t=t[i].copy(), object_poses=poses, finger_contact=contact, grasped=grasp,
                              pen_contact=pen, max_penetration_m=float(max_pen[i]),
                              initial_penetration_m=float(init_pen[i]), max_tracking_error_m=err,
                              opening_m=open_at[i].copy()))
    return out


def replay(scene: TwinScene, t, pos, quat_xyzw, gripper, object_poses0: dict | None = None, **kw) -> TwinReplay:
    """Replay one demo: ``t`` (T,) s, ``pos`` (T, 3) m, ``quat_xyzw`` (T, 4), ``gripper`` (T,),
    ``object_poses0`` name -> (4, 4). See :func:`replay_batch`."""
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2:
        raise input_error("replay", "pos", f"expected (T, 3) positions, m, got shape {pos.shape}")
    return replay_batch(scene, np.asarray(t, dtype=np.float64)[None], pos[None],
                        np.asarray(quat_xyzw, dtype=np.float64)[None], np.asarray(gripper, dtype=np.float64)[None],
                        {k: np.asarray(v, dtype=np.float64)[None] for k, v in (object_poses0 or {}).items()}, **kw)[0]


def replay_steps(twin: Twin | TwinScene, pos, quat_xyzw, gripper, dt: float,
                 object_poses0: dict | None = None) -> dict[str, np.ndarray]:
    """Drive the twin through a path one command per sample, as the closed-loop environment does.

    :meth:`Twin.reset` at sample 0 (the objects at ``object_poses0``, the gripper at the first
    pose and opening), then one :meth:`Twin.step` of ``dt`` towards each following sample: the
    same calls in the same order as :class:`fte.env.TaskEnv` makes for the same commands, so an
    environment replaying the path reproduces these poses up to the float noise of its commands.
    (:func:`replay_batch` instead follows a full-rate path between the physics steps.)

    Parameters
    ----------
    twin : Twin or TwinScene
        A twin to run (reset here), or the scene to build one of.
    pos : (T, 3) float, m, task frame
    quat_xyzw : (T, 4) float
        The commanded end-effector (tool) poses.
    gripper : (T,) float, 0 open .. 1 closed
    dt : float, s
        The control period (``1 / render.rate_hz``).
    object_poses0 : dict name -> (4, 4), optional
        The bodies' initial poses (default the scene's; names with no body are ignored).

    Returns
    -------
    dict name -> (T, 4, 4) float64
        Every body's ``world_from_object`` after each command (sample 0: at reset).
    """
    tw = twin if isinstance(twin, Twin) else Twin(twin)
    pos = np.asarray(pos, dtype=np.float64)
    quat = np.asarray(quat_xyzw, dtype=np.float64)
    g = np.asarray(gripper, dtype=np.float64).reshape(-1)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) < 1:
        raise input_error("replay_steps", "pos", f"expected (T, 3) positions, m, got shape {pos.shape}")
    if quat.shape != (len(pos), 4) or g.shape != (len(pos),):
        raise input_error("replay_steps", "quat_xyzw/gripper",
                          f"expected ({len(pos)}, 4) and ({len(pos)},), got {quat.shape} and {g.shape}")
    tw.reset(object_poses0, pos[0], quat[0], float(g[0]))
    first = tw.object_poses()
    out = {nm: np.empty((len(pos), 4, 4)) for nm in first}
    for nm, m in first.items():
        out[nm][0] = m
    for k in range(1, len(pos)):
        tw.step(pos[k], quat[k], float(g[k]), dt)
        for nm, m in tw.object_poses().items():
            out[nm][k] = m
    return out
