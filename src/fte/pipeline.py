"""The main jobs behind the CLI: ``synth`` (config -> demos.h5, metrics.json, plots) and ``eval``.

Each is a plain function over the Python API, so a script can run it too. The task config is
read here (and in :mod:`fte.task`) and nowhere below: the layers under it get typed options.
"""

from __future__ import annotations

import json
import shutil
import time
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from .config import TaskConfig, load_config
from .demo import Demo
from .errors import FteError
from .evaluate import demo_metrics, metrics_report
from .io.atomic import atomic_path
from .io.loaders import load_demo
from .io.teleop_h5 import list_demo_keys, read_teleop_h5
from .methods import METHODS, SynthResult, synthesize_method
from .motion.retime import retime_hesitations
from .motion.segment import segment
from .motion.skill import SkillModel, fit
from .outcomes import task_outcome
from .task.preflight import check_synth
from .progress import Reporter
from .runs.folder import SHARDS_DIR, OutputFolder, Staging, is_no_space, no_space_error, synth_output_names
from .task.outputs import FORMATS, OutputPlan, conventions_summary, stored_samples, write_outputs
from .task.plan import plan_task
from .task.robot import load_expert, task_conventions

__all__ = ["prepare", "run_synth", "run_eval", "batch_metrics", "scene_collisions", "SynthRequest", "SynthOutputs",
           "resolve_method", "RunSpec", "synth_range", "synth_shard", "finish_run", "DEFAULT_SHARD_SIZE",
           "robot_stage", "RobotStage"]

#: Demos per shard of a sharded run when ``shard_size`` is not given.
DEFAULT_SHARD_SIZE = 8


def prepare(cfg: TaskConfig) -> tuple[Demo, SkillModel]:
    """Load the expert (its hesitations compressed with ``retime``), segment it and fit its pose
    DMPs, checking it against the config."""
    demo = retime_hesitations(load_expert(cfg), cfg.retime)
    segs = segment(demo, cfg.segmentation)
    if cfg.segments and len(cfg.segments) != len(segs):
        raise FteError(
            f"{cfg.expert_path}: the config lists {len(cfg.segments)} segments but the demo splits into "
            f"{len(segs)} (at samples {[s.start for s in segs[1:]]}); fix the marks or the config's segments"
        )
    labels = [c.label for c in cfg.segments] if cfg.segments else []
    segs = [replace(s, label=labels[s.index] if labels else "") for s in segs]
    return demo, fit(demo, segs, cfg.dmp)


@dataclass(frozen=True)
class SynthRequest:
    """What one ``synth`` run overrides of its task config (None: the config's value).

    Attributes
    ----------
    num_demos, seed, batch_size, include_expert : override the config's ``synth`` section
    quiet : no progress output
    plots : write the figures
    avoid : override ``avoid.enabled`` (obstacle avoidance, for tasks with a scene)
    compare_oa : also synthesize the same demos with avoidance switched the other way and report
        both runs' metrics in metrics.json (``compare_oa``); demos.h5 holds the configured run
    render : override ``render.enabled`` (camera images; needs ``scene`` and ``cameras``)
    formats : datasets to write besides demos.h5 (added to ``output.formats``): ``dp-zarr``,
        ``lerobot``
    renderer : ``auto``, ``cpu`` or ``gsplat`` (default: ``render.renderer``)
    method : ``fte``, ``fte-oa``, ``planner`` or ``trajopt`` (default: ``fte-oa`` when the task has a
        scene and avoidance is on, else ``fte``); see :mod:`fte.methods`
    planner_obstacles : the planner plans against the density field
    shard_size : run in shards of this many demos (:mod:`fte.runs`); each shard is synthesized,
        rendered and written on its own, then all are merged into the same files an unsharded
        run writes. Implied (with :data:`DEFAULT_SHARD_SIZE`) by ``workers``, ``ray_address``, ``resume``
    workers : run the shards on a local Ray instance with this many CPUs (``fte[ray]``)
    resume : keep the completed (checksum-verified) shards of an interrupted run with the same
        settings and redo the rest
    ray_address : run the shards on the Ray cluster at this address (the output folder must be
        reachable from every node)
    overwrite : accept an output folder holding files fte did not write (they are replaced)
    keep_infeasible : with a ``robot``, write demos the robot cannot run flagged (``fte_feasible``
        false, ``fte_infeasible_reasons``) instead of redrawing them
    keep_failed : write demos that fail their task or are physically invalid flagged
        (``fte_task_success`` / ``fte_valid`` false, ``fte_task_failures``) instead of redrawing them
    """

    num_demos: int | None = None
    seed: int | None = None
    batch_size: int | None = None
    include_expert: bool | None = None
    quiet: bool = False
    plots: bool = True
    avoid: bool | None = None
    compare_oa: bool = False
    render: bool | None = None
    formats: tuple[str, ...] = ()
    renderer: str | None = None
    method: str | None = None
    planner_obstacles: bool = False
    shard_size: int | None = None
    workers: int | None = None
    resume: bool = False
    ray_address: str | None = None
    overwrite: bool = False
    keep_infeasible: bool = False
    keep_failed: bool = False

    def __post_init__(self):
        object.__setattr__(self, "formats", tuple(self.formats or ()))
        if self.num_demos is not None and int(self.num_demos) < 1:
            raise FteError(f"num_demos must be >= 1, got {self.num_demos}")
        if self.batch_size is not None and int(self.batch_size) < 1:
            raise FteError(f"batch_size must be >= 1, got {self.batch_size}")
        if self.seed is not None and not 0 <= int(self.seed) < 2**63:
            raise FteError(f"seed must be in [0, 2**63), got {self.seed}")
        bad = [f for f in self.formats if f not in FORMATS]
        if bad:
            raise FteError(f"formats: unknown {bad}; expected some of {list(FORMATS)}")
        for name in ("shard_size", "workers"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or int(v) != v or int(v) < 1):
                raise FteError(f"{name} must be an integer >= 1, got {v!r}")
        if self.method is not None and self.method not in METHODS:
            raise FteError(f"method: unknown {self.method!r}; expected one of {', '.join(METHODS)}")


def resolve_method(method: str | None, has_scene: bool, avoid: bool, planner_obstacles: bool = False) -> tuple[str, bool]:
    """The method a run uses and whether its demos avoid obstacles, decided once.

    Parameters
    ----------
    method : str or None
        Asked for (None: ``fte-oa`` with a scene and ``avoid``, else ``fte``).
    has_scene : bool
    avoid : bool
        Avoidance asked for (the config's ``avoid.enabled`` or its override).
    planner_obstacles : bool

    Returns
    -------
    (method, obstacle_avoidance)
    """
    if method is None:
        method = "fte-oa" if (avoid and has_scene) else "fte"
    if method in ("fte", "fte-oa"):
        return method, method == "fte-oa"
    return method, has_scene and (planner_obstacles if method == "planner" else True)


