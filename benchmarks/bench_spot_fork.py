"""fte's push-pick-place output through the paper authors' own Diffusion Policy fork, unmodified.

    python benchmarks/bench_spot_fork.py FORK_DIR [--python VENV_PYTHON] [--out DIR] [--demos N]

``FORK_DIR`` is a checkout of https://github.com/MnAkash/diffusion_policy (the paper's fork; it is
run from there, never copied; measured at commit 5de411440519fd96dc52d4ce21a2c164a7336458). From a
bare mirror whose ``git archive`` stops on an absent large blob (a texture of their kitchen env),
write the files one by one: ``git -C MIRROR ls-tree -r HEAD`` and ``git cat-file blob`` each. Their code runs in its own virtual environment (``--python``,
default ``/tmp/dp-venv/bin/python``), made once with (versions as measured on this machine;
Python 3.11, CPU; see ``requirements-spot-fork.txt``)::

    python -m venv /tmp/dp-venv
    /tmp/dp-venv/bin/pip install torch==2.14.1 torchvision==0.29.1
    /tmp/dp-venv/bin/pip install -r benchmarks/requirements-spot-fork.txt

(torchvision is needed by their obs encoder and robomimic; PyPI's torchvision does not import
beside the local torch 2.13.0 CPU file, so the 2.14.1 / 0.29.1 pair on this machine's disk is used.)

What runs, in order:

1. fte (this environment) writes the built-in push-pick-place example twice with the same seed:
   ``fte synth --example push-pick-place`` as shipped (``OUT/default``), and the same task written
   by ``fte example write`` with ``output.h5_images: true`` (``OUT/h5img``, demos.h5 with images).
2. In the fork's venv (``spot_fork_worker.py``): their ``push_pick_place_task.yaml`` loaded with
   OmegaConf (``eval`` resolver registered as their ``train.py`` does) with only the zarr path, the
   device (cpu), the dataloader's batch size and workers overridden; ``SpotZarrImageDataset``
   instantiated by hydra on ``OUT/default/dataset.zarr``, ``get_normalizer()``, a batch; then
   their workspace class (policy, EMA, AdamW from the yaml) and one training step
   (``compute_loss``, ``backward``, ``optimizer.step``, LR scheduler and EMA steps; two steps, as
   the first runs at lr 0, the start of the yaml's warmup), then ``predict_action`` (with 10 DDPM
   steps instead of the yaml's 100, for time). If the yaml's camera ``images_2`` is missing from the zarr (fte's rig
   before the ``cams`` work lands), that is reported as the expected failure and the steps are
   repeated with ``images_2`` replaced by ``images_1`` in ``rgb_keys`` and ``shape_meta``.
3. Their ``h5_to_zarr.py`` run unmodified on ``OUT/h5img/demos.h5`` (``python h5_to_zarr.py
   demos.h5 -o their.zarr``). If it stops on a missing camera of its ``RGB_KEYS``, that is
   reported and it is run again with ``RGB_KEYS`` set to the cameras demos.h5 has (their
   module's own setting, as its docstring says to change it; the module imported, ``main`` called).
4. Their zarr compared array by array with fte's ``OUT/h5img/dataset.zarr`` (and fte's two zarrs
   with each other): shapes, dtypes, max abs differences.

Prints a summary and writes ``OUT/summary.json``. Exit 0 when everything that is expected to run
ran and the arrays agree (float32 rounding for the rot6d their converter recomputes).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
WORKER = HERE / "spot_fork_worker.py"
#: Tolerance of the float comparisons: their h5_to_zarr recomputes rot6d from eef_quat in float32.
FLOAT_TOL = 1e-6
#: DDPM steps of the predict_action check (the yaml's 100 take about 6 min on the 2-core machine).
INFER_STEPS = 10


def sh(cmd: list[str], cwd: Path | None = None, log: Path | None = None) -> subprocess.CompletedProcess:
    print("  $ " + " ".join(str(c) for c in cmd), flush=True)
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True)
    if log is not None:
        log.write_text(p.stdout + "\n--- stderr ---\n" + p.stderr)
    return p


def fte_cli(args: list[str], log: Path) -> None:
    """Run ``fte`` with this interpreter (and its PYTHONPATH: the tree under test)."""
    p = sh([sys.executable, "-c", "import sys; from fte.cli import main; sys.exit(main(sys.argv[1:]))", *args],
           log=log)
    if p.returncode != 0:
        raise SystemExit(f"fte {' '.join(args)} failed (rc {p.returncode}), see {log}")


def synthesize(out: Path, demos: int, seed: int) -> None:
    """OUT/default (the example as shipped) and OUT/h5img (the same with output.h5_images: true)."""
    import yaml

    common = ["--num-demos", str(demos), "--seed", str(seed), "--no-plots", "--no-report", "--quiet"]
    if not (out / "default" / "dataset.zarr").exists():
        t0 = time.perf_counter()
        fte_cli(["synth", "--example", "push-pick-place", "--out", str(out / "default"), *common],
                out / "fte_default.log")
        print(f"  default run: {time.perf_counter() - t0:.0f} s")
    if not (out / "h5img" / "demos.h5").exists():
        task = out / "task"
        if not (task / "task.yaml").exists():
            fte_cli(["example", "write", "push-pick-place", str(task)], out / "fte_example.log")
        cfg = yaml.safe_load((task / "task.yaml").read_text())
        cfg.setdefault("output", {})["h5_images"] = True
        (task / "task_h5_images.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
        t0 = time.perf_counter()
        fte_cli(["synth", str(task / "task_h5_images.yaml"), "--out", str(out / "h5img"), *common],
                out / "fte_h5img.log")
        print(f"  h5_images run: {time.perf_counter() - t0:.0f} s")


def worker(py: str, fork: Path, step: str, zarr_path: Path, out: Path, tag: str, extra: list[str]) -> dict:
    cmd = [py, WORKER, step, "--fork", fork, "--zarr", zarr_path, "--device", "cpu", "--batch-size", "2",
           "--num-workers", "0", "--infer-steps", str(INFER_STEPS), "--outdir", out / f"ws_{tag}", *extra]
    t0 = time.perf_counter()
    p = sh(cmd, log=out / f"worker_{tag}.log")
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        return {"ok": False, "error": f"worker printed no result (rc {p.returncode}): {p.stderr[-2000:]}"}
    res = json.loads(lines[-1])
    res["wall_s"] = round(time.perf_counter() - t0, 1)
    return res


def run_h5_to_zarr(py: str, fork: Path, h5: Path, dst: Path, out: Path) -> dict:
    """Their converter as shipped; on a missing camera, again with RGB_KEYS = the cameras demos.h5 has."""
    res: dict = {}
    p = sh([py, fork / "h5_to_zarr.py", h5, "-o", dst], cwd=out, log=out / "h5_to_zarr.log")
    res["unmodified_rc"] = p.returncode
    res["unmodified_tail"] = (p.stdout + p.stderr).strip().splitlines()[-3:]
    if p.returncode == 0:
        res["ran"] = "unmodified"
        return res
    import h5py

    with h5py.File(h5, "r") as f:
        first = sorted(f["data"], key=lambda k: int(k.split("_")[-1]))[0]
        cams = sorted(k for k in f[f"data/{first}/obs"] if k.startswith("images_"))
    res["cameras_in_h5"] = cams
    if not cams:  # demos.h5 without images (output.h5_images false): nothing to fall back to
        res["ran"] = "failed"
        return res
    code = ("import importlib.util, sys\n"
            "spec = importlib.util.spec_from_file_location('h5_to_zarr', sys.argv[1])\n"
            "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
            "m.RGB_KEYS = sys.argv[4].split(',')\n"
            "m.main(sys.argv[2], sys.argv[3])\n")
    p = sh([py, "-c", code, fork / "h5_to_zarr.py", h5, dst, ",".join(cams)], cwd=out,
           log=out / "h5_to_zarr_fallback.log")
    res["fallback_rc"] = p.returncode
    res["fallback_tail"] = (p.stdout + p.stderr).strip().splitlines()[-3:]
    res["ran"] = f"RGB_KEYS={cams}" if p.returncode == 0 else "failed"
    return res


def compare_zarrs(a_path: Path, b_path: Path) -> dict:
    """Every array of ``a`` against the same path in ``b``: shape, dtype, max |a - b|."""
    import zarr

    a, b = zarr.open_group(str(a_path), mode="r"), zarr.open_group(str(b_path), mode="r")
    rows = {}
    for grp in ("data", "meta"):
        for name in sorted(a[grp].array_keys()):
            key = f"{grp}/{name}"
            x = a[grp][name][...]
            if name not in b[grp]:
                rows[key] = {"status": "missing in second"}
                continue
            y = b[grp][name][...]
            row = {"shape": [list(x.shape), list(y.shape)], "dtype": [str(x.dtype), str(y.dtype)]}
            if x.shape != y.shape:
                row["status"] = "shape differs"
            else:
                d = np.abs(x.astype(np.float64) - y.astype(np.float64))
                row["max_abs_diff"] = float(d.max()) if d.size else 0.0
                row["n_differ"] = int((d > 0).sum())
                if name == "lowdim_ee_states" and x.shape[-1] == 10:
                    row["max_abs_diff_pos_rot6d_gripper"] = [float(d[:, :3].max()), float(d[:, 3:9].max()),
                                                             float(d[:, 9].max())]
                tol = FLOAT_TOL if x.dtype.kind == "f" else 0.0
                row["status"] = "equal" if row["max_abs_diff"] <= tol and x.dtype == y.dtype else "differs"
            rows[key] = row
        only_b = sorted(set(b[grp].array_keys()) - set(a[grp].array_keys()))
        if only_b:
            rows[f"{grp}/(only in second)"] = {"status": "info", "arrays": only_b}
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("fork", type=Path, help="checkout of MnAkash/diffusion_policy")
    ap.add_argument("--python", default="/tmp/dp-venv/bin/python", help="the fork venv's python")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fte-bench-spot-fork"))
    ap.add_argument("--demos", type=int, default=2, help="demos per fte run (default 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-train", action="store_true", help="skip the policy step (dataset and converter only)")
    a = ap.parse_args(argv)

    fork = a.fork.resolve()
    for f in ("push_pick_place_task.yaml", "h5_to_zarr.py", "diffusion_policy/dataset/spot_zarr_image_dataset.py"):
        if not (fork / f).is_file():
            print(f"{fork} is not a checkout of MnAkash/diffusion_policy: {f} missing", file=sys.stderr)
            return 2
    if not Path(a.python).is_file():
        print(f"no python at {a.python}: make the fork's venv first (see this file's docstring)", file=sys.stderr)
        return 2
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"fork": str(fork), "out": str(out), "demos": a.demos, "seed": a.seed}
    try:
        rev = subprocess.run(["git", "-C", str(fork), "rev-parse", "HEAD"], capture_output=True, text=True)
        summary["fork_commit"] = rev.stdout.strip() or None
    except OSError:
        summary["fork_commit"] = None

    print("1. fte writes the push-pick-place datasets")
    synthesize(out, a.demos, a.seed)
    ours = out / "default" / "dataset.zarr"

    print("2. their SpotZarrImageDataset, normalizer and policy on fte's zarr")
    step = "dataset" if a.no_train else "train"
    runs = {"unmodified": worker(a.python, fork, step, ours, out, "unmodified", [])}
    missing_cam = "rgb_images_2" in runs["unmodified"].get("error", "")
    if missing_cam:
        runs["images_2->images_1"] = worker(a.python, fork, step, ours, out, "substituted",
                                            ["--substitute-camera", "images_2=images_1"])
    summary["fork_runs"] = runs

    print("3. their h5_to_zarr.py on fte's demos.h5 (h5_images: true)")
    theirs = out / "their.zarr"
    summary["h5_to_zarr"] = run_h5_to_zarr(a.python, fork, out / "h5img" / "demos.h5", theirs, out)

    print("4. array by array")
    if theirs.exists() and summary["h5_to_zarr"]["ran"] != "failed":
        summary["their_vs_fte"] = compare_zarrs(theirs, out / "h5img" / "dataset.zarr")
    summary["fte_default_vs_h5img"] = compare_zarrs(ours, out / "h5img" / "dataset.zarr")
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return report(summary)


def report(s: dict) -> int:
    ok = True
    print("\n=== summary ===")
    print(f"fork {s['fork']} (commit {s.get('fork_commit')}), fte output {s['out']}, {s['demos']} demos, seed {s['seed']}")
    for tag, r in s["fork_runs"].items():
        print(f"\n[{tag}] {r.get('step')} in the fork venv: {'OK' if r.get('ok') else 'FAILED'} "
              f"({r.get('wall_s', '?')} s)")
        if "versions" in r:
            print("  versions: " + ", ".join(f"{k} {v}" for k, v in r["versions"].items()))
        if "overrides" in r:
            print("  overrides: " + "; ".join(r["overrides"]))
        if not r.get("ok"):
            print(f"  error: {r.get('error')}")
            if tag == "unmodified" and "rgb_images_2" in r.get("error", ""):
                print("  (expected until fte's camera rig writes images_2: the yaml's rgb_keys are [images_0, images_2])")
            else:
                ok = False
            continue
        print(f"  {r['dataset_class']}: {r['n_episodes']} episodes, {r['n_frames']} frames, "
              f"{r['dataset_len']} train samples, {r['val_len']} val samples")
        print(f"  normalizer keys {r['normalizer_keys']}; a validation sample {r.get('val_sample')}")
        b = r["batch"]
        print(f"  batch action {b['action']['shape']} {b['action']['dtype']}; " + "; ".join(
            f"{k} {v['shape']} {v['dtype']} [{v['min']:.3g}, {v['max']:.3g}]" for k, v in b["obs"].items()))
        if r["shape_meta_mismatch"]:
            ok = False
            print(f"  shape_meta mismatch: {r['shape_meta_mismatch']}")
        print(f"  normalized obs ranges " + "; ".join(f"{k} [{lo:.3g}, {hi:.3g}]"
                                                    for k, (lo, hi) in r["normalized_obs_range"].items()))
        if "steps" in r:
            print(f"  {r['workspace_class']} -> {r['policy_class']} ({r['policy_params_M']} M params)")
            for k, st in enumerate(r["steps"]):
                print(f"  training step {k}: lr {st['lr']:.3g}, loss {st['loss']:.4f}, grad norm {st['grad_norm']:.3g} "
                      f"({st['n_params_with_grad']} tensors), max |param change| {st['max_param_change']:.3g}")
                ok &= bool(np.isfinite(st["loss"]) and np.isfinite(st["grad_norm"]))
            print(f"  {r['train_step_s']} s per step")
            ok &= r["steps"][-1]["max_param_change"] > 0
            print(f"  predict_action: {r['predict_action']}, finite {r['predict_action_finite']}, "
                  f"range {[round(v, 3) for v in r['predict_action_range']]}, {r['predict_s']} s")
            ok &= bool(r["predict_action_finite"])
    h = s["h5_to_zarr"]
    print(f"\nh5_to_zarr.py unmodified: rc {h['unmodified_rc']}: {' | '.join(h['unmodified_tail'])}")
    if h["ran"] != "unmodified":
        if "images_2" in " ".join(h["unmodified_tail"]):
            print("  (expected until fte's camera rig writes images_2: its RGB_KEYS are images_0..2)")
        else:
            ok = False
        print(f"  re-run with {h['ran']}: rc {h.get('fallback_rc')}")
        ok &= h["ran"] != "failed"
    for title, key in (("their h5_to_zarr zarr vs fte's dataset.zarr (same run)", "their_vs_fte"),
                       ("fte default run vs fte h5_images run (dataset.zarr)", "fte_default_vs_h5img")):
        if key not in s:
            continue
        print(f"\n{title}:")
        for name, row in s[key].items():
            if row["status"] == "info":
                print(f"  {name:28s} {row['arrays']}")
                continue
            extra = ""
            if "max_abs_diff_pos_rot6d_gripper" in row:
                extra = "  (pos, rot6d, gripper: " + ", ".join(f"{v:.2g}" for v in row["max_abs_diff_pos_rot6d_gripper"]) + ")"
            print(f"  {name:28s} {row['status']:8s} shape {row.get('shape', ['?'])[0]} dtype {row.get('dtype', ['?'])}"
                  f" max|diff| {row.get('max_abs_diff', float('nan')):.3g}{extra}")
            ok &= row["status"] == "equal"
    print(f"\n{'PASS' if ok else 'FAIL'} (the expected images_2 failures excepted)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
