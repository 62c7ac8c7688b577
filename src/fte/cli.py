"""The ``fte`` command: a thin layer over :mod:`fte.pipeline` and the Python API."""

from __future__ import annotations

import argparse
import math
import os
import sys
import warnings
from pathlib import Path

from . import __version__
from .errors import FteError

__all__ = ["main", "build_parser"]

_EPILOG = """examples:
  fte synth --example write-a --out out/write-a        # the main job on a built-in example
  fte example write push-pick-place my_task/           # expert.h5 + task.yaml to edit
  fte synth my_task/task.yaml --out out/mine --num-demos 500 --seed 3
  fte eval out/mine/demos.h5 --expert my_task/expert.h5
  fte bench --example write-a --out out/bench-write-a      # FTE vs the planner and trajopt baselines
  fte policy-eval sweep --policy fte.env.policies:ExpertReplay --episodes 5 --no-render   # closed loop
  fte segment my_task/expert.h5 --plot segments.png
  fte align scan.ply --target table_points.npy --scale --out scan.align.json
  fte align scan.ply --robot my_task/task.yaml --q 0 -1.2 1.9 0 0.9 1.57 --scale   # ICP to the arm's surface
"""


#: The built-in examples (fte.examples; tests/test_cli checks they agree), named here so that
#: ``--help`` imports nothing heavy.
EXAMPLE_NAMES = ("push-pick-place", "sweep", "write-a")
_EXAMPLE_HELP = f"use a built-in example instead of TASK.yaml: {', '.join(EXAMPLE_NAMES)}"
_OVERWRITE_HELP = ("accept an --out folder holding files fte did not write: fte writes beside them and never "
                   "deletes or replaces them (one in the way of an output is refused, named)")


class _Parser(argparse.ArgumentParser):
    """argparse, but a mistake exits 1 (as every fte error does) with this command's usage."""

    def error(self, message: str):  # noqa: D102
        self.print_usage(sys.stderr)
        cmd = self.prog.removeprefix("fte").strip()
        print(f"fte: error: {cmd + ': ' if cmd else ''}{message}", file=sys.stderr)
        sys.exit(1)