@dataclass(frozen=True)
class SynthOutputs:
    """What :func:`run_synth` wrote and measured."""

    out_dir: Path
    demos_h5: Path
    metrics_json: Path
    plots: tuple[Path, ...]
    summary: dict


def _writing_poses(cfg: TaskConfig, res: SynthResult | None):
    w = cfg.writing
    if w is None or w.object is None:
        return None, None
    base = cfg.objects[w.object].pose.matrix()
    return base, (None if res is None else res.object_poses[w.object])


def run_synth(cfg: TaskConfig | str | Path, out_dir: str | Path, request: SynthRequest | None = None,
              **overrides) -> SynthOutputs:
    """Synthesize demos for a task and write demos.h5, metrics.json and plots/ into ``out_dir``.

    Parameters
    ----------
    cfg : TaskConfig or path of a task YAML
    out_dir : directory (created)
    request : SynthRequest, optional
        The run's overrides of the config; or give its fields as keyword arguments
        (``run_synth(cfg, out, num_demos=8, render=False)``).

    With images or datasets, demos are resampled to the dataset rate (``render.rate_hz``) for
    writing; metrics.json is computed on the stored samples (``fte eval`` of demos.h5 gives its
    numbers), with the full-rate path's summary beside them under ``full_rate``.
    """
    if request is None:
        known = {f.name for f in fields(SynthRequest)}
        bad = sorted(set(overrides) - known)
        if bad:
            raise TypeError(f"run_synth: unknown arguments {bad}")
        request = SynthRequest(**overrides)
    elif overrides:
        request = replace(request, **overrides)
    rq = request
    rep = Reporter(rq.quiet)
    if not isinstance(cfg, TaskConfig):
        cfg = load_config(cfg)
    if cfg.scene is None and (rq.compare_oa or rq.avoid):
        raise FteError(f"{cfg.name}: obstacle avoidance needs a scene (the config has no 'scene' section)")
    if rq.method == "mplib" and cfg.robot is None:
        raise FteError(f"{cfg.name}: --method mplib plans the robot's joints; the task has no 'robot' section")
    if rq.method not in (None, "fte", "fte-oa") and rq.compare_oa:
        raise FteError(f"compare_oa compares fte with and without avoidance; it does not apply to method {rq.method}")
    do_render = bool(cfg.render.enabled if rq.render is None else rq.render)
    if do_render and (cfg.scene is None or not cfg.cameras):
        if rq.render:
            raise FteError(f"{cfg.name}: rendering needs a 'scene' and at least one entry in 'cameras'")
        do_render = False
    method, oa_on = resolve_method(rq.method, cfg.scene is not None,
                                   bool(cfg.avoid.enabled if rq.avoid is None else rq.avoid), rq.planner_obstacles)
    plan = plan_task(cfg)
    n = plan.num_demos if rq.num_demos is None else int(rq.num_demos)
    seed = plan.seed if rq.seed is None else int(rq.seed)
    fmts = tuple(dict.fromkeys(list(cfg.output.formats) + list(rq.formats)))
    keep_expert = bool(cfg.synth.include_expert if rq.include_expert is None else rq.include_expert)
    check_synth(cfg, n, out_dir, request=rq, reporter=rep)  # before any work or file
    out = Path(out_dir)
    spec = RunSpec(cfg=cfg.model_copy(update={"base_dir": Path(cfg.base_dir).resolve()}), method=method,
                   oa_on=oa_on, n=n, seed=seed, batch_size=rq.batch_size, planner_obstacles=rq.planner_obstacles,
                   render=do_render, formats=fmts, keep_expert=keep_expert, renderer=rq.renderer,
                   keep_infeasible=rq.keep_infeasible, keep_failed=rq.keep_failed)
    sharded = bool(rq.shard_size or rq.workers or rq.ray_address or rq.resume)
    t_start = time.perf_counter()
    from .jitcache import kernels_cached

    if not kernels_cached():
        rep.info("compiling kernels (first run only; about a minute, cached for later runs) ...")
    with OutputFolder(out, overwrite=rq.overwrite) as folder:
        folder.check(synth_output_names(fmts, rq.plots))  # what is there is fte's, before any work
        if not rq.resume:  # shards of a dead run (the lock is held: nobody is writing them)
            shutil.rmtree(out / SHARDS_DIR, ignore_errors=True)
        staging = Staging(folder)
        try:
            ctx = run_context(spec, rep)
            if sharded:
                res, written = _run_sharded(spec, ctx, folder, staging, rq, rep)
            else:
                res, written = synth_range(spec, ctx, 0, n, staging.dir, staged=staging.writers, reporter=rep)
            result = finish_run(spec, ctx, res, written, staging, rq, rep, t_start)
        except BaseException as e:
            staging.abort()
            if is_no_space(e):
                raise no_space_error(out) from None
            raise
    if sharded:
        shutil.rmtree(out / SHARDS_DIR, ignore_errors=True)
    return result


@dataclass(frozen=True)
class RunSpec:
    """What every shard of a synth run needs (picklable: Ray sends it to its workers).

    ``cfg`` has an absolute ``base_dir``; the other fields are the run's resolved settings.
    """

    cfg: TaskConfig
    method: str
    oa_on: bool
    n: int
    seed: int
    batch_size: int | None
    planner_obstacles: bool
    render: bool
    formats: tuple[str, ...]
    keep_expert: bool
    renderer: str | None
    keep_infeasible: bool = False
    keep_failed: bool = False


_CONTEXT: list = [None, None]  # (key, (demo, model, plan, scene)) of the last run in this process


def run_context(spec: RunSpec, rep: Reporter | None = None):
    """The expert, its fitted model, the task plan and the scene of a run (built once per process)."""
    key = spec.cfg.model_dump_json()
    if _CONTEXT[0] == key:
        return _CONTEXT[1]
    rep = rep or Reporter(True)
    cfg = spec.cfg
    with rep.stage(f"loading and fitting {cfg.expert_path.name}"):
        demo, model = prepare(cfg)
    from .outcomes import check_task

    plan = plan_task(cfg)
    check_task(plan, model)  # declared attachments, the expert's own task
    rep.info(f"{model.n_segments} segments, {demo.n} samples over {demo.duration:.1f} s")
    scene = None
    if cfg.scene is not None:
        from .task.scene import build_task_scene

        with rep.stage("building the scene and its obstacle field"):
            scene = build_task_scene(cfg)
        rep.info(f"scene: {scene.objects.n} Gaussians, obstacle layers {', '.join(scene.field.names)}")
    ctx = (demo, model, plan, scene)
    _CONTEXT[:] = [key, ctx]
    return ctx


