"""Task instances of the closed-loop environment, and the synthesized demo of each.

An instance is what ``fte synth`` would draw for demo ``index`` of a run with seed ``seed``: the
objects' poses, the start pose, the cameras' viewpoint change, with the synthesis pipeline's
redraws (a first draw that fails its task, or that the robot cannot run, is replaced by the next
block of the same demo's stream, exactly as :func:`fte.pipeline.synth_range` does). The
environment draws its instances from a seed disjoint from the datasets' (``synth.seed`` +
:data:`HELDOUT_OFFSET`), so evaluation never sees a training instance.

:class:`Instances` computes, per instance, its :class:`Reference`: the synthesized demo stored as the
datasets store it (at ``render.rate_hz``, the same resampling, actions and joints as
:func:`fte.task.outputs.write_outputs`; the objects' poses kinematic): its first sample is the
instance's initial state and its actions are the expert-replay policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import TaskConfig, load_config
from ..errors import FteError

__all__ = ["Reference", "Instances", "HELDOUT_OFFSET", "load_task", "heldout_seed"]

#: The environment's instances are drawn with ``synth.seed + HELDOUT_OFFSET`` by default: demo
#: ``i`` of a run draws from the stream ``(seed, i)``, so no instance is one a dataset drawn
#: with ``synth.seed`` (or any seed below the offset) holds.
HELDOUT_OFFSET = 1_000_003


def heldout_seed(cfg: TaskConfig) -> int:
    """The default instance seed of a task: ``synth.seed + HELDOUT_OFFSET``."""
    return int(cfg.synth.seed) + HELDOUT_OFFSET


_EXAMPLES: dict = {}


def load_task(task) -> TaskConfig:
    """A :class:`TaskConfig` from a config, a task.yaml path or a built-in example's name.

    An example is written once per process into a temporary folder (its expert demo and
    task.yaml) and read from there, as ``fte synth --example`` does; the folder is removed when
    the process exits.
    """
    if isinstance(task, TaskConfig):
        return task
    s = str(task)
    from ..examples import _REGISTRY

    if s in _REGISTRY and not Path(s).exists():
        if s not in _EXAMPLES:
            import atexit
            import shutil
            import tempfile

            from ..examples import write_example

            d = Path(tempfile.mkdtemp(prefix=f"fte-env-{s}-"))
            atexit.register(shutil.rmtree, d, ignore_errors=True)  # read lazily until the process ends
            _EXAMPLES[s] = write_example(s, d, scene_assets=False)
        return load_config(_EXAMPLES[s])
    p = Path(s)
    if not p.exists():
        raise FteError(f"{s}: no such task file, and no built-in example of that name "
                       f"(examples: {', '.join(sorted(_REGISTRY))})")
    return load_config(p)


@dataclass(frozen=True, eq=False)
class Reference:
    """One instance and its synthesized demo, as the datasets store it (dataset rate).

    Attributes
    ----------
    seed, index : int
        The run seed and demo index the instance was drawn as.
    attempt : int
        The redraw that was kept (0: the first draw).
    t : (T,) s, pos : (T, 3) m, quat_xyzw : (T, 4), gripper : (T,) 0 open .. 1 closed
        The demo's tool path in the task frame (fte's tool frame) at the stored samples.
    joints : (T, J) rad or None
        Arm then gripper joints, as stored (``lowdim_joint_states``); None without a robot.
    arm_q : (T, n) rad or None
        The arm joints alone.
    actions : (T, 10) float32
        The stored actions (``output.action`` / ``output.rot6d`` layout, the files' conventions).
    bounds : (K + 1,) int
        Segment boundaries at the stored samples.
    object_poses : dict name -> (T, 4, 4)
        Every task object's kinematic pose (:mod:`fte.motion.attach`) at the stored samples
        (the datasets store the physics twin's for the bodies it simulates, when it runs).
    initial_poses : dict name -> (4, 4)
        Every configured object's pose at the start of the instance.
    camera_perturbation : list of (trans (3,), rotvec (3,)) or None
        The scene cameras' viewpoint change of this instance (None: the task has no cameras).
    kinematic_success : bool
        The demo does its task by the kinematic check (the synthesis pipeline's).
    """

    seed: int
    index: int
    attempt: int
    t: np.ndarray
    pos: np.ndarray
    quat_xyzw: np.ndarray
    gripper: np.ndarray
    joints: np.ndarray | None
    arm_q: np.ndarray | None
    actions: np.ndarray
    bounds: np.ndarray
    object_poses: dict
    initial_poses: dict
    camera_perturbation: list | None
    kinematic_success: bool

    @property
    def n(self) -> int:
        """Stored samples ``T``."""
        return int(len(self.t))


class Instances:
    """The synthesized demos of a task's instances (the synthesis pipeline without writing).

    Parameters
    ----------
    cfg : TaskConfig
    method : str, optional
        Synthesis method of the reference demos (default: as ``fte synth`` picks it).
    quiet : bool
        No progress output.
    """

    def __init__(self, cfg: TaskConfig, method: str | None = None, quiet: bool = True):
        from ..pipeline import RunSpec, resolve_method, run_context
        from ..progress import Reporter

        cfg = cfg.model_copy(update={"base_dir": Path(cfg.base_dir).resolve()})
        self.cfg = cfg
        m, oa = resolve_method(method, cfg.scene is not None, bool(cfg.avoid.enabled))
        self.method = m
        self._rep = Reporter(quiet)
        self.spec = RunSpec(cfg=cfg, method=m, oa_on=oa, n=1, seed=int(cfg.synth.seed), batch_size=None,
                            planner_obstacles=False, render=False, formats=(), keep_expert=False, renderer=None)
        self.ctx = run_context(self.spec, self._rep)
        self.expert, self.model, self.plan, self.scene = self.ctx
        self.robot = None
        if cfg.robot is not None:
            from ..pipeline import _robot_of
            from ..task.robot import task_robot

            self.robot = _robot_of(cfg, task_robot)
        from ..task.robot import task_conventions

        #: How the task's files store poses and the gripper (the robot's conventions).
        self.conventions = task_conventions(cfg, self.robot)
        self._cache: dict = {}

    def layout(self, **kw):
        """The task's :class:`fte.env.spaces.ObsLayout` (its output layouts and conventions);
        keyword arguments set the rest."""
        from .spaces import ObsLayout

        oc = self.cfg.output
        return ObsLayout(rot6d=oc.rot6d, action=oc.action, conventions=self.conventions, robot=self.robot,
                         channel_order=oc.channel_order, **kw)

    @property
    def rate_hz(self) -> float:
        """The control and dataset rate, Hz (``render.rate_hz``)."""
        return float(self.cfg.render.rate_hz)

    def get(self, seed: int, index: int) -> Reference:
        """The :class:`Reference` of demo ``index`` of a run with ``seed`` (cached)."""
        key = (int(seed), int(index))
        if key not in self._cache:
            self.prefetch(seed, [index])
        return self._cache[key]

    def prefetch(self, seed: int, indices) -> None:
        """Synthesize the references of several instances in one batch (what ``fte synth``
        would write for them)."""
        from dataclasses import replace

        from ..methods import synthesize_method
        from ..outcomes import task_outcome
        from ..pipeline import SynthRequest, robot_stage, task_stage_of

        idx = np.array(sorted({int(i) for i in indices} - {k[1] for k in self._cache if k[0] == int(seed)}),
                       dtype=np.int64)
        if not len(idx):
            return
        spec = replace(self.spec, seed=int(seed))
        demo, model, plan, scene = self.ctx
        res = synthesize_method(self.method, model, plan, len(idx), int(seed), scene=scene, index=idx)
        res, task = task_stage_of(spec, self.ctx, res, self._rep)
        redo = None if task is None or not task.report["reject_failed"] else (
            lambda sub: ~task_outcome(plan, model, sub).ok)
        res, _ = robot_stage(self.cfg, demo, model, plan, res, method=self.method, seed=int(seed), scene=scene,
                             request=SynthRequest(), reporter=self._rep, extra_reject=redo)
        kept = [int(i) for i in res.perturbations.index]
        missing = sorted(set(idx.tolist()) - set(kept))
        if missing:
            raise FteError(f"{self.cfg.name}: instances {missing} of seed {seed} are left out by the synthesizer "
                           "(no draw does its task or is feasible for the robot after the redraws): use other seeds")
        out = task_outcome(plan, model, res)
        self._store(int(seed), res, out)

    def _store(self, seed: int, res, out) -> None:
        from ..io.episode import Episode, resample_poses
        from ..task.outputs import _mats, stored_samples

        cfg = self.cfg
        b = res.batch
        rate = self.rate_hz
        arm_q = b.extras.get("arm_q")
        xyzw = out.motion.xyzw()
        names = tuple(xyzw)
        rig = None
        if cfg.cameras:
            from ..task.render import camera_rig

            rig = camera_rig(cfg, self.robot)
        attempts = res.perturbations.attempt
        from .spaces import file_states

        lay = self.layout()
        for i in range(b.n):
            idx = int(res.perturbations.index[i])
            jq = None if arm_q is None else np.asarray(arm_q[i], dtype=np.float64)
            ng = 0 if jq is None or self.robot is None else jq.shape[1] - self.robot.n
            tr, pr, qr, gr, jr, bounds, _ = stored_samples(b.t[i], b.pos[i], b.quat_xyzw[i], b.gripper[i], b.bounds,
                                                           rate, joints=jq, gripper_joints=ng)
            objs = {}
            if names:
                oa = resample_poses(b.t[i], np.stack([xyzw[nm][i] for nm in names], axis=1), tr)
                objs = {nm: _mats(oa[:, j]) for j, nm in enumerate(names)}
            # the stored actions: of the path in the files' conventions, as the writers compute them
            fp, fq, fg = file_states(lay, pr, qr, gr, jr)
            ep = Episode(t=tr, eef_pos=fp, eef_quat_xyzw=fq, gripper=fg, rot6d=cfg.output.rot6d,
                         action_kind=cfg.output.action)
            pert = None
            if rig is not None:
                from ..scene.render.demos import camera_perturbations

                pert = camera_perturbations(rig, seed, idx)
            n_arm = None if self.robot is None else self.robot.n
            self._cache[(seed, idx)] = Reference(
                seed=seed, index=idx, attempt=0 if attempts is None else int(attempts[i]), t=tr - tr[0], pos=pr,
                quat_xyzw=qr, gripper=gr, joints=jr, arm_q=None if jr is None else jr[:, :n_arm], actions=ep.actions,
                bounds=np.asarray(bounds, dtype=np.int64), object_poses=objs,
                initial_poses={nm: np.asarray(v[i], dtype=np.float64) for nm, v in res.object_poses.items()},
                camera_perturbation=pert, kinematic_success=bool(out.ok[i]))