def _out_path(value: str) -> Path:
    # Path("") is "."; an empty --out must not mean the current folder.
    if not value.strip():
        raise argparse.ArgumentTypeError("an empty path; give a folder name")
    return Path(value)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="fte",
        description="Follow-The-Expert: synthesize expert-faithful demonstrations from one demo (and a 3DGS scene).",
        epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--version", action="version", version=f"fte {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    ex = sub.add_parser("example", help="list or write the built-in examples")
    exs = ex.add_subparsers(dest="example_command", metavar="ACTION")
    exs.add_parser("list", help="list the built-in examples").add_argument(
        "--quiet", action="store_true", help="no progress output (the list is still printed)")
    w = exs.add_parser("write", help="write an example's expert demo, scene assets and task config into DIR")
    w.add_argument("name", metavar="NAME", help=f"the example: {', '.join(EXAMPLE_NAMES)}")
    w.add_argument("dir", metavar="DIR", type=_out_path, help="folder to write task.yaml, expert.h5 and scene assets into")
    w.add_argument("--overwrite", action="store_true",
                   help="accept a DIR holding files fte did not write (they are kept; fte never replaces them)")
    w.add_argument("--quiet", action="store_true", help="no progress output")
    ex.add_argument("--quiet", action="store_true", help=argparse.SUPPRESS)

    s = sub.add_parser("synth", help="synthesize demonstrations for a task (or a built-in example)")
    s.add_argument("task", nargs="?", type=Path, metavar="TASK.yaml", help="task config file")
    s.add_argument("--example", metavar="NAME", choices=EXAMPLE_NAMES, help=_EXAMPLE_HELP)
    s.add_argument("--out", required=True, type=_out_path, metavar="DIR", help="output directory")
    s.add_argument("--num-demos", type=int, metavar="N", help="number of demos (default: the config's, 256)")
    s.add_argument("--seed", type=int, metavar="S", help="run seed (default: the config's, 0)")
    s.add_argument("--batch-size", type=int, metavar="B", help="rollouts per batch (does not change results)")
    s.add_argument("--include-expert", action="store_true", default=None, help="also write the expert as data/demo_0")
    s.add_argument("--no-plots", action="store_true", help="skip the figures")
    oa = s.add_mutually_exclusive_group()
    oa.add_argument("--avoid", dest="avoid", action="store_true", default=None,
                    help="obstacle avoidance on (default: the config's avoid.enabled; needs a scene)")
    oa.add_argument("--no-avoid", dest="avoid", action="store_false", help="obstacle avoidance off")
    rd = s.add_mutually_exclusive_group()
    rd.add_argument("--render", dest="render", action="store_true", default=None,
                    help="render camera images (default: the config's render.enabled)")
    rd.add_argument("--no-render", dest="render", action="store_false", help="no images")
    s.add_argument("--renderer", choices=["auto", "cpu", "gsplat"], help="image renderer (default: the config's)")
    s.add_argument("--format", dest="formats", action="append", default=[], choices=["dp-zarr", "lerobot"],
                   help="also write this dataset (repeatable); demos.h5 is always written")
    s.add_argument("--method", choices=["fte", "fte-oa", "planner", "mplib", "trajopt"],
                   help="synthesis method (default: fte-oa with a scene and avoid.enabled, else fte); "
                        "planner, mplib and trajopt are the baselines (mplib: joint space, needs the task's robot)")
    s.add_argument("--planner-obstacles", action="store_true", help="the planner plans against the density field")
    s.add_argument("--compare-oa", action="store_true",
                   help="also run with avoidance switched the other way and report both in metrics.json")
    s.add_argument("--keep-failed", action="store_true",
                   help="write demos that fail their task (success predicates) or are physically invalid, flagged "
                        "(fte_task_success/fte_valid false), instead of redrawing them")
    s.add_argument("--keep-infeasible", action="store_true",
                   help="with a robot: write demos it cannot run, flagged (fte_feasible false), instead of redrawing them")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.add_argument("--no-report", action="store_true", help="do not write report.html")
    s.add_argument("--shard-size", type=int, metavar="K",
                   help="run in shards of K demos, each written on its own and merged at the end into the same "
                        "files (resumable; default 8 when --workers, --ray-address or --resume is given)")
    s.add_argument("--workers", type=int, metavar="N",
                   help="run the shards on a local Ray instance with N CPUs (pip install 'follow-the-expert[ray]')")
    s.add_argument("--ray-address", metavar="ADDR",
                   help="run the shards on the Ray cluster at ADDR (HOST:PORT, ray://HOST:PORT or auto; RAY_ADDRESS "
                        "alone never sends a run to Ray); --out must be a path every node can reach")
    s.add_argument("--resume", action="store_true",
                   help="keep the completed, checksum-verified shards of an interrupted run into --out and redo the rest")
    s.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)

    bn = sub.add_parser("bench", help="run FTE and the baselines on the same samples and compare them")
    bn.add_argument("task", nargs="?", type=Path, metavar="TASK.yaml", help="task config file")
    bn.add_argument("--example", metavar="NAME", choices=EXAMPLE_NAMES, help=_EXAMPLE_HELP)
    bn.add_argument("--out", required=True, type=_out_path, metavar="DIR", help="output directory")
    bn.add_argument("--num-demos", type=int, metavar="N", help="demos per method (default: the config's, 256)")
    bn.add_argument("--seed", type=int, metavar="S", help="run seed (default: the config's, 0)")
    bn.add_argument("--methods", nargs="+", choices=["fte", "fte-oa", "planner", "mplib", "trajopt"],
                    default=["fte", "fte-oa", "trajopt", "planner", "mplib"],
                    help="methods to run (mplib: when the task has a robot)")
    bn.add_argument("--planner-obstacles", action="store_true", help="the planner plans against the density field")
    bn.add_argument("--no-plots", action="store_true", help="skip the figures")
    bn.add_argument("--quiet", action="store_true", help="no progress output")
    bn.add_argument("--no-report", action="store_true", help="do not write report.html")
    bn.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)

    e = sub.add_parser("eval", help="metrics of any teleop-HDF5 demo file against the expert")
    e.add_argument("demos", type=Path, metavar="DEMOS.h5", help="demos to measure (teleop HDF5, e.g. a demos.h5)")
    e.add_argument("--expert", required=True, type=Path, metavar="EXPERT", help="expert demo (h5/npz/csv)")
    e.add_argument("--demo-key", metavar="KEY", help="which demo of the expert file")
    e.add_argument("--task", type=Path, metavar="TASK.yaml",
                   help="task config (the writing plane; with a scene also collided and min_clearance)")
    e.add_argument("--out", type=Path, metavar="FILE", help="write the metrics JSON here (default: print a summary)")
    e.add_argument("--n-samples", type=int, default=200, metavar="N",
                   help="time-normalised samples for DTW (default 200)")
    e.add_argument("--band", type=float, default=None, metavar="F", help="Sakoe-Chiba band as a fraction of the length")
    e.add_argument("--quiet", action="store_true", help="no progress output")

    al = sub.add_parser("align", help="align a 3DGS scene to the task frame (ICP, optionally with scale)")
    al.add_argument("scene", type=Path, metavar="SCENE", help="the splat (.ply, .splat, .spz)")
    tg = al.add_mutually_exclusive_group(required=True)
    tg.add_argument("--target", type=Path, metavar="POINTS",
                    help="points in the task frame (.ply, .npy, .xyz/.txt/.csv), e.g. sampled on the table and base")
    tg.add_argument("--robot", type=Path, metavar="TASK.yaml",
                    help="the task's robot (its robot: section) at its base pose: ICP to its surface in --q")
    tg.add_argument("--urdf", type=Path, metavar="URDF",
                    help="a URDF at the origin (every movable joint an arm joint): ICP to its surface in --q")
    al.add_argument("--q", type=float, nargs="+", metavar="Q",
                    help="arm joint values (rad) of the robot's configuration in the scan (default: its rest pose)")
    al.add_argument("--init", type=Path, metavar="T.json", help="initial scene-to-robot transform")
    al.add_argument("--scale", action="store_true", help="also estimate a scale (captures are not metric)")
    al.add_argument("--out", type=Path, metavar="T.json", help="where to write the transform (default: SCENE.align.json)")
    al.add_argument("--opacity-min", type=float, default=0.5, metavar="A",
                    help="use Gaussian centres at least this opaque (default 0.5)")
    al.add_argument("--max-correspondence-m", type=float, default=None, metavar="M",
                    help="ignore pairs farther apart than M metres")
    al.add_argument("--quiet", action="store_true", help="print only errors (no summary, no warnings)")

    pe = sub.add_parser("policy-eval", help="a policy's closed-loop success on a task's held-out instances "
                                            "(the task as a gymnasium environment)")
    pe.add_argument("task", metavar="TASK", help=f"task config (task.yaml) or a built-in example: {', '.join(EXAMPLE_NAMES)}")
    pe.add_argument("--policy", required=True, metavar="SPEC",
                    help="module:callable (a function from an observation history to an action chunk, or a class "
                         "built as cls(env, **args); module may be a .py path), e.g. fte.env.policies:ExpertReplay; "
                         "or a Diffusion Policy workspace .ckpt or a LeRobot pretrained-policy folder (config.json), "
                         "loaded with their own code (usually with --policy-python)")
    pe.add_argument("--episodes", type=int, default=50, metavar="N", help="episodes, one instance each (default 50)")
    pe.add_argument("--seed", type=int, default=0, metavar="S", help="first instance index (default 0): instances "
                    "S .. S+N-1 of the held-out stream")
    pe.add_argument("--out", type=_out_path, metavar="DIR", help="output folder (default: policy-eval-<task name>)")
    pe.add_argument("--render", action=argparse.BooleanOptionalAction, default=None,
                    help="camera images in the observations (default: the task's render.enabled)")
    pe.add_argument("--videos", action=argparse.BooleanOptionalAction, default=None,
                    help="a video per episode (default: when rendering)")
    pe.add_argument("--n-obs-steps", type=int, metavar="K", help="observation history (default: the policy's "
                    "n_obs_steps attribute, else 2)")
    pe.add_argument("--n-action-steps", type=int, metavar="K", help="actions executed per policy call (default: the "
                    "policy's n_action_steps attribute, else 8)")
    pe.add_argument("--policy-python", type=Path, metavar="PYTHON",
                    help="load and run the policy in this interpreter (a venv with torch, lerobot or the Diffusion "
                         "Policy code), as a worker process; SPEC is then resolved there")
    pe.add_argument("--policy-arg", action="append", default=[], metavar="KEY=VALUE",
                    help="keyword argument of a policy class or checkpoint loader (repeatable; values read as JSON "
                         "where they parse), e.g. dp_code=/path/to/diffusion_policy num_inference_steps=16 device=cuda")
    pe.add_argument("--instance-seed", type=int, metavar="S",
                    help="seed of the instance stream (default: synth.seed + 1000003, disjoint from the datasets')")
    pe.add_argument("--max-steps", type=int, metavar="K", help="episode length in control steps (default: 1.5 x the "
                    "instance's synthesized demo)")
    pe.add_argument("--quiet", action="store_true", help="no progress output")
    pe.add_argument("--overwrite", action="store_true", help=_OVERWRITE_HELP)

    g = sub.add_parser("segment", help="print and draw the segments of a demo")
    g.add_argument("demo", type=Path, metavar="DEMO", help="the demo file (teleop/robomimic HDF5, NPZ or CSV)")
    g.add_argument("--demo-key", metavar="KEY", help="which demo of an HDF5 file (default: --task's demo_key, else the first)")
    g.add_argument("--task", type=Path, metavar="TASK.yaml",
                   help="use this config's demo_key, segmentation settings and labels")
    g.add_argument("--no-marks", action="store_true", help="ignore operator marks (split at gripper events)")
    g.add_argument("--pause-min-s", type=float, metavar="S", help="also split at pauses longer than S seconds")
    g.add_argument("--plot", type=Path, metavar="PNG", help="also draw the segments into this PNG")
    g.add_argument("--quiet", action="store_true", help="print only errors (no table)")
    p.fte_commands = dict(sub.choices)  # for the usage of a mistake after the command name
    return p