def _synthesize(spec: RunSpec, ctx, m: str, start: int, stop: int, label: str, rep: Reporter) -> SynthResult:
    demo, model, plan, scene = ctx
    bar = rep.bar(stop - start, label)
    r = synthesize_method(m, model, plan, stop - start, spec.seed, scene=scene, batch_size=spec.batch_size,
                          progress=lambda done, total: bar.update(done - bar.n),
                          planner_obstacles=spec.planner_obstacles, start_index=start)
    bar.close()
    return r


def synth_range(spec: RunSpec, ctx, start: int, stop: int, out_dir: Path, *, staged: list | None = None,
                sink=None, defer: tuple[str, ...] = (), reporter: Reporter | None = None):
    """The per-shard work: synthesize demos ``start .. stop - 1``, then render and write them.

    An unsharded run calls it once for all demos (into the output folder, writers staged for the
    final publish); a shard calls it for its range into its own folder. Returns the
    :class:`SynthResult` and what :func:`~fte.task.outputs.write_outputs` wrote.
    """
    rep = reporter or Reporter(True)
    cfg = spec.cfg
    demo, model, plan, scene = ctx
    res = _synthesize(spec, ctx, spec.method, start, stop, f"synthesizing ({spec.method})", rep)
    rep.info(f"synthesized {stop - start} demos with {spec.method} in {res.wall_time_s:.3f} s")
    # The task (object semantics, success, validity): failed demos redrawn; before the robot.
    twin, twin_why = _twin_of(spec, ctx)
    twin_reject = None
    if twin is not None and plan.task_check.reject_twin_failures:
        from .outcomes import twin_outcome

        twin_reject = (lambda sub: ~twin_outcome(plan, model, sub, twin).outcome.success)
    res, task = task_stage_of(spec, ctx, res, rep, extra_reject=twin_reject)
    # The robot (when the task has one): IK, feasibility, arm collisions, redraws; before writing.
    redo = None if task is None or not task.report["reject_failed"] else (
        lambda sub: ~task_outcome(plan, model, sub).ok | (False if twin_reject is None else twin_reject(sub)))
    res, joints = robot_stage(cfg, demo, model, plan, res, method=spec.method, seed=spec.seed, scene=scene,
                              request=SynthRequest(batch_size=spec.batch_size, planner_obstacles=spec.planner_obstacles,
                                                   keep_infeasible=spec.keep_infeasible), reporter=rep,
                              extra_reject=redo)
    res, task_attrs, motion = _task_extras(spec, ctx, res, task, twin, twin_why, rep)
    fields_ = {} if joints is None else dict(joints.output_fields)
    robot_attrs = fields_.pop("demo_attrs", None)
    # demos.h5 in the teleop schema (and images, datasets), streamed demo by demo.
    oplan = OutputPlan(out_dir=Path(out_dir), formats=spec.formats, render=spec.render,
                       include_expert=spec.keep_expert and start == 0, method=spec.method, renderer=spec.renderer,
                       total_demos=spec.n, defer=defer, demo_attrs=_both(robot_attrs, task_attrs),
                       object_motion=motion, twin=twin if motion is not None else None, **fields_)
    fmts = spec.formats
    with rep.stage("writing demos.h5" + (" with rendered images" if spec.render else "")
                   + (f" and {', '.join(fmts)}" if fmts else "")):
        written = write_outputs(cfg, demo, model, res, oplan, scene=scene, reporter=rep, staged=staged, sink=sink)
    if joints is not None:
        written["robot"] = joints.stage.report
    if task is not None:
        written["task"] = task.report
    return res, written


def _both(a, b):
    # demos.h5 attributes from the robot stage and the task stage, together.
    if a is None or b is None:
        return a or b
    return lambda i: {**a(i), **b(i)}


_TWIN: list = [None, None]  # (config key, TwinScene) of the last run in this process


def _twin_of(spec: RunSpec, ctx):
    """The physics twin's scene of a run, or ``(None, why not)``: ``task_check.twin: off``, or
    ``auto`` without MuJoCo installed (``on`` without it is an error before any work)."""
    from .sim import mujoco_available

    demo, model, plan, scene = ctx
    mode = plan.task_check.twin
    if not plan.task_check.enabled or mode == "off":
        return None, "task_check.twin is off" if plan.task_check.enabled else "task_check is off"
    if not mujoco_available():
        return None, "mujoco is not installed (pip install 'follow-the-expert[sim]'): kinematic checks only"
    key = spec.cfg.model_dump_json()
    if _TWIN[0] != key:
        from .task.twin import twin_scene

        _TWIN[:] = [key, twin_scene(spec.cfg, scene)]
    return _TWIN[1], None


def task_stage_of(spec: RunSpec, ctx, res: SynthResult, rep: Reporter, extra_reject=None):
    """The task stage of a run (:func:`fte.outcomes.task_stage`), or ``(res, None)`` when the
    task's ``task_check.enabled`` is off."""
    from .outcomes import task_stage

    demo, model, plan, scene = ctx
    if not plan.task_check.enabled:
        return res, None
    with rep.stage("the task: object motion, success, validity"):
        ts = task_stage(plan, model, res, method=spec.method, seed=spec.seed, scene=scene,
                        batch_size=spec.batch_size, planner_obstacles=spec.planner_obstacles,
                        keep_failed=spec.keep_failed, reporter=rep, extra_reject=extra_reject)
    r = ts.report
    a, b = r["first_draw"], r["after_redraws"]
    rep.info(f"task: {a['task_success']:.1%} of demos succeed and {a['valid']:.1%} are valid at first draw; "
             f"{r['redraws']['total']} redraws, {r['dropped']['count']} left out; after: {b['ok']:.1%}")
    return ts.result, ts


