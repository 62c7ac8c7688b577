"""Check that two checkouts of fte write the same outputs for the same seeds.

Runs ``fte synth`` for every built-in example (and each synthesis method) with fixed seeds, once
with each source tree on ``PYTHONPATH``, then compares demos.h5 (every dataset, every attribute
except wall times and paths) and, for the rendered runs (one unsharded, one in shards), dataset.zarr
array by array and lerobot/ (every parquet row, every JSON file, every decoded video frame).

    python scripts/compare_runs.py --old /path/to/old/src --new src [--work DIR] [--render]

Exits 1 and lists the differences when any array differs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

RUNS = [
    ("write-a", ["--num-demos", "24", "--seed", "3", "--no-render"]),
    ("push-pick-place", ["--num-demos", "24", "--seed", "5", "--no-render"]),
    ("sweep", ["--num-demos", "24", "--seed", "7", "--no-render"]),
    ("push-pick-place", ["--num-demos", "6", "--seed", "1", "--no-render", "--method", "fte"]),
    ("push-pick-place", ["--num-demos", "4", "--seed", "1", "--no-render", "--method", "planner"]),
    ("sweep", ["--num-demos", "3", "--seed", "2", "--no-render", "--method", "trajopt"]),
    ("write-a", ["--num-demos", "8", "--seed", "0", "--no-render", "--include-expert"]),
]
RENDER_RUNS = [("push-pick-place", ["--num-demos", "1", "--seed", "2", "--render", "--renderer", "cpu",
                                    "--format", "dp-zarr"]),
               ("push-pick-place", ["--num-demos", "3", "--seed", "4", "--render", "--renderer", "cpu",
                                    "--format", "dp-zarr", "--format", "lerobot", "--shard-size", "2"])]
# Attributes that legitimately differ between two runs.
VOLATILE = {"wall_time_s", "created", "fte_version", "source", "expert_file"}


def run(src: str, example: str, args: list[str], out: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(src).resolve())}
    cmd = [sys.executable, "-c", "import sys; from fte.cli import main; sys.exit(main())", "synth", "--example",
           example, "--out", str(out), "--no-plots", "--quiet", *args]
    # Newer versions refuse to reuse an output folder; every run gets a fresh one.
    subprocess.run(cmd, env=env, check=True)


def _attrs(obj) -> dict:
    # A string naming the expert file differs only by the run's folder.
    return {k: v for k, v in obj.attrs.items()
            if k not in VOLATILE and not (k == "fte_expert" and isinstance(v, (str, bytes)))}


def compare_h5(a: Path, b: Path) -> list[str]:
    diffs: list[str] = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        items_a, items_b = {}, {}
        fa.visititems(lambda n, o: items_a.__setitem__(n, o) or None)
        fb.visititems(lambda n, o: items_b.__setitem__(n, o) or None)
        for name in sorted(set(items_a) | set(items_b)):
            if name not in items_a or name not in items_b:
                diffs.append(f"{name}: only in {'old' if name in items_a else 'new'}")
                continue
            oa, ob = items_a[name], items_b[name]
            if isinstance(oa, h5py.Dataset):
                va, vb = oa[()], ob[()]
                if np.asarray(va).shape != np.asarray(vb).shape or not np.array_equal(va, vb):
                    diffs.append(f"{name}: arrays differ")
            aa, ab = _attrs(oa), _attrs(ob)
            for k in sorted(set(aa) | set(ab)):
                if k not in aa or k not in ab:
                    diffs.append(f"{name}@{k}: only in {'old' if k in aa else 'new'}")
                elif not np.array_equal(np.asarray(aa[k]), np.asarray(ab[k])):
                    diffs.append(f"{name}@{k}: differs")
    return diffs


def compare_zarr(a: Path, b: Path) -> list[str]:
    import zarr

    za, zb = zarr.open_group(str(a), mode="r"), zarr.open_group(str(b), mode="r")
    diffs = []
    for grp in ("data", "meta"):
        ka, kb = set(za[grp].array_keys()), set(zb[grp].array_keys())
        for k in sorted(ka | kb):
            if k not in ka or k not in kb:
                diffs.append(f"zarr {grp}/{k}: only in {'old' if k in ka else 'new'}")
            elif not np.array_equal(za[grp][k][:], zb[grp][k][:]):
                diffs.append(f"zarr {grp}/{k}: arrays differ")
    return diffs


def _lerobot_items(root: Path) -> dict:
    import av
    import pyarrow.parquet as pq

    out = {}
    for p in sorted(q for q in root.rglob("*") if q.is_file()):
        rel = str(p.relative_to(root))
        if p.suffix == ".parquet":
            out[rel] = pq.read_table(p).to_pylist()
        elif p.suffix == ".json":
            out[rel] = json.loads(p.read_text())
        elif p.suffix == ".mp4":
            with av.open(str(p)) as c:
                out[rel] = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
            out[rel + " (bytes)"] = p.read_bytes()
        else:
            out[rel] = p.read_bytes()
    return out


def compare_lerobot(a: Path, b: Path) -> list[str]:
    if not (a.exists() and b.exists()):
        return [f"lerobot/: only in {'old' if a.exists() else 'new'}"]
    ia, ib = _lerobot_items(a), _lerobot_items(b)
    diffs = [f"lerobot/{k}: only in {'old' if k in ia else 'new'}" for k in sorted(set(ia) ^ set(ib))]
    for k in sorted(set(ia) & set(ib)):
        va, vb = ia[k], ib[k]
        same = np.array_equal(va, vb) if isinstance(va, np.ndarray) else va == vb
        if not same:
            diffs.append(f"lerobot/{k}: differs")
    return diffs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", required=True, help="src folder of the reference checkout")
    ap.add_argument("--new", required=True, help="src folder of the checkout under test")
    ap.add_argument("--work", help="folder for the runs (default: a temporary one)")
    ap.add_argument("--render", action="store_true", help="also compare one rendered run with a zarr")
    a = ap.parse_args()
    work = Path(a.work or tempfile.mkdtemp(prefix="fte-compare-"))
    runs = RUNS + (RENDER_RUNS if a.render else [])
    bad = 0
    for i, (ex, args) in enumerate(runs):
        outs = {}
        for side, src in (("old", a.old), ("new", a.new)):
            outs[side] = work / f"{i}-{ex}-{side}"
            run(src, ex, args, outs[side])
        d = compare_h5(outs["old"] / "demos.h5", outs["new"] / "demos.h5")
        if (outs["old"] / "dataset.zarr").exists():
            d += compare_zarr(outs["old"] / "dataset.zarr", outs["new"] / "dataset.zarr")
        if (outs["old"] / "lerobot").exists() or (outs["new"] / "lerobot").exists():
            d += compare_lerobot(outs["old"] / "lerobot", outs["new"] / "lerobot")
        with h5py.File(outs["new"] / "demos.h5", "r") as f:
            n_arrays = sum(1 for _ in _walk(f))
        status = "identical" if not d else f"{len(d)} differences"
        print(f"{ex} {' '.join(args)}: {n_arrays} datasets compared, {status}")
        for line in d[:20]:
            print("   ", line)
        bad += bool(d)
    return 1 if bad else 0


def _walk(f):
    out = []
    f.visititems(lambda n, o: out.append(n) if isinstance(o, h5py.Dataset) else None)
    return out


if __name__ == "__main__":
    sys.exit(main())