def _cmd_example(a) -> int:
    from .examples import list_examples, write_example

    if a.example_command == "list":
        for ex in list_examples():
            print(f"{ex.name:18s} {ex.description}")
        return 0
    if a.example_command == "write":
        from .examples import get_example
        from .runs.folder import OutputFolder, Staging

        ex = get_example(a.name)  # an unknown name is refused before the folder is made
        names = ["task.yaml", "expert.h5"] + (["scene.ply", "scene_labels.npy"] if ex.config().get("scene") else [])
        with OutputFolder(a.dir, overwrite=a.overwrite, command="example") as folder:
            folder.check(names)
            st = Staging(folder)
            try:
                write_example(a.name, st.dir)
                st.publish()
            except BaseException:
                st.abort()
                raise
        if not a.quiet:
            print(f"wrote {a.dir}/ ({', '.join(names)})")
        return 0
    raise FteError("fte example: choose 'list' or 'write NAME DIR'")


def _validate_synth(a):
    """Every argument, the config, the expert and the scene header of ``fte synth``, before any work or file."""
    from .pipeline import SynthRequest
    from .task.preflight import check_synth

    if (a.task is None) == (a.example is None):
        raise FteError("fte synth: give either TASK.yaml or --example NAME")
    request = SynthRequest(num_demos=a.num_demos, seed=a.seed, batch_size=a.batch_size,
                           include_expert=a.include_expert, quiet=a.quiet, plots=not a.no_plots, avoid=a.avoid,
                           compare_oa=a.compare_oa, render=a.render, formats=tuple(a.formats),
                           renderer=a.renderer, method=a.method, planner_obstacles=a.planner_obstacles,
                           shard_size=a.shard_size, workers=a.workers, resume=a.resume, ray_address=a.ray_address,
                           overwrite=a.overwrite, keep_infeasible=a.keep_infeasible,
                           keep_failed=a.keep_failed)
    cfg, expert = _task_of(a)
    check_synth(cfg, cfg.synth.num_demos if a.num_demos is None else a.num_demos, a.out, expert=expert,
                request=request)
    return request, cfg


