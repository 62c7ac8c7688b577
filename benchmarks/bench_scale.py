"""Wall time, peak memory and disk use of a rendered push-pick-place run with both datasets.

Runs ``fte synth --example push-pick-place`` (two 240x320 cameras, demos.h5 + dataset.zarr +
lerobot/) as a user would, in a subprocess each, for every configuration and demo count asked
for, and prints wall time, seconds per demo, the extrapolation to 256 demos, peak resident
memory of the command's process (``resource.getrusage(RUSAGE_CHILDREN)``; Ray's worker
processes are not its children, so for ``--workers`` runs it is the driver's) and MB per demo.
The anchor is the unsharded single-process run in the same invocation.

Run: ``python benchmarks/bench_scale.py [--demos 8 16] [--configs single sharded ray2]``
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CONFIGS = {
    "single": [],                                  # one process, unsharded (today's path)
    "sharded": ["--shard-size", "4"],              # one process, shards of 4
    "ray1": ["--shard-size", "4", "--workers", "1"],
    "ray2": ["--shard-size", "4", "--workers", "2"],
}


def _du(p: Path) -> int:
    return sum(f.stat().st_size for f in p.rglob("*") if f.is_file() and ".fte" not in f.name)


def run(cfg: str, n: int, tmp: Path) -> dict:
    out = tmp / f"{cfg}-{n}"
    shutil.rmtree(out, ignore_errors=True)
    cmd = [sys.executable, "-m", "fte.cli", "synth", "--example", "push-pick-place", "--num-demos", str(n),
           "--out", str(out), "--quiet", "--no-plots", *CONFIGS[cfg]]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # ru_maxrss of children is the largest of any child so far: run each config in its own invocation
    # of this script (--configs one) for a clean figure.
    return {"config": cfg, "demos": n, "wall_s": wall, "s_per_demo": wall / n, "est_256_min": wall / n * 256 / 60,
            "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            "peak_rss_mb": after.ru_maxrss / 1024, "mb_per_demo": _du(out) / n / 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=int, nargs="+", default=[16])
    ap.add_argument("--configs", nargs="+", default=["single", "ray2"], choices=list(CONFIGS))
    a = ap.parse_args(argv)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    tmp = Path(tempfile.mkdtemp(prefix="fte-bench-scale-"))
    # Warm the numba cache first so no configuration pays for compiling.
    subprocess.run([sys.executable, "-m", "fte.cli", "synth", "--example", "push-pick-place", "--num-demos", "1",
                    "--out", str(tmp / "warm"), "--quiet", "--no-plots"], check=True)
    rows = [run(c, n, tmp) for n in a.demos for c in a.configs]
    print(f"{'config':8s} {'demos':>5s} {'wall s':>8s} {'s/demo':>7s} {'256 demos (est.)':>17s} {'CPU s':>7s} "
          f"{'peak RSS MB':>11s} {'MB/demo':>8s}")
    for r in rows:
        print(f"{r['config']:8s} {r['demos']:5d} {r['wall_s']:8.1f} {r['s_per_demo']:7.2f} "
              f"{r['est_256_min']:13.1f} min {r['cpu_s']:7.1f} {r['peak_rss_mb']:11.0f} {r['mb_per_demo']:8.1f}")
    base = {r["demos"]: r["wall_s"] for r in rows if r["config"] == a.configs[0]}
    for r in rows:
        if r["config"] != a.configs[0]:
            print(f"{r['config']} vs {a.configs[0]} at {r['demos']} demos: {base[r['demos']] / r['wall_s']:.2f}x")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