def _task_extras(spec: RunSpec, ctx, res: SynthResult, task, twin=None, twin_why=None, rep=None):
    """The written demos' task outcome in ``batch.extras`` (``task_success``, ``task_valid``, and
    with the physics twin ``twin_success``, ``twin_gap_m``) and their demos.h5 attributes (after
    the robot stage, whose redraws may have replaced some) and the objects' motion the writers
    store; the twin's summary goes to the task stage's report."""
    if task is None:
        return res, None, None
    demo, model, plan, scene = ctx
    out = task_outcome(plan, model, res)
    b = res.batch
    extras = {**b.extras, "task_success": out.success.copy(), "task_valid": out.valid.copy()}
    tw = None
    if twin is not None:
        from .outcomes import twin_outcome

        with (rep or Reporter(True)).stage(f"the physics twin: replaying {b.n} demos in MuJoCo"):
            tw = twin_outcome(plan, model, res, twin, kinematic=out)
        extras["twin_success"] = tw.outcome.success.copy()
        extras["twin_gap_m"] = tw.gap_m.copy()
        task.report["twin"] = tw.summary()
        if rep is not None:
            s = task.report["twin"]
            rep.info(f"physics twin: {s['task_success']:.1%} of demos do their task in MuJoCo (agreement with the "
                     f"kinematic check {s['agreement_with_kinematic']:.1%}; objects at the end "
                     f"{s['final_gap_m']['median'] * 1e3:.1f} mm from the kinematic poses, median, "
                     f"{s['final_gap_m']['max'] * 1e3:.1f} mm at most)")
    else:
        task.report["twin"] = {"ran": False, "skipped": twin_why}
        if rep is not None:
            rep.info(f"physics twin skipped: {twin_why}")

    def attrs(i):
        a = {"fte_task_success": bool(out.success[i]), "fte_valid": bool(out.valid[i]),
             "fte_task_failures": out.why(i)}
        if tw is not None:
            a.update(fte_twin_success=bool(tw.outcome.success[i]), fte_twin_gap_m=float(tw.gap_m[i]))
        return a

    # What the writers store: with the twin, its replay's poses of the bodies it simulates (the
    # writers replay them again at the dataset rate, as the environment does); else kinematic.
    return replace(res, batch=replace(b, extras=extras)), attrs, (out.motion if tw is None else tw.outcome.motion)


def synth_shard(spec: RunSpec, start: int, stop: int, folder: Path) -> None:
    """One shard of a sharded run (:mod:`fte.runs`): its demos' files in ``folder``."""
    from .runs.shards import EpisodeStore, save_contact, save_result

    ctx = run_context(spec)
    lossless_zarr = "dp-zarr" in spec.formats and spec.cfg.output.image_codec == "blosc"
    store = EpisodeStore(folder, frames=spec.render and not lossless_zarr) if "lerobot" in spec.formats else None
    try:
        res, written = synth_range(spec, ctx, start, stop, folder, sink=store, defer=("lerobot",))
        if store is not None:
            store.close()
    except BaseException:
        if store is not None:
            store.abort()
        raise
    save_result(folder / "result.npz", res)
    save_contact(folder / "contact.npz", written["contact"])
    if written.get("robot") is not None:
        (folder / "robot.json").write_text(json.dumps(written["robot"]))
    if written.get("task") is not None:
        (folder / "task.json").write_text(json.dumps(written["task"]))


def _run_sharded(spec: RunSpec, ctx, folder, staging, rq: SynthRequest, rep: Reporter):
    """Run the shards (here or on Ray), then merge them into the staged outputs."""
    from .io.background import BackgroundWriter
    from .runs.manifest import prepare_shards_dir, recorded_shard_size, run_key
    from .runs.merge import ShardMerge
    from .runs.runner import run_shards
    from .runs.shards import concat_results, load_contact, load_result, shard_ranges
    from .task.outputs import dp_zarr_writer, lerobot_writer

    cfg = spec.cfg
    root = folder.path / SHARDS_DIR
    size = rq.shard_size or (recorded_shard_size(root) if rq.resume else None) or DEFAULT_SHARD_SIZE
    shards = shard_ranges(spec.n, size)
    key = run_key({"cfg": cfg.model_dump(mode="json", exclude={"base_dir"}), "spec": {
        k: getattr(spec, k) for k in ("method", "n", "seed", "planner_obstacles", "render", "formats", "keep_expert",
                                      "renderer")}, "shard_size": size}, files=[cfg.expert_path])
    prepare_shards_dir(root, key, shards, bool(rq.resume))
    rep.info(f"{len(shards)} shards of up to {size} demos"
             + (f" on Ray ({rq.ray_address or f'{rq.workers} local workers'})" if rq.workers or rq.ray_address else ""))
    shape = (cfg.cameras[0].height, cfg.cameras[0].width) if spec.render else None
    merge = ShardMerge(
        staging.dir, staging.writers,
        make_zarr=(lambda p, c, j, jn: dp_zarr_writer(cfg, p, c, shape, j, jn)) if "dp-zarr" in spec.formats else None,
        make_lerobot=(lambda p, c, j, jn: lerobot_writer(cfg, p, c, shape, j, jn)) if "lerobot" in spec.formats
        else None)
    # Each shard is merged (its LeRobot episodes encoded) in a background thread as soon as it and
    # every shard before it are complete, while the next shards render; the merge sees the
    # shards in demo order, as a merge after the last one would.
    complete: set[int] = set()
    nxt = [0]
    with BackgroundWriter(depth=len(shards), name="fte-merge") as bg:
        def on_complete(s):
            complete.add(s.start)
            while nxt[0] < len(shards) and shards[nxt[0]].start in complete:
                bg.submit(merge.add, root / shards[nxt[0]].name)
                nxt[0] += 1

        failures = run_shards(synth_shard, spec, shards, root, key, workers=rq.workers, ray_address=rq.ray_address,
                              reporter=rep, on_complete=on_complete)
        if failures:
            lines = "; ".join(f"{f.shard.describe()} after {f.attempts} attempts: {f.error}" for f in failures)
            raise FteError(f"{folder.path}: {len(failures)} of {len(shards)} shards failed ({lines}); the "
                           f"{len(shards) - len(failures)} completed shards are kept: rerun with --resume")
        bar = rep.bar(spec.n, "merging shards")
        bar.update(merge.done)
        merge.progress = lambda done: bar.update(done - bar.n)
        with rep.stage("merging shards into demos.h5" + (f" and {', '.join(spec.formats)}" if spec.formats else "")):
            bg.close()
        bar.update(merge.done - bar.n)
        bar.close()
    written = merge.finish()
    folders = [root / s.name for s in shards]
    res = concat_results([load_result(f / "result.npz") for f in folders])
    cams = tuple(c.name for c in cfg.cameras) if spec.render else ()
    contact = {c: [] for c in cams}
    for f in folders:
        for c, rows in load_contact(f / "contact.npz").items():
            contact[c].extend(rows)
    written.update(rate_hz=float(cfg.render.rate_hz) if (spec.render or spec.formats) else None, cameras=cams,
                   contact=contact)
    robot = [json.loads((f / "robot.json").read_text()) for f in folders if (f / "robot.json").is_file()]
    if robot:  # the robot stage ran per shard: its reports, in demo order
        written["robot"] = {"per_shard": robot}
    task = [json.loads((f / "task.json").read_text()) for f in folders if (f / "task.json").is_file()]
    if task:  # likewise the task stage
        written["task"] = {"per_shard": task}
    return res, written