def _task_of(a):
    # The config (and, for an example, the expert in memory) without writing anything.
    if a.example:
        from .examples import example_task

        return example_task(a.example, a.out / "example")
    from .config import load_config

    return load_config(a.task), None


def _cmd_synth(a) -> int:
    import shutil

    from .pipeline import run_synth
    from .runs.folder import OutputFolder, is_no_space, no_space_error, synth_output_names, write_example_checked

    request, cfg = _validate_synth(a)  # every option is checked before anything is written
    # The folder is locked and checked before the example is written into it (run_synth re-enters
    # the lock); report.html is written from the staged outputs and published with them.
    with OutputFolder(a.out, overwrite=a.overwrite) as folder:
        if not a.no_report:
            from .report import write_synth_report

            folder.add_hook(["report.html"], write_synth_report)
        task = a.task
        new_example = a.example and not os.path.lexists(a.out / "example")
        try:
            if a.example and not new_example:
                task = write_example_checked(a.example, folder)  # reused, or refused when edited
            folder.check(synth_output_names(tuple(dict.fromkeys([*cfg.output.formats, *a.formats])), not a.no_plots))
            if new_example:
                task = write_example_checked(a.example, folder)
            res = run_synth(task, a.out, request)
        except BaseException as e:
            if new_example:  # a failed run leaves nothing of its own behind
                shutil.rmtree(a.out / "example", ignore_errors=True)
            if is_no_space(e):
                raise no_space_error(a.out) from None
            raise
    if not a.quiet:
        if not a.no_report:
            print(f"wrote {a.out / 'report.html'}")
        _print_summary(res.summary)
    return 0


