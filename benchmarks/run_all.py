"""Run every benchmark and print one table of ratios (ours vs each named anchor).

Each benchmark runs fte and its anchor in the same process on the same input and prints medians;
this script runs them one after another (each in its own process, so their numba threads and
caches do not interfere) and collects every line that reports a ratio.

Run: ``python benchmarks/run_all.py [--quick]`` (``--quick``: smaller inputs, about 3 minutes).
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

BENCHES = [
    ("DMP rollout vs movement_primitives", "bench_dmp.py", [], ["--goals", "256"]),
    ("density index vs cKDTree", "bench_density.py", [], ["--n", "200000", "--points", "10000", "--runs", "3"]),
    ("DTW vs plain python", "bench_dtw.py", [], []),
    ("obstacle-aware synthesis vs movement_primitives", "bench_avoid.py", [], ["--gaussians", "300000", "--demos", "64"]),
    ("FTE vs the baselines", "bench_baselines.py", [], ["--demos", "64"]),
    ("CPU renderer", "bench_render.py", [], ["--quick"]),
    ("rendered demo, incremental vs full render", "bench_render_demo.py", [], ["--repeats", "1"]),
    ("storage per rendered demo", "bench_storage.py", ["--demos", "1"], ["--demos", "1"]),
]

RATIO = re.compile(r"ratio|fps|x\s*$", re.I)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="smaller inputs")
    a = ap.parse_args()
    table = []
    for title, script, full, quick in BENCHES:
        args = quick if a.quick else full
        t0 = time.perf_counter()
        print(f"== {title} ({script} {' '.join(args)})", flush=True)
        p = subprocess.run([sys.executable, str(HERE / script), *args], capture_output=True, text=True)
        print(p.stdout, end="")
        if p.returncode != 0:
            print(p.stderr[-2000:], file=sys.stderr)
            table.append((title, f"FAILED (exit {p.returncode})"))
            continue
        lines = [ln.strip() for ln in p.stdout.splitlines() if RATIO.search(ln)]
        for ln in lines:
            table.append((title, ln))
        print(f"   ({time.perf_counter() - t0:.0f} s)\n", flush=True)
    print("\n| benchmark | result |\n|---|---|")
    for title, ln in table:
        print(f"| {title} | {ln.replace('|', '/')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