def finish_run(spec: RunSpec, ctx, res: SynthResult, written: dict, staging, rq: SynthRequest, rep: Reporter,
               t_start: float) -> SynthOutputs:
    """The end of a run: metrics, plots, metrics.json; then every output is published together."""
    cfg, seed, method, oa_on, keep_expert = spec.cfg, spec.seed, spec.method, spec.oa_on, spec.keep_expert
    n = res.batch.n  # fewer than spec.n when the robot stage left out demos it could not redraw
    demo, model, plan, scene = ctx
    out = staging.folder.path
    other = None
    if rq.compare_oa and scene is not None:
        other = _synthesize(spec, ctx, "fte" if oa_on else "fte-oa", 0, n,
                            f"synthesizing with obstacle avoidance {'off' if oa_on else 'on'} for comparison", rep)
    h5 = staging.final(written["demos_h5"])  # written into the staging folder, published below

    with rep.stage("computing metrics"):
        # On the samples demos.h5 stores (fte eval of it gives these numbers); the full-rate
        # path's beside them where it was resampled.
        per = batch_metrics(cfg, demo, res, written["rate_hz"], model=model, scene=scene)
        per_full = None if written["rate_hz"] is None else batch_metrics(cfg, demo, res)
        per_other = None if other is None else batch_metrics(cfg, demo, other)
    keys = [f"demo_{i + (1 if keep_expert else 0)}" for i in range(n)]
    extra = {}
    if scene is not None:
        ref = scene_collisions(cfg, model, scene, [demo.pos], [np.asarray(model.bounds)], [None])
        extra["expert_reference"] = {"min_clearance": float(ref["min_clearance"][0]),
                                     "collided": float(ref["collided"][0])}
        extra["obstacle_avoidance"] = oa_on
        extra["collision_rate"] = float(np.mean(per["collided"]))
        extra["rho_th"] = cfg.avoid.rho_th
    if written.get("robot") is not None:
        extra["robot"] = written["robot"]
    if written.get("task") is not None:
        extra["task_check"] = written["task"]
    extra["outputs"] = {"demos_h5": str(h5), "rate_hz": written["rate_hz"], "cameras": list(written["cameras"]),
                        "conventions": task_conventions(cfg).record(), "channel_order": cfg.output.channel_order,
                        **{k: str(staging.final(written[k])) for k in ("dp_zarr", "lerobot") if k in written}}
    if other is not None:
        arm = None
        if cfg.robot is not None:
            with rep.stage("the robot: arm collisions of both runs"):
                arm = _arm_rates(cfg, ctx, res, other)
        extra["compare_oa"] = _compare_oa(oa_on, (per, res), (per_other, other), arm)
        c = extra["compare_oa"]
        msg = f"collision rate: avoidance on {c['oa_on']['collision_rate']:.1%}, off {c['oa_off']['collision_rate']:.1%}"
        if arm is not None:
            msg += (f"; the arm's: on {c['oa_on']['arm_collision_rate']:.1%}, "
                    f"off {c['oa_off']['arm_collision_rate']:.1%}")
        rep.info(msg)
    if per_full is not None:
        extra["metrics_samples"] = f"stored: resampled at render.rate_hz = {written['rate_hz']:g} Hz"
        extra["full_rate"] = {"note": "the same metrics on the synthesized (full-rate) path; robot_* and "
                                      "joint metrics are the robot stage's, on the full-rate path in both",
                              "summary": metrics_report(per_full)["summary"]}
    report = metrics_report(
        per, keys=keys, task=cfg.name, method=method, seed=seed, expert=str(cfg.expert_path),
        num_segments=model.n_segments, synthesis_wall_time_s=res.wall_time_s,
        synthesis_time_per_demo_s=res.wall_time_s / n, total_wall_time_s=None, **extra,
    )
    figs: list[Path] = []
    if rq.plots:
        plot_dir = staging.temp_path("plots")
        with rep.stage("plotting"):
            names = ("avoidance on", "avoidance off") if oa_on else ("avoidance off", "avoidance on")
            figs = make_plots(plot_dir, cfg, demo, model, res, per, scene=scene, other=other,
                              labels=names if scene is not None else ("this run", ""))
            from .plots import plot_contact_sheet

            for cam, rows in written["contact"].items():
                if rows:
                    figs.append(plot_contact_sheet(plot_dir / f"contact_{cam}.png", rows,
                                                   title=f"{cfg.name}: camera {cam!r}, sampled frames"))
        figs = [out / "plots" / f.name for f in figs]
    report["total_wall_time_s"] = time.perf_counter() - t_start
    mj = out / "metrics.json"
    staging.temp_path("metrics.json").write_text(json.dumps(report, indent=1))
    with rep.stage("verifying and publishing the outputs"):
        staging.publish(cfg.name)
    rep.info(f"wrote {h5}, {mj} and {len(figs)} plots")
    for line in conventions_summary(cfg, tuple(spec.formats), bool(written["cameras"])):
        rep.info(line)
    return SynthOutputs(out, h5, mj, tuple(figs), report["summary"])


@dataclass(frozen=True, eq=False)
class RobotStage:
    """What :func:`robot_stage` hands to the writers: the stage's result and the loaded robot."""

    stage: object  # fte.joint_space.JointSpaceResult
    robot: object  # fte.robot.Robot
    render: bool

    @property
    def output_fields(self) -> dict:
        """The :class:`~fte.task.outputs.OutputPlan` fields the robot sets."""
        return {"joint_names": self.stage.joint_names, "demo_attrs": self.stage.demo_attrs,
                "robot": self.robot if self.render else None}


_ROBOT: list = [None, None]  # (config key, Robot) of the last run's robot in this process


def _robot_of(cfg: TaskConfig, load):
    # Loaded once per process and config, as run_context keeps the scene: every shard of a run
    # gets the same Robot (its meshes are read, and its render surface sampled, once).
    key = cfg.model_dump_json()
    if _ROBOT[0] != key:
        _ROBOT[:] = [key, load(cfg)]
    return _ROBOT[1]


