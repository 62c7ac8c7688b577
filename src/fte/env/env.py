"""A task as a gymnasium environment: closed-loop control in the splat, objects in the physics twin.

:class:`TaskEnv` runs one task config (any task.yaml or a built-in example):

- ``reset(seed=k)`` draws instance ``k`` of the task's perturbation distribution (objects, start,
  cameras) with the held-out instance seed (:mod:`fte.env.instances`), and places the arm at the
  start of that instance's synthesized demo;
- ``step(action)`` takes an action in the dataset's layout (``output.action`` / ``output.rot6d``),
  decodes it to a tool target (:func:`fte.env.spaces.target_from_action`), solves the robot's IK
  from the current joints (:func:`fte.robot.control.reach`: limits enforced; a target the IK
  cannot reach within the robot's tolerance, or a joint step over the velocity limit, is clipped
  and counted), drives the physics twin's gripper to the reached tool pose over one control
  period (``1 / render.rate_hz``, :meth:`fte.sim.Twin.step`), reads the objects' poses from the
  twin, and renders the cameras from the splat when rendering (the datasets' object poses are
  these calls on their stored actions: :func:`fte.task.outputs.stored_twin_poses`);
- observations are exactly a dataset sample (:func:`fte.env.spaces.observation`);
- ``info`` carries the task's success so far (:mod:`fte.env.outcome`), its predicates, physical
  validity, the writing error, the IK and speed clips, and at the episode's end the end
  effector's and the arm's collisions with the scene's density field.

Reward is 1 on the step at which the task first succeeds (then ``terminated`` when
``terminate_on_success``), else 0; episodes are truncated after ``max_steps``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import FteError
from ..extras import require
from .instances import Instances, Reference, heldout_seed, load_task
from .outcome import clip_bounds, episode_outcome
from .spaces import ObsLayout, action_space, observation, observation_space, target_from_action

__all__ = ["TaskEnv", "HORIZON_FACTOR"]

gym = require("gymnasium", "env", "the closed-loop environments (fte.env)")

#: Default episode length: this many times the instance's synthesized demo (a policy may be
#: slower than the demos it learnt from), in control steps.
HORIZON_FACTOR = 1.5


def _pose(pos, quat_xyzw) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(quat_xyzw).as_matrix()
    m[:3, 3] = pos
    return m


class TaskEnv(gym.Env):
    """One task as a closed-loop environment (see the module docstring).

    Parameters
    ----------
    task : TaskConfig, str or Path
        A task config, a task.yaml, or a built-in example's name (``push-pick-place``, ...).
    render : bool, optional
        Render the cameras into the observations (default: the task's ``render.enabled``).
        Off: low-dimensional observations only, much faster.
    instance_seed : int, optional
        Seed of the instance stream (default ``synth.seed + HELDOUT_OFFSET``, disjoint from the
        datasets'); ``reset(seed=k)`` is demo ``k`` of a run with this seed.
    max_steps : int, optional
        Episode length in control steps (default :data:`HORIZON_FACTOR` x the instance's demo).
    terminate_on_success : bool, optional
        End the episode at the first step at which the task succeeds (default: yes, except for
        a task with a ``writing_error`` predicate, judged at the end of the episode: two strokes
        of the examples' "A" are already within its bound).
    observe_objects : bool
        Include ``lowdim_object_<name>`` (the datasets store them; a policy may ignore them).
    method : str, optional
        Synthesis method of the instances' reference demos (default as ``fte synth``).
    objects : {"physics", "kinematic"}
        How the objects move: ``physics`` (default), the physics twin (MuJoCo: grasps, pushes,
        releases and rests by contact), driven one control period per step towards the tool pose
        the IK reached. The datasets' object poses are made the same way (the twin driven by each
        demo's stored actions, executed by :func:`fte.robot.control.execute_actions`, the
        function this environment steps with): replaying a demo's stored actions reproduces its
        stored object poses exactly and its images. ``kinematic``: the kinematic object model
        (:mod:`fte.motion.attach`: grasped where the gripper closes on an object, pushed in the
        segments where the expert pushes, here the instance's segments by sample index,
        released onto the support below), recomputed over the episode at every step at the
        control rate; the datasets store it only where the twin does not run
        (``task_check.twin: off``, or no MuJoCo), computed along the full-rate path, so a pushed
        object's stored pose is not reproduced to the millimetre then.
    render_mode : {"rgb_array"}, optional
        ``env.render()`` returns the cameras side by side.
    quiet : bool
        No progress output while the task is prepared.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task, *, render: bool | None = None, instance_seed: int | None = None,
                 max_steps: int | None = None, terminate_on_success: bool | None = None, observe_objects: bool = True,
                 method: str | None = None, render_mode: str | None = None, objects: str = "physics",
                 quiet: bool = True):
        from ..sim import Twin
        from ..task.twin import twin_scene

        cfg = load_task(task)
        self.instances = Instances(cfg, method=method, quiet=quiet)
        self.cfg = cfg = self.instances.cfg
        self.plan, self.model, self.scene = self.instances.plan, self.instances.model, self.instances.scene
        self.robot = self.instances.robot
        self.rate_hz = self.instances.rate_hz
        self.dt = 1.0 / self.rate_hz
        self.metadata = {**self.metadata, "render_fps": self.rate_hz}
        self.instance_seed = heldout_seed(cfg) if instance_seed is None else int(instance_seed)
        self.max_steps = None if max_steps is None else int(max_steps)
        if terminate_on_success is None:
            # A partly written letter can already be within a writing-error bound: a writing
            # task is judged at the end of the episode.
            terminate_on_success = not any(p.kind == "writing_error" for p in self.plan.success)
        self.terminate_on_success = bool(terminate_on_success)
        if render_mode not in (None, "rgb_array"):
            raise FteError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        do_render = bool(cfg.render.enabled if render is None else render)
        if do_render and (self.scene is None or not cfg.cameras):
            if render:
                raise FteError(f"{cfg.name}: rendering needs a 'scene' and at least one camera")
            do_render = False
        self.rendering = do_render
        self.renderer = None
        keys: tuple = ()
        shape = None
        if do_render or render_mode == "rgb_array":
            if self.scene is None or not cfg.cameras:
                raise FteError(f"{cfg.name}: render_mode needs a 'scene' and at least one camera")
            from ..task.render import demo_renderer
            from ..task.robot import render_robot

            self.renderer = demo_renderer(cfg, self.scene, robot=self.robot if render_robot(cfg) else None)
            key_of = dict(zip((c.name for c in cfg.cameras), cfg.camera_keys))
            keys = tuple(key_of[c] for c in self.renderer.camera_names) if do_render else ()
            rig = self.renderer.rig
            shape = {key_of[c.name]: tuple(rig.size_of(i)[::-1]) for i, c in enumerate(rig.cameras)}
        if objects not in ("physics", "kinematic"):
            raise FteError(f"objects: expected 'physics' or 'kinematic', got {objects!r}")
        self.objects = objects
        self.twin = Twin(twin_scene(cfg, self.scene)) if objects == "physics" else None
        self._bodies = {b.name for b in self.twin.scene.bodies} if self.twin is not None else set()
        jn = ()
        if self.robot is not None:
            jn = tuple(self.robot.arm_joints) + tuple(self.robot.options.gripper_joints)
        objects = tuple(cfg.objects) if observe_objects else ()
        self.layout = self.instances.layout(joint_names=jn, object_names=objects, camera_keys=keys, image_shape=shape)
        lim = None
        if self.robot is not None:
            r = self.robot
            a, b = sorted(r.options.gripper_map)
            ng = len(r.gripper_qidx)
            lim = (np.concatenate([r.lower, np.full(ng, a)]), np.concatenate([r.upper, np.full(ng, b)]))
        self.observation_space = observation_space(self.layout, lim)
        self.action_space = action_space(self.layout)
        self._next_index = 0
        self._ref: Reference | None = None

    # -- state --------------------------------------------------------------------------------

    @property
    def steps(self) -> int:
        """Control steps taken in this episode."""
        return self._steps

    @property
    def reference(self) -> Reference | None:
        """The current instance and its synthesized demo."""
        return self._ref

    def _joints_of(self, q: np.ndarray, g: float) -> np.ndarray:
        r = self.robot
        return np.concatenate([q, np.repeat(r.gripper_joint_value(np.array(g)), len(r.gripper_qidx))])

    def _object_poses(self) -> dict:
        if self.twin is None:
            return self._kinematic_poses()
        sim = self.twin.object_poses()
        return {nm: sim[nm] if nm in sim else self._ref.initial_poses[nm] for nm in self.cfg.objects}

    def _kinematic_poses(self) -> dict:
        from ..outcomes import object_motion_of

        h = self._hist
        pos = np.stack(h["pos"] + [self._pos])[None]
        quat = np.stack(h["quat"] + [self._quat])[None]
        g = np.asarray(h["gripper"] + [self._g])[None]
        t_n = pos.shape[1]
        init = {nm: p[None] for nm, p in self._ref.initial_poses.items()}
        m = object_motion_of(self.plan, self.model, pos, quat, g, np.arange(t_n) * self.dt,
                             clip_bounds(self._ref.bounds, t_n), init)
        return {nm: m.poses[nm][0, -1] if nm in m.poses else self._ref.initial_poses[nm] for nm in self.cfg.objects}

    def _images(self) -> dict:
        if self.renderer is None:
            return {}
        m = _pose(self._pos, self._quat)
        movable = {nm: p for nm, p in self._poses_now.items() if nm in self.renderer.movable}
        jq = None if self.robot is None else self._joints_of(self._q, self._g)
        rig = self.renderer.rig
        links = None
        if any(rig.link_of(i) is not None for i in range(len(rig.cameras))):  # cameras on the arm's links
            links = [None if rig.link_of(i) is None else
                     np.asarray(rig.link_of(i).poses(jq[None], np.array([self._g])))[0] for i in range(len(rig.cameras))]
        imgs = self.renderer.render_frame(m, self._g, movable, self._ref.camera_perturbation, self._jitter, joints=jq,
                                          link_poses=links)
        key_of = dict(zip((c.name for c in self.cfg.cameras), self.cfg.camera_keys))
        return {key_of[c]: im for c, im in zip(self.renderer.camera_names, imgs)}

    def _obs(self) -> dict:
        self._last_images = self._images() if (self.rendering or self.render_mode) else {}
        jq = None if self.robot is None else self._joints_of(self._q, self._g)
        return observation(self.layout, self._pos, self._quat, self._g, jq, self._poses_now,
                           self._last_images if self.rendering else None)

    def _record(self) -> None:
        h = self._hist
        h["pos"].append(self._pos.copy())
        h["quat"].append(self._quat.copy())
        h["gripper"].append(self._g)
        if self._q is not None:
            h["q"].append(self._q.copy())
        for nm, p in self._poses_now.items():
            h["poses"].setdefault(nm, []).append(p)

    # -- gymnasium ------------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start instance ``seed`` (default: the next one) of the instance stream.

        ``options``: ``{"index": k}`` picks instance ``k`` without reseeding; ``{"instance_seed": s}``
        draws from another stream (``{"instance_seed": synth.seed, "index": i}`` is demo ``i`` of
        the dataset itself, for the replay test).
        """
        super().reset(seed=seed)
        options = dict(options or {})
        bad = set(options) - {"index", "instance_seed"}
        if bad:
            raise FteError(f"reset options: unknown {sorted(bad)}; expected 'index', 'instance_seed'")
        idx = int(options.get("index", seed if seed is not None else self._next_index))
        if idx < 0:
            raise FteError(f"reset: instance index must be >= 0, got {idx}")
        iseed = int(options.get("instance_seed", self.instance_seed))
        self._next_index = idx + 1
        ref = self.instances.get(iseed, idx)
        self._ref = ref
        self._pos, self._quat, self._g = ref.pos[0].copy(), ref.quat_xyzw[0].copy(), float(ref.gripper[0])
        self._q = None
        if self.robot is not None:
            from ..robot import tool_poses

            self._q = np.asarray(ref.arm_q[0], dtype=np.float64).copy()
            m = tool_poses(self.robot, self._q, self._g)
            self._pos, self._quat = m[:3, 3].copy(), Rotation.from_matrix(m[:3, :3]).as_quat()
        if self.twin is not None:
            self.twin.reset({nm: p for nm, p in ref.initial_poses.items() if nm in self._bodies}, self._pos,
                            self._quat, self._g)
        self._jitter = np.random.default_rng([ref.seed, ref.index, 0x1D])
        self._hist = {"pos": [], "quat": [], "gripper": [], "q": [], "poses": {}}
        self._poses_now = self._object_poses()
        self._record()
        self._steps = 0
        self._clips = {"ik": 0, "speed": 0}
        self._succeeded = False
        self._limit = self.max_steps if self.max_steps is not None else int(np.ceil(HORIZON_FACTOR * (ref.n - 1)))
        obs = self._obs()
        return obs, self._info(final=False)

    def _apply_ik(self, p: np.ndarray, q: np.ndarray, g: float) -> tuple[np.ndarray, np.ndarray]:
        # the writers' stored_twin_poses executes a demo's actions with the same function
        from ..robot.control import reach

        r = reach(self.robot, self._q, p, q, g, self.dt)
        self._clips["ik"] += int(r.ik_clipped)
        self._clips["speed"] += int(r.speed_clipped)
        self._q = r.q
        return r.pos, r.quat_xyzw

    def step(self, action):
        if self._ref is None:
            raise FteError("step: call reset() first")
        p, q, g = target_from_action(self.layout, action, self._pos, self._quat)
        if self.robot is not None:
            p, q = self._apply_ik(p, q, g)
        self._pos, self._quat, self._g = p, q, g
        if self.twin is not None:
            self.twin.step(p, q, g, self.dt)
        self._poses_now = self._object_poses()
        self._steps += 1
        self._record()
        obs = self._obs()
        out = self._outcome(validity=False)
        if self.terminate_on_success:
            first = out.success and not self._succeeded
            self._succeeded |= out.success
        else:  # judged at the end: success is the outcome of the episode as it stands
            first = out.success and not self._succeeded
            self._succeeded = out.success
        terminated = bool(self._succeeded and self.terminate_on_success)
        truncated = bool(not terminated and self._steps >= self._limit)
        if terminated or truncated:  # validity is decided over the whole episode
            out = self._outcome(validity=True)
        info = self._info(final=terminated or truncated, outcome=out)
        return obs, 1.0 if first else 0.0, terminated, truncated, info

    def _outcome(self, validity: bool):
        h = self._hist
        poses = {nm: np.stack(v) for nm, v in h["poses"].items()}
        return episode_outcome(self.plan, self.model, poses, np.stack(h["pos"]), self._ref.bounds, validity=validity)

    def collisions(self) -> dict:
        """The episode's collisions with the scene's density field so far: ``ee_collided``,
        ``ee_min_clearance`` (the tool point, as synthesis measures it) and with a robot
        ``arm_collided``, ``arm_min_clearance`` (its collision points, as the robot stage)."""
        if self.scene is None:
            return {}
        from ..pipeline import scene_collisions

        h = self._hist
        pos = np.stack(h["pos"])
        bounds = clip_bounds(self._ref.bounds, len(pos))
        ee = scene_collisions(self.cfg, self.model, self.scene, [pos], [bounds], [self._ref.initial_poses])
        out = {"ee_collided": bool(ee["collided"][0]), "ee_min_clearance": float(ee["min_clearance"][0])}
        if self.robot is not None:
            from ..joint_space import _fixed_inputs
            from ..plan import avoid_context
            from ..robot import arm_collisions

            _, _, _, points, arm_scene = _fixed_inputs(self.robot, self.instances.expert, self.plan, self.scene)
            ctx = avoid_context(self.plan, self.model, arm_scene,
                                {nm: p[None] for nm, p in self._ref.initial_poses.items()}, enabled=True)
            arm = arm_collisions(self.robot, points, np.stack(h["q"])[None], np.asarray(h["gripper"])[None], ctx,
                                 bounds)
            out.update(arm_collided=bool(arm.collided[0]), arm_min_clearance=float(arm.clearance[0]))
        return out

    def _info(self, final: bool, outcome=None) -> dict:
        ref = self._ref
        info = {"instance_seed": ref.seed, "instance_index": ref.index, "step": self._steps,
                "ik_clips": self._clips["ik"], "speed_clips": self._clips["speed"], "success": self._succeeded}
        if outcome is not None:
            info.update(success_now=outcome.success, predicates=outcome.predicates, valid=outcome.valid,
                        invalid_reasons=list(outcome.invalid_reasons))
            if outcome.writing_error is not None:
                info["writing_error"] = outcome.writing_error
        if final:
            info.update(self.collisions())
        return info

    def render(self):
        """The cameras of the current step side by side, (H, W * cameras, 3) uint8 RGB
        (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        return self.camera_frame()

    def camera_frame(self) -> np.ndarray:
        """The cameras of the current step side by side, (H, W * cameras, 3) uint8 RGB (for
        videos; rendered now when this step has no images yet)."""
        if self.renderer is None:
            raise FteError(f"{self.cfg.name}: no cameras are rendered (render=False and no render_mode)")
        if not self._last_images:
            self._last_images = self._images()
        return np.concatenate(list(self._last_images.values()), axis=1)

    def episode(self) -> dict:
        """The episode so far: ``pos (T, 3)``, ``quat_xyzw (T, 4)``, ``gripper (T,)``, ``q (T, n)``
        (with a robot), ``object_poses`` name -> (T, 4, 4), task frame."""
        h = self._hist
        return {"pos": np.stack(h["pos"]), "quat_xyzw": np.stack(h["quat"]), "gripper": np.asarray(h["gripper"]),
                "q": np.stack(h["q"]) if h["q"] else None,
                "object_poses": {nm: np.stack(v) for nm, v in h["poses"].items()}}