def _cmd_bench(a) -> int:
    import shutil

    from .bench import bench_table, run_bench
    from .runs.folder import OutputFolder, Staging, is_no_space, no_space_error, write_example_checked

    _validate_bench(a)
    names = ["bench.json", "bench.md", *a.methods, *([] if a.no_plots else ["plots"]),
             *([] if a.no_report else ["report.html"])]
    with OutputFolder(a.out, overwrite=a.overwrite, command="bench") as folder:
        task = a.task
        new_example = a.example and not os.path.lexists(a.out / "example")
        st = None
        try:
            if a.example and not new_example:
                task = write_example_checked(a.example, folder)  # reused, or refused when edited
            folder.check(names)
            if new_example:
                task = write_example_checked(a.example, folder)
            st = Staging(folder)
            results = run_bench(task, st.dir, num_demos=a.num_demos, seed=a.seed, methods=tuple(a.methods),
                                planner_obstacles=a.planner_obstacles, quiet=a.quiet, plots=not a.no_plots,
                                record_dir=a.out)
            if not a.no_report:
                from .report import write_bench_report

                write_bench_report(st.dir)
            st.publish(results["task"])
        except BaseException as e:
            if st is not None:
                st.abort()
            if new_example:
                shutil.rmtree(a.out / "example", ignore_errors=True)
            if is_no_space(e):
                raise no_space_error(a.out) from None
            raise
    if not a.no_report and not a.quiet:
        print(f"wrote {a.out / 'report.html'}")
    if not a.quiet:
        print(bench_table(results))
        print(f"wrote {a.out / 'bench.json'}, {a.out / 'bench.md'}")
    return 0


def _validate_bench(a) -> None:
    """The arguments, config and expert of ``fte bench``, before any work or file."""
    from .pipeline import SynthRequest
    from .task.preflight import check_synth

    if (a.task is None) == (a.example is None):
        raise FteError("fte bench: give either TASK.yaml or --example NAME")
    SynthRequest(num_demos=a.num_demos, seed=a.seed)  # the same ranges as synth
    cfg, expert = _task_of(a)
    check_synth(cfg, cfg.synth.num_demos if a.num_demos is None else a.num_demos, a.out, expert=expert,
                bench_methods=tuple(a.methods))


def _print_summary(summary: dict) -> None:
    for k, v in summary.items():
        print(f"  {k:18s} mean {v['mean']:.6g}  std {v['std']:.6g}  max {v['max']:.6g}")


