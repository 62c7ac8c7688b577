"""Where the time of a rendered push-pick-place run goes, stage by stage, per added demo.

Runs ``fte synth --example push-pick-place --shard-size 4 --quiet --no-plots`` (two 240x320
cameras, demos.h5 + dataset.zarr + lerobot/; ``--shard-size 0``: unsharded, the command as a
user types it) in a subprocess for each source tree given
(``--src``, default this checkout's ``src``), at two demo counts (default 4 and 12), with the
pipeline's stages wrapped by timers (wall and ``time.process_time``, the CPU seconds of all the
process's threads). Each stage's per-demo figure is the increment ``(stage(12) - stage(4)) / 8``,
so fixed costs (start-up, loading, the report) drop out as in the README's "Large runs" table.
Trees run alternately, ``--repeats`` times; medians are printed side by side with the ratio.

Stages nest (``render`` holds ``render cam0``); a stage that runs in a background thread
overlaps the ones in the foreground, so the stages do not add up to the wall time then; the
``wall`` row is the command's.

    python benchmarks/bench_stages.py [--src OLD/src src] [--demos 4 12] [--repeats 1] [--shard-size 4]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# (stage name, module, attribute path); missing ones (another version of the code) are skipped.
STAGES = [
    ("synthesis", "fte.pipeline", "_synthesize"),
    ("robot stage (IK, collisions)", "fte.pipeline", "robot_stage"),
    ("write_outputs (shard)", "fte.task.outputs", "write_outputs"),
    ("  render", "fte.scene.render.demos", "DemoRenderer.render_episode"),
    ("  h5 add_demo", "fte.io.teleop_h5", "TeleopH5Writer.add_demo"),
    ("  zarr add_episode", "fte.io.zarr_dp", "DPZarrWriter.add_episode"),
    ("  episode store (sink)", "fte.runs.shards", "EpisodeStore.__call__"),
    ("writer finish (shards + merge)", "fte.io.writer", "StagedWriter.finish"),
    ("  handing a demo to the writer thread", "fte.io.background", "BackgroundWriter.submit"),
    ("save result/contact", "fte.runs.shards", "save_result"),
    ("save result/contact", "fte.runs.shards", "save_contact"),
    ("shard checksums (mark_complete)", "fte.runs.shards", "mark_complete"),
    ("shard verify (shard_complete)", "fte.runs.shards", "shard_complete"),
    ("merge", "fte.runs.merge", "merge_shards"),
    ("merge, per shard (background thread)", "fte.runs.merge", "ShardMerge.add"),
    ("waiting for a writer / merge thread", "fte.io.background", "BackgroundWriter.close"),
    ("  h5 copy_demo", "fte.io.teleop_h5", "TeleopH5Writer.copy_demo"),
    ("  zarr append_zarr", "fte.io.zarr_dp", "DPZarrWriter.append_zarr"),
    ("lerobot add_episode", "fte.io.lerobot", "LeRobotWriter.add_episode"),
    ("  video encode", "fte.io.lerobot", "LeRobotWriter._write_video"),
    ("  image stats", "fte.io.lerobot", "_image_stats"),
    ("  parquet rows", "fte.io.lerobot", "LeRobotWriter._write_data"),
    ("metrics", "fte.pipeline", "batch_metrics"),
    ("verify + publish", "fte.runs.folder", "Staging.publish"),
    ("report.html", "fte.report", "write_synth_report"),
]
# Camera renders are timed per camera index (IncrementalRenderer.render(camera, ...)).
CAMERA_STAGE = ("fte.scene.render.incremental", "IncrementalRenderer.render")


def _child(argv: list[str]) -> None:
    """Run the command in this process with the stages wrapped; print one JSON line of totals."""
    import importlib
    import threading

    tot: dict[str, list[float]] = {}
    local = threading.local()

    def wrap(name, fn):
        def timed(*a, **k):
            # a stage re-entered (e.g. a method calling itself through super) is counted once
            depth = getattr(local, name, 0)
            setattr(local, name, depth + 1)
            w0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **k)
            finally:
                setattr(local, name, depth)
                if depth == 0:
                    t = tot.setdefault(name, [0.0, 0.0])
                    t[0] += time.perf_counter() - w0
                    t[1] += time.process_time() - c0
        return timed

    for name, mod, attr in STAGES:
        try:
            m = importlib.import_module(mod)
        except ImportError:
            continue
        owner, _, fn_name = attr.rpartition(".")
        obj = getattr(m, owner, None) if owner else m
        if obj is None or not hasattr(obj, fn_name):
            continue
        setattr(obj, fn_name, wrap(name, getattr(obj, fn_name)))
    m = importlib.import_module(CAMERA_STAGE[0])
    cls = getattr(m, CAMERA_STAGE[1].split(".")[0])
    orig = cls.render

    def per_camera(self, camera, *a, **k):
        return wrap(f"  render cam{camera}", orig)(self, camera, *a, **k)

    cls.render = per_camera
    from fte.cli import main

    w0, c0 = time.perf_counter(), time.process_time()
    rc = main(argv)
    tot["wall"] = [time.perf_counter() - w0, time.process_time() - c0]
    if rc:
        sys.exit(rc)
    print("STAGES " + json.dumps(tot))


def run(src: Path, n: int, out: Path, shard_size: int = 4) -> dict:
    shutil.rmtree(out, ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(src), "OMP_WAIT_POLICY": "PASSIVE"}
    argv = ["synth", "--example", "push-pick-place", "--num-demos", str(n), "--out", str(out), "--quiet",
            "--no-plots"] + (["--shard-size", str(shard_size)] if shard_size else [])
    p = subprocess.run([sys.executable, __file__, "--child", json.dumps(argv)], env=env, check=True,
                       capture_output=True, text=True)
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("STAGES "))
    shutil.rmtree(out, ignore_errors=True)
    return json.loads(line[len("STAGES "):])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", nargs="+", default=[str(Path(__file__).resolve().parents[1] / "src")])
    ap.add_argument("--demos", type=int, nargs=2, default=[4, 12])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--shard-size", type=int, default=4, help="0: an unsharded run")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        _child(json.loads(a.child))
        return 0
    srcs = [Path(s).resolve() for s in a.src]
    tmp = Path(tempfile.mkdtemp(prefix="fte-bench-stages-"))
    for s in srcs:  # warm each tree's numba cache so no run pays for compiling
        run(s, 1, tmp / "warm")
    lo, hi = a.demos
    inc: dict[Path, list[dict]] = {s: [] for s in srcs}
    walls: dict[Path, list[tuple[float, float]]] = {s: [] for s in srcs}
    for _ in range(a.repeats):
        for s in srcs:
            r_lo, r_hi = run(s, lo, tmp / "lo", a.shard_size), run(s, hi, tmp / "hi", a.shard_size)
            names = set(r_lo) | set(r_hi)
            inc[s].append({k: [(r_hi.get(k, [0, 0])[i] - r_lo.get(k, [0, 0])[i]) / (hi - lo) for i in (0, 1)]
                           for k in names})
            walls[s].append((r_lo["wall"][0], r_hi["wall"][0]))
    shutil.rmtree(tmp, ignore_errors=True)
    order = [n for n, _, _ in STAGES]
    cams = sorted({k for s in srcs for d in inc[s] for k in d if k.startswith("  render cam")})
    pos = order.index("  render") + 1
    order = list(dict.fromkeys(order[:pos] + cams + order[pos:] + ["wall"]))
    med = {s: {k: [statistics.median(d.get(k, [0, 0])[i] for d in inc[s]) for i in (0, 1)] for k in order}
           for s in srcs}
    how = f"--shard-size {a.shard_size}" if a.shard_size else "unsharded"
    print(f"per added demo ({lo} -> {hi} demos, {how}), medians of {a.repeats}; wall s / CPU s (all threads)")
    head = "".join(f"{str(s)[-28:]:>30s}" for s in srcs)
    print(f"{'stage':38s}{head}" + ("   ratio (first / last, wall)" if len(srcs) > 1 else ""))
    for k in order:
        if all(med[s][k] == [0, 0] for s in srcs):
            continue
        row = "".join(f"{med[s][k][0]:14.3f} /{med[s][k][1]:7.3f} CPU" for s in srcs)
        ratio = ""
        if len(srcs) > 1 and med[srcs[-1]][k][0] > 1e-3:
            ratio = f"   {med[srcs[0]][k][0] / med[srcs[-1]][k][0]:6.2f}x"
        print(f"{k:38s}{row}{ratio}")
    for s in srcs:
        w = med[s]["wall"][0]
        w_lo = statistics.median(x[0] for x in walls[s])
        w_hi = statistics.median(x[1] for x in walls[s])
        print(f"{s}: {lo} demos {w_lo:.1f} s, {hi} demos {w_hi:.1f} s; {w:.2f} s per added demo -> 256 demos "
              f"about {(w_hi + (256 - hi) * w) / 60:.1f} min ({hi}-demo run + {256 - hi} x the increment)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