def robot_stage(cfg: TaskConfig, demo: Demo, model: SkillModel, plan, res: SynthResult, *, method: str, seed: int,
                scene=None, request: SynthRequest | None = None, reporter=None,
                extra_reject=None) -> tuple[SynthResult, RobotStage | None]:
    """The robot stage of a synth run (between synthesis and writing): nothing without ``robot``.

    Loads the task's robot, solves IK along every demo, checks feasibility and arm collisions and
    redraws what the robot cannot run (:func:`fte.joint_space.joint_space`). Every error (a bad
    URDF, a missing mesh, an unknown frame or joint, a base pose out of reach, ``arm_q`` of the
    wrong width) is raised here, before anything is written.
    """
    if cfg.robot is None:
        return res, None
    from .joint_space import joint_space
    from .task.robot import render_robot, task_robot

    rq = request or SynthRequest()
    rep = reporter or Reporter(True)
    with rep.stage("the robot: IK, feasibility, arm collisions"):
        robot = _robot_of(cfg, task_robot)
        js = joint_space(robot, model, plan, res, demo, method=method, seed=seed, scene=scene,
                         keep_infeasible=rq.keep_infeasible, batch_size=rq.batch_size,
                         planner_obstacles=rq.planner_obstacles, reporter=rep, extra_reject=extra_reject)
    r = js.report
    a, b = r["before_rejection"], r["after_rejection"]
    msg = (f"robot: IK solved {a['ik_success_samples']:.2%} of samples; {a['rejected_share']:.1%} of demos rejected "
           f"at first draw, {r['redraws']['total']} redraws, {r['dropped']['count']} left out")
    if "arm_collision_rate" in a:
        msg += f"; arm collisions {a['arm_collision_rate']:.1%} before, {b['arm_collision_rate']:.1%} after"
    rep.info(msg)
    return js.result, RobotStage(js, robot, render_robot(cfg))


def _arm_rates(cfg: TaskConfig, ctx, res: SynthResult, other: SynthResult) -> tuple[float, float]:
    """Share of demos whose arm collides in this run (as written) and in the comparison run."""
    from .joint_space import arm_collisions_as_drawn
    from .task.robot import task_robot

    demo, model, plan, scene = ctx
    robot = _robot_of(cfg, task_robot)  # the robot stage's, already loaded
    return tuple(float(arm_collisions_as_drawn(robot, model, plan, r, demo, scene).collided.mean())
                 for r in (res, other))


def _compare_oa(oa_on: bool, this: tuple, other: tuple, arm: tuple | None = None) -> dict:
    # The same demos with avoidance on and off: metrics of both runs and the DTW ratio; with a
    # robot, also the share of demos whose arm collides (this run as written, after the robot
    # stage's redraws; the other as drawn).
    runs = {True: this, False: other} if oa_on else {True: other, False: this}
    arm_of = None if arm is None else ({True: arm[0], False: arm[1]} if oa_on else {True: arm[1], False: arm[0]})
    c = {
        ("oa_on" if on else "oa_off"): {
            "collision_rate": float(np.mean(p["collided"])),
            **({} if arm_of is None else {"arm_collision_rate": arm_of[on]}),
            "summary": metrics_report(p)["summary"],
            "synthesis_wall_time_s": r.wall_time_s,
        }
        for on, (p, r) in runs.items()
    }
    c["dtw_pos_ratio_on_over_off"] = c["oa_on"]["summary"]["dtw_pos_m"]["mean"] / max(
        c["oa_off"]["summary"]["dtw_pos_m"]["mean"], 1e-12)
    return c


def batch_metrics(cfg: TaskConfig, demo: Demo, res: SynthResult, rate_hz: float | None = None, *,
                  model: SkillModel | None = None, scene=None) -> dict:
    """Per-demo metrics of a synthesized batch against the expert (what metrics.json reports).

    ``rate_hz``: computed on the demos as stored at that rate
    (:func:`fte.task.outputs.stored_samples`, what ``fte eval`` reads back), the collision metric
    too when ``model`` and ``scene`` are given; None: on the synthesized (full-rate) path.
    """
    b = res.batch
    e0, dposes = _writing_poses(cfg, res)
    pos, quat, bounds = b.pos, b.quat_xyzw, b.bounds
    if rate_hz is not None:
        st = [stored_samples(b.t[i], b.pos[i], b.quat_xyzw[i], b.gripper[i], b.bounds, rate_hz) for i in range(b.n)]
        pos, quat, bounds = [s[1] for s in st], [s[2] for s in st], [s[5] for s in st]
    per = demo_metrics(demo.pos, demo.quat_xyzw, pos, quat, goals_pos=b.goals.pos,
                       goals_quat_xyzw=b.goals.quat_xyzw, bounds=bounds, writing=cfg.writing,
                       expert_plane_pose=e0, demo_plane_poses=dposes)
    if rate_hz is not None and "collided" in b.extras and scene is not None and model is not None:
        poses = [{nm: v[i] for nm, v in res.object_poses.items()} for i in range(b.n)]
        per.update(scene_collisions(cfg, model, scene, pos, bounds, poses))
    elif "collided" in b.extras:
        per["collided"] = b.extras["collided"].astype(bool)
        per["min_clearance"] = b.extras["clearance"]
    if "robot_feasible" in b.extras:  # the robot stage (fte.joint_space)
        per["robot_feasible"] = b.extras["robot_feasible"].astype(bool)
        per["max_joint_speed_ratio"] = b.extras["joint_speed_ratio"]
        if "arm_collided" in b.extras:
            per["arm_collided"] = b.extras["arm_collided"].astype(bool)
            per["arm_min_clearance"] = b.extras["arm_clearance"]
    if "task_success" in b.extras:  # the task stage (fte.outcomes)
        per["task_success"] = b.extras["task_success"].astype(bool)
        per["valid"] = b.extras["task_valid"].astype(bool)
    for k in ("twin_success", "twin_gap_m"):
        if k in b.extras:
            per[k] = b.extras[k].astype(bool) if k == "twin_success" else b.extras[k]
    return per


def scene_collisions(cfg: TaskConfig, model: SkillModel, scene, positions: list[np.ndarray],
                     bounds: list[np.ndarray], object_poses: list[dict | None]) -> dict:
    """``collided`` and ``min_clearance`` of demos read from a file, as synthesis measures them.

    The same obstacle layers and per-segment exclusions as synthesis (:func:`fte.plan.avoid_context`,
    :func:`fte.motion.skill.collision_extras`), with each demo's recorded object poses.

    Parameters
    ----------
    cfg : TaskConfig (with a scene)
    model : SkillModel of the expert (its segments decide the exclusions)
    scene : TaskScene of ``cfg``
    positions : list of (T_i, 3) arrays, m, robot base frame
    bounds : list of (K+1,) int arrays, each demo's segment boundaries (sample indices)
    object_poses : list of dict name -> (4, 4), or None (the config's poses)

    Returns
    -------
    dict with ``collided`` (N,) bool and ``min_clearance`` (N,) ``rho_th - max rho``.
    """
    from .motion.skill import collision_extras
    from .plan import avoid_context

    plan = plan_task(cfg)
    base = {nm: oc.pose.matrix() for nm, oc in cfg.objects.items()}
    col, clr = [], []
    for p, b, op in zip(positions, bounds, object_poses):
        poses = {nm: np.asarray((op or {}).get(nm, m), dtype=np.float64)[None] for nm, m in base.items()}
        ctx = avoid_context(plan, model, scene, poses)
        ex = collision_extras(np.asarray(p, dtype=np.float64)[None], np.asarray(b, dtype=np.int64), ctx)
        col.append(bool(ex["collided"][0]))
        clr.append(float(ex["clearance"][0]))
    return {"collided": np.array(col, dtype=bool), "min_clearance": np.array(clr)}