def _cmd_eval(a) -> int:
    from .pipeline import run_eval

    import json

    from .runs.folder import write_file

    if a.out is not None:
        _check_target(a.out)
    rep = run_eval(a.demos, a.expert, expert_key=a.demo_key, cfg=a.task, out=None, n_samples=a.n_samples,
                   band=a.band, quiet=a.quiet)
    if a.out is not None:
        write_file(a.out, lambda p: p.write_text(json.dumps(rep, indent=1)))
    print(f"{rep['num_demos']} demos in {a.demos}")  # the result (--quiet silences progress only)
    _print_summary(rep["summary"])
    if a.out:
        print(f"wrote {a.out}")
    return 0


def _check_target(path: Path) -> None:
    """A single output file (eval --out, segment --plot, align --out) is checked before any work:
    its name must be absent or fte's own, its folder writable."""
    from .runs.folder import OutputFolder
    from .task.preflight import check_out_dir

    if path.is_dir():
        raise FteError(f"{path}: is a folder; give a file name")
    check_out_dir(path.parent, "folder of the output file")
    if path.parent.is_dir():
        with OutputFolder(path.parent, command="file", exclusive=False) as folder:
            folder.check([path.name])


def _cmd_align(a) -> int:
    from .io.splat import read_scene
    from .runs.folder import write_file
    from .scene.align import align_scene, load_transform, save_transform

    out = a.out or a.scene.with_name(a.scene.name + ".align.json")
    _check_target(out)
    scene = read_scene(a.scene)
    init = load_transform(a.init) if a.init else None
    target = a.target
    if a.q is not None and not all(math.isfinite(v) for v in a.q):
        raise FteError(f"--q {' '.join(map(str, a.q))}: joint values must be finite numbers (rad)")
    if a.robot is not None or a.urdf is not None:
        from .task.robot import robot_target

        target = robot_target(task=a.robot, urdf=a.urdf, q=a.q)
    elif a.q is not None:
        raise FteError("fte align: --q needs --robot or --urdf")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = align_scene(scene, target, opacity_min=a.opacity_min, init=init, with_scale=a.scale,
                          max_correspondence_m=a.max_correspondence_m)
    frame = ("task frame" if a.robot is not None else "URDF root frame" if a.urdf is not None
             else "frame of the target points")
    write_file(out, lambda p: save_transform(p, res, frame=frame))
    if not a.quiet:
        print(res.summary())
        print(f"wrote {out}")
        for w in caught:
            print(f"fte: warning: {w.message}", file=sys.stderr)
    return 0


def _cmd_segment(a) -> int:
    from dataclasses import replace

    from .config import load_config
    from .io.loaders import load_demo
    from .motion.segment import SegmentOptions, segment

    if a.plot is not None:
        _check_target(a.plot)
    labels: list[str] = []
    opts = SegmentOptions()
    demo_key = a.demo_key
    conventions = None
    if a.task:
        from .task.robot import task_conventions

        cfg = load_config(a.task)
        opts = cfg.segmentation
        labels = [s.label for s in cfg.segments]
        # The task's demo, as fte synth loads it (--demo-key still picks another), in its robot's conventions.
        demo_key = cfg.demo_key if demo_key is None else demo_key
        conventions = task_conventions(cfg)
    demo = load_demo(a.demo, demo_key=demo_key, conventions=conventions)
    if a.no_marks:
        opts = replace(opts, use_marks=False)
    if a.pause_min_s is not None:
        opts = replace(opts, pause_min_s=a.pause_min_s)
    segs = segment(demo, opts)
    say = _mute if a.quiet else print
    say(f"{demo.source}: {demo.n} samples, {demo.duration:.2f} s, {len(segs)} segments")
    say(f"{'#':>3} {'samples':>11} {'start s':>8} {'dur s':>6} {'gripper':>7} {'split at':>8}  label")
    for s in segs:
        t0, t1 = demo.t[s.start] - demo.t[0], demo.t[s.stop] - demo.t[0]
        lab = labels[s.index] if s.index < len(labels) else ""
        say(f"{s.index:>3} {s.start:>5}-{s.stop:<5} {t0:>8.2f} {t1 - t0:>6.2f} {s.gripper:>7.3g} {s.reason:>8}  {lab}")
    if a.plot:
        import numpy as np

        from .plots import plot_segments

        bounds = np.array([segs[0].start] + [s.stop for s in segs])
        from .runs.folder import write_file

        write_file(a.plot, lambda p: plot_segments(p, demo.t, demo.pos, demo.gripper, bounds, labels=labels,
                                                   title=str(a.demo)))
        say(f"wrote {a.plot}")
    return 0