def make_plots(plot_dir: Path, cfg: TaskConfig, demo: Demo, model: SkillModel, res: SynthResult, per: dict,
               scene=None, other: SynthResult | None = None, labels=("this run", "comparison run")) -> list[Path]:
    """The standard figures of a synth run."""
    from . import plots as P

    b = res.batch
    objects = {nm: oc.pose.pos for nm, oc in cfg.objects.items() if oc.shape != "none" and nm != "table"}
    bounds = model.bounds - model.bounds[0]
    obstacles = None if scene is None else scene.obstacle_points(max_points=15000)
    # Boxes and boards with a size are drawn as outlines (at their configured pose), not only named.
    shapes = {nm: (oc.pose.matrix(), np.asarray(oc.size_m)) for nm, oc in cfg.objects.items()
              if oc.shape in ("box", "plane") and nm != "table" and np.count_nonzero(oc.size_m) >= 2}
    objects = {nm: p for nm, p in objects.items() if nm not in shapes}
    figs = [
        P.plot_overlay_3d(plot_dir / "overlay_3d.png", demo.pos, b.pos, bounds, objects=objects, obstacles=obstacles,
                          shapes=shapes,
                          title=f"{cfg.name}: {b.n} synthesized paths (coloured by segment) and the expert (black)"),
        P.plot_overlay_top(plot_dir / "overlay_top.png", demo.pos, b.pos, bounds, objects=objects, obstacles=obstacles,
                           shapes=shapes, title=f"{cfg.name}: top view"),
    ]
    if "collided" in b.extras:
        runs = [(labels[0], b)] + ([] if other is None else [(labels[1], other.batch)])
        figs.append(P.plot_collisions(plot_dir / "collisions_top.png", demo.pos, runs, obstacles,
                                      title=f"{cfg.name}: synthesized paths, collisions in red (top view)"))
    hist = {"DTW position [mm]": per["dtw_pos_m"] * 1e3, "DTW orientation [deg]": np.degrees(per["dtw_ori_rad"])}
    if "min_clearance" in per:
        hist["min clearance (rho_th - rho)"] = per["min_clearance"]
    if "goal_err_pos_m" in per:
        hist["goal error [mm]"] = per["goal_err_pos_m"] * 1e3
    if "writing_error" in per:
        hist["writing error"] = per["writing_error"]
    figs.append(P.plot_histograms(plot_dir / "dtw_hist.png", hist, title=f"{cfg.name}: per-demo metrics"))
    if cfg.writing is not None:
        from .evaluate import writing_inputs
        from .metrics import writing_plane_basis

        e0, dposes = _writing_poses(cfg, res)
        ex, ex_pen, dl, dp, nrm = writing_inputs(cfg.writing, demo.pos, b.pos, e0, dposes)
        # A horizontal board is drawn in its own x-y axes (the letter's up is +y), else in the
        # metric's plane basis.
        basis = np.eye(3)[:2] if abs(abs(nrm[2]) - 1.0) < 1e-6 else writing_plane_basis(nrm)
        figs.append(P.plot_letters(plot_dir / "letters.png", ex @ basis.T, ex_pen, np.stack(dl) @ basis.T,
                                   np.stack(dp), errors=per.get("writing_error"),
                                   title=f"{cfg.name}: pen-down strokes in the board frame"))
    figs.append(P.plot_segments(plot_dir / "segments.png", demo.t, demo.pos, demo.gripper, model.bounds,
                                labels=[s.label for s in model.segments], title=f"{cfg.name}: expert segments"))
    return figs


def _read_all(path: Path, quiet: bool) -> tuple[list[str], list[Demo], list[dict]]:
    import h5py

    keys = list_demo_keys(path)
    demos = [read_teleop_h5(path, k) for k in keys]
    with h5py.File(path, "r") as f:  # every demo's attributes in one pass over the file
        attrs = [dict(f[f"data/{k}"].attrs) for k in keys]
    return keys, demos, attrs


def _attr_array(v) -> np.ndarray:
    # Native HDF5 array attributes, or JSON strings (as other writers store them).
    if isinstance(v, (str, bytes)):
        v = json.loads(v)
    return np.asarray(v, dtype=np.float64)