def _cmd_policy_eval(a) -> int:
    kwargs = {}
    for item in a.policy_arg:
        k, sep, v = item.partition("=")
        if not sep or not k:
            raise FteError(f"--policy-arg {item!r}: expected KEY=VALUE")
        kwargs[k] = v
    for name in ("episodes", "n_obs_steps", "n_action_steps", "max_steps"):
        v = getattr(a, name)
        if v is not None and v < 1:
            raise FteError(f"--{name.replace('_', '-')} must be >= 1, got {v}")
    if a.seed < 0:
        raise FteError(f"--seed must be >= 0, got {a.seed}")
    from .env.evaluate import run_policy_eval
    from .env.instances import load_task

    cfg = load_task(a.task)
    out = a.out if a.out is not None else Path(f"policy-eval-{cfg.name}")
    res = run_policy_eval(cfg, a.policy, out, episodes=a.episodes, seed=a.seed, render=a.render, videos=a.videos,
                          n_obs_steps=a.n_obs_steps, n_action_steps=a.n_action_steps, policy_kwargs=kwargs,
                          instance_seed=a.instance_seed, max_steps=a.max_steps, overwrite=a.overwrite, quiet=a.quiet,
                          policy_python=a.policy_python)
    if not a.quiet:
        s = res["summary"]
        lo, hi = s["success_ci95"]
        print(f"{cfg.name}: {a.policy}: success {s['successes']}/{s['episodes']} ({s['success_rate']:.1%}, Wilson 95 % "
              f"{lo:.1%}-{hi:.1%}); {out / 'results.json'}, {out / 'report.html'}")
    return 0


def _mute(*_a, **_k) -> None:
    pass


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``fte`` command; returns the exit status."""
    # libgomp's default wait policy (spin, then sleep) costs ~8 ms per parallel numba launch on
    # small shared machines (40 us with PASSIVE); the command owns its process, so it sets it.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    parser = build_parser()
    a, extra = parser.parse_known_args(argv)
    if extra:
        _unknown_arguments(parser, a, extra)
    if a.command is None:
        parser.print_help()
        return 1
    if getattr(a, "quiet", False):
        warnings.simplefilter("ignore")
    try:
        return {"example": _cmd_example, "synth": _cmd_synth, "eval": _cmd_eval, "segment": _cmd_segment,
                "align": _cmd_align, "bench": _cmd_bench, "policy-eval": _cmd_policy_eval}[a.command](a)
    except FteError as e:
        print(f"fte: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"fte: interrupted{_resume_hint(a)}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader of our output went away (`fte segment X | head -1`): stop quietly, and keep
        # Python from complaining again when it flushes stdout at exit.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


def _resume_hint(a) -> str:
    """After an interrupted sharded run: how to continue it."""
    from .runs.folder import SHARDS_DIR

    out = getattr(a, "out", None)
    if a.command != "synth" or out is None:
        return ""
    try:
        done = len(list((Path(out) / SHARDS_DIR).glob("shard-*/shard.json")))
    except OSError:
        return ""
    if not done:
        return ""
    return (f"; {done} completed shard{'s' if done > 1 else ''} kept in {Path(out) / SHARDS_DIR}: rerun the same "
            "command with --resume to continue")


def _unknown_arguments(parser, a, extra: list[str]) -> None:
    """Report unknown arguments with the usage of the command they were given to, and a close match."""
    import difflib

    sub = parser.fte_commands.get(a.command, parser) if a.command else parser
    if a.command == "example" and getattr(a, "example_command", None):
        sub = sub._subparsers._group_actions[0].choices.get(a.example_command, sub)
    options = [o for act in sub._actions for o in act.option_strings]
    hints = []
    for x in extra:
        close = difflib.get_close_matches(x.split("=")[0], options, n=1, cutoff=0.6) if x.startswith("-") else []
        if close:
            hints.append(f"{x}: did you mean {close[0]}?")
    sub.error(f"unrecognized arguments: {' '.join(extra)}" + (f" ({'; '.join(hints)})" if hints else ""))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