def run_eval(
    demos_path: str | Path,
    expert_path: str | Path,
    *,
    expert_key: str | None = None,
    cfg: TaskConfig | str | Path | None = None,
    out: str | Path | None = None,
    n_samples: int = 200,
    band: float | None = None,
    quiet: bool = False,
) -> dict:
    """Metrics of every demo in a teleop HDF5 file against an expert demo (any supported format).

    Goal errors are reported where the file records the intended goals (files written by fte);
    the writing error where a task config with a ``writing`` section is given.
    """
    rep = Reporter(quiet)
    if cfg is not None and not isinstance(cfg, TaskConfig):
        cfg = load_config(cfg)
    # The expert in the task's robot conventions when it records none (a recording from the robot).
    expert = load_demo(expert_path, demo_key=expert_key,
                       conventions=task_conventions(cfg) if cfg is not None else None)
    demos_path = Path(demos_path)
    if not demos_path.is_file():
        raise FteError(f"{demos_path}: no such file")
    with rep.stage(f"reading {demos_path.name}"):
        keys, demos, attrs = _read_all(demos_path, quiet)
    skip = [i for i, a in enumerate(attrs) if a.get("fte_expert") is not None and bool(a.get("fte_expert"))]
    idx = [i for i in range(len(demos)) if i not in skip]
    if not idx:
        raise FteError(f"{demos_path}: no demos to evaluate")
    keys = [keys[i] for i in idx]
    demos = [demos[i] for i in idx]
    attrs = [attrs[i] for i in idx]
    goals_ok = all("fte_goals_pos" in a and "fte_segment_bounds" in a for a in attrs)
    kw = {}
    if goals_ok:
        kw = dict(goals_pos=np.stack([_attr_array(a["fte_goals_pos"]) for a in attrs]),
                  goals_quat_xyzw=np.stack([_attr_array(a["fte_goals_quat_xyzw"]) for a in attrs]),
                  bounds=[_attr_array(a["fte_segment_bounds"]).astype(np.int64) for a in attrs])
    writing = cfg.writing if cfg is not None else None
    e0 = dposes = None
    if writing is not None and writing.object is not None:
        e0 = cfg.objects[writing.object].pose.matrix()
        poses = []
        for a in attrs:
            op = a.get("fte_object_poses")
            op = json.loads(op) if isinstance(op, (str, bytes)) else None
            poses.append(np.asarray(op[writing.object]) if op and writing.object in op else e0)
        dposes = np.stack(poses)
    with rep.stage(f"computing metrics of {len(demos)} demos"):
        per = demo_metrics(expert.pos, expert.quat_xyzw, [d.pos for d in demos], [d.quat_xyzw for d in demos],
                           writing=writing, expert_plane_pose=e0, demo_plane_poses=dposes,
                           n_samples=n_samples, band=band, **kw)
    extra = {}
    if cfg is not None and cfg.scene is not None:
        per.update(_eval_collisions(cfg, expert, demos, attrs, rep))
        extra = {"collision_rate": float(np.mean(per["collided"])), "rho_th": cfg.avoid.rho_th}
    if cfg is not None and cfg.task_check.enabled:
        with rep.stage(f"task success and validity of {len(demos)} demos"):
            tc, ts, tv = _eval_task(cfg, demos_path, keys, demos, attrs)
        per["task_success"], per["valid"] = ts, tv
        extra["task_check"] = tc
    if expert.joints is not None and all(d.joints is not None for d in demos):  # joint space
        from .evaluate import joint_metrics

        per.update(joint_metrics(expert.joints, [d.joints for d in demos], [d.t for d in demos],
                                 expert_names=expert.joint_names, demos_names=demos[0].joint_names,
                                 n_samples=n_samples, band=band) or {})
    report = metrics_report(per, keys=keys, demos=str(demos_path), expert=str(expert_path), n_samples=n_samples,
                            band=band, **extra)
    if out is not None:
        with atomic_path(out) as tmp:
            Path(tmp).write_text(json.dumps(report, indent=1))
    return report


def _demo_bounds(model: SkillModel, d: Demo, a: dict) -> np.ndarray:
    # A file's recorded segment boundaries (files written by fte), else the expert's mapped by time.
    if "fte_segment_bounds" in a:
        return _attr_array(a["fte_segment_bounds"]).astype(np.int64)
    eb = np.asarray(model.bounds, dtype=np.float64)
    return np.round((eb - eb[0]) / max(eb[-1] - eb[0], 1) * (d.n - 1)).astype(np.int64)


def _eval_task(cfg: TaskConfig, path: Path, keys: list[str], demos: list[Demo], attrs: list[dict]):
    """Task success and validity of demos read from a file (:mod:`fte.outcomes`).

    The objects' poses are the file's ``obs/objects`` where it stores them (files written by fte),
    else the task's semantics applied to the demo's path from the recorded (or configured) initial
    poses; grasps (for the fingers check) are always found on the demo's path.
    """
    from scipy.spatial.transform import Rotation

    from .io.teleop_h5 import read_object_poses
    from .outcomes import object_motion_of, outcome_of_motion

    _, model = prepare(cfg)
    plan = plan_task(cfg)
    base = dict(plan.perturb.object_poses)
    outs, stored_n = [], 0
    for key, d, a in zip(keys, demos, attrs):
        op = a.get("fte_object_poses")
        op = json.loads(op) if isinstance(op, (str, bytes)) else {}
        init = {nm: np.asarray(op.get(nm, m), dtype=np.float64)[None] for nm, m in base.items()}
        b = _demo_bounds(model, d, a)
        motion = object_motion_of(plan, model, d.pos[None], d.quat_xyzw[None], d.gripper[None], d.t, b, init)
        stored = read_object_poses(path, key)
        if stored and set(base) <= set(stored):
            stored_n += 1
            poses = dict(motion.poses)
            for nm in base:
                x = stored[nm]
                m = np.tile(np.eye(4), (len(x), 1, 1))
                m[:, :3, :3] = Rotation.from_quat(x[:, 3:]).as_matrix()
                m[:, :3, 3] = x[:, :3]
                poses[nm] = m[None]
            motion = replace(motion, poses=poses)
        outs.append(outcome_of_motion(plan, model, motion, d.pos[None], b))
    ok = np.array([o.success[0] for o in outs], dtype=bool)
    valid = np.array([o.valid[0] for o in outs], dtype=bool)
    preds = {p.label: float(np.mean([o.predicates[p.label][0] for o in outs])) for p in plan.success}
    reasons = {r: float(np.mean([o.reasons[r][0] for o in outs])) for r in outs[0].reasons} if outs else {}
    tc = {"predicates": [p.label for p in plan.success], "task_success": float(ok.mean()), "valid": float(valid.mean()),
          "predicate_shares": preds, "invalid_by_reason": reasons,
          "object_poses": "stored (obs/objects)" if stored_n == len(demos) else
          ("recomputed from the demos' paths" if stored_n == 0 else f"stored for {stored_n} of {len(demos)} demos")}
    return tc, ok, valid


def _eval_collisions(cfg: TaskConfig, expert: Demo, demos: list[Demo], attrs: list[dict], rep) -> dict:
    # The task's scene and expert model decide layers and exclusions; each demo's recorded
    # boundaries and object poses (files written by fte), else the expert's boundaries mapped by
    # time and the config's poses.
    from .task.scene import build_task_scene

    with rep.stage("building the task scene for the collision metric"):
        _, model = prepare(cfg)
        scene = build_task_scene(cfg)
    eb = np.asarray(model.bounds, dtype=np.float64)
    bounds, poses = [], []
    for d, a in zip(demos, attrs):
        if "fte_segment_bounds" in a:
            bounds.append(_attr_array(a["fte_segment_bounds"]).astype(np.int64))
        else:
            bounds.append(np.round((eb - eb[0]) / max(eb[-1] - eb[0], 1) * (d.n - 1)).astype(np.int64))
        op = a.get("fte_object_poses")
        op = json.loads(op) if isinstance(op, (str, bytes)) else None
        poses.append(op)
    with rep.stage(f"collision metric of {len(demos)} demos"):
        return scene_collisions(cfg, model, scene, [d.pos for d in demos], bounds, poses)
