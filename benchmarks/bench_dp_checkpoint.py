"""A real Diffusion Policy checkpoint, written by the paper authors' fork's own training loop on fte's
push-pick-place data, evaluated closed-loop in the splat by ``fte policy-eval --policy-python``.

    python benchmarks/bench_dp_checkpoint.py FORK_DIR [--python VENV_PYTHON] [--out DIR]

``FORK_DIR`` is a checkout of the fork (MnAkash/diffusion_policy; how to get it and make its venv,
default ``/tmp/dp-venv/bin/python``: ``bench_spot_fork.py``'s docstring). What runs, in order:

1. fte writes the push-pick-place example's datasets (``fte synth --example push-pick-place``,
   ``--demos`` demos, default 2; skipped when ``OUT/data/dataset.zarr`` exists).
2. Their ``train.py``, unmodified, in their venv: ``python train.py --config-dir FORK
   --config-name push_pick_place_task`` (their yaml: the 278 M-parameter
   ``DiffusionUnetHybridImagePolicy`` on the cameras ``images_0``, ``images_2`` and the joint /
   end-effector states) with hydra overrides for a CPU and a short run only: the zarr
   path, ``training.device=cpu``, the dataloaders (batch 2, no workers), ``training.num_epochs=1``,
   ``training.max_train_steps`` (``--train-steps``, default 2), ``training.max_val_steps=1``,
   ``checkpoint.topk.k=0`` (only ``latest.ckpt``), ``policy.num_inference_steps``
   (``--infer-steps``, default 10, instead of the yaml's 100: their loop samples once per epoch
   and the rollout uses the checkpoint's value) and ``hydra.run.dir``. Their workspace's
   ``run()`` trains, validates, samples and writes ``OUT/train/checkpoints/latest.ckpt`` with
   its ``save_checkpoint``. Skipped when that file exists.
3. ``dp_checkpoint_worker.py`` in their venv: fte's adapter's observation mapping
   (``src/fte/env/workers/_dp_checkpoint.py``) against their ``SpotZarrImageDataset`` on the
   same zarr: the same arrays, bit for bit, mid-episode and at episode starts.
4. ``fte policy-eval push-pick-place --policy latest.ckpt --policy-python VENV_PYTHON
   --policy-arg dp_code=FORK --render --episodes N --max-steps K`` (defaults 1 and 16): the
   environment renders its three cameras here, the worker loads the checkpoint as their
   ``eval.py`` does and calls ``predict_action`` on each observation history.

Prints what ran (parameters, seconds per policy call and per environment step, success) and
writes ``OUT/summary.json``. The policy is trained for two steps: it cannot succeed (success 0
is the expected result); the run shows that a real checkpoint loads and acts in the loop.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ADAPTERS = HERE.parent / "src" / "fte" / "env" / "workers"


def sh(cmd: list, log: Path, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    print("  $ " + " ".join(str(c) for c in cmd), flush=True)
    p = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, env=env)
    log.write_text(p.stdout + "\n--- stderr ---\n" + p.stderr)
    return p


def fte_cmd(args: list) -> list:
    """``fte ARGS`` with this interpreter (and its PYTHONPATH: the tree under test)."""
    return [sys.executable, "-c", "import sys; from fte.cli import main; sys.exit(main(sys.argv[1:]))", *args]


def train_overrides(zarr: Path, run_dir: Path, steps: int, infer_steps: int) -> list[str]:
    ov = [f"task.dataset.zarr_path={zarr}", "training.device=cpu", "training.num_epochs=1",
          f"training.max_train_steps={steps}", "training.max_val_steps=1", "checkpoint.topk.k=0",
          f"policy.num_inference_steps={infer_steps}", f"hydra.run.dir={run_dir}"]
    for dl in ("dataloader", "val_dataloader"):
        # torch refuses persistent workers without workers; pin_memory needs a GPU
        ov += [f"{dl}.batch_size=2", f"{dl}.num_workers=0", f"{dl}.persistent_workers=false", f"{dl}.pin_memory=false"]
    return ov


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("fork", type=Path, help="checkout of MnAkash/diffusion_policy")
    ap.add_argument("--python", default="/tmp/dp-venv/bin/python", help="the fork venv's python")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fte-bench-dp-ckpt"))
    ap.add_argument("--demos", type=int, default=2)
    ap.add_argument("--train-steps", type=int, default=2)
    ap.add_argument("--infer-steps", type=int, default=10, help="DDPM steps (the yaml's: 100)")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=16, help="control steps per episode")
    ap.add_argument("--threads", type=int, default=2, help="torch threads in the workers")
    a = ap.parse_args(argv)
    fork, out = a.fork.resolve(), a.out.resolve()
    if not (fork / "train.py").is_file() or not (fork / "push_pick_place_task.yaml").is_file():
        print(f"{fork} is not a checkout of MnAkash/diffusion_policy", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    s: dict = {"fork": str(fork), "python": a.python, "out": str(out), "train_steps": a.train_steps,
               "infer_steps": a.infer_steps}
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": str(a.threads),
           "HYDRA_FULL_ERROR": "1"}

    print("1. fte writes the push-pick-place datasets")
    zarr = out / "data" / "dataset.zarr"
    if not zarr.exists():
        t0 = time.perf_counter()
        p = sh(fte_cmd(["synth", "--example", "push-pick-place", "--out", out / "data", "--num-demos", a.demos,
                        "--seed", 0, "--no-plots", "--no-report", "--quiet"]), out / "fte_synth.log")
        if p.returncode:
            raise SystemExit(f"fte synth failed, see {out / 'fte_synth.log'}")
        s["synth_s"] = round(time.perf_counter() - t0, 1)

    print("2. their train.py (their workspace's run(): train, validate, sample, save_checkpoint)")
    ckpt = out / "train" / "checkpoints" / "latest.ckpt"
    s["train_overrides"] = train_overrides(zarr, out / "train", a.train_steps, a.infer_steps)
    if not ckpt.exists():
        t0 = time.perf_counter()
        p = sh(["nice", "-n", "10", a.python, fork / "train.py", "--config-dir", fork, "--config-name",
                "push_pick_place_task", *s["train_overrides"]], out / "train.log", cwd=fork, env=env)
        s["train_rc"], s["train_s"] = p.returncode, round(time.perf_counter() - t0, 1)
        if p.returncode or not ckpt.exists():
            print(f"their train.py failed (rc {p.returncode}), see {out / 'train.log'}:\n{p.stderr[-3000:]}")
            return 1
    log = (out / "train.log").read_text()
    params = {m.group(1): float(m.group(2)) for m in re.finditer(r"(Diffusion|Vision) params: ([0-9.e+-]+)", log)}
    s["params"] = params
    s["ckpt"], s["ckpt_bytes"] = str(ckpt), ckpt.stat().st_size
    logs = out / "train" / "logs.json.txt"
    s["train_log"] = [json.loads(ln) for ln in logs.read_text().splitlines() if ln.strip()] if logs.exists() else []

    print("3. the adapter's observations vs their SpotZarrImageDataset")
    p = sh(["nice", "-n", "10", a.python, HERE / "dp_checkpoint_worker.py", "--fork", fork, "--zarr", zarr,
            "--adapter-dir", ADAPTERS], out / "obs_check.log", env=env)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    s["obs_check"] = json.loads(lines[-1]) if lines else {"ok": False, "error": p.stderr[-2000:]}

    print("4. fte policy-eval with the checkpoint in their venv")
    policy_eval_step(s, ckpt, ["--policy-arg", f"dp_code={fork}"], a, out, env)
    return report(s)


def policy_eval_step(s: dict, policy, extra: list, a, out: Path, env: dict) -> None:
    """``fte policy-eval push-pick-place --policy POLICY --render`` in ``a.python``'s worker; its
    exit code, wall time and results.json (or its error) into ``s``, which goes to summary.json."""
    ev = out / "eval"
    t0 = time.perf_counter()
    p = sh(fte_cmd(["policy-eval", "push-pick-place", "--policy", policy, "--policy-python", a.python, *extra,
                    "--policy-arg", f"threads={a.threads}", "--render", "--no-videos", "--episodes", a.episodes,
                    "--max-steps", a.max_steps, "--out", ev, "--overwrite"]), out / "policy_eval.log", env=env)
    s["eval_rc"], s["eval_wall_s"] = p.returncode, round(time.perf_counter() - t0, 1)
    if p.returncode:
        s["eval_error"] = (p.stdout + p.stderr)[-3000:]
    else:
        s["eval"] = json.loads((ev / "results.json").read_text())
    (out / "summary.json").write_text(json.dumps(s, indent=1, default=str))


def report(s: dict) -> int:
    ok = True
    print("\n=== summary ===")
    pm = s.get("params", {})
    print(f"checkpoint {s['ckpt']} ({s['ckpt_bytes'] / 1e9:.2f} GB), written by their train.py "
          f"({s.get('train_s', 'earlier')} s); policy {sum(pm.values()) / 1e6:.1f} M parameters "
          f"(UNet {pm.get('Diffusion', 0) / 1e6:.1f} M, vision {pm.get('Vision', 0) / 1e6:.1f} M)")
    for row in s.get("train_log", []):
        print("  their log: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()))
    oc = s["obs_check"]
    print(f"observation mapping vs SpotZarrImageDataset: {'equal' if oc.get('ok') else 'DIFFERS'}"
          + (f" ({len(oc['samples'])} samples, keys {oc['sources']})" if "samples" in oc else f": {oc.get('error')}"))
    for r in oc.get("samples", []):
        print(f"  sample {r['index']} (padded {r['padded']}, frames {r['frames']}): max |diff| "
              + ", ".join(f"{k} {v:g}" for k, v in r["max_abs_diff"].items()))
    ok &= bool(oc.get("ok"))
    if s["eval_rc"]:
        print(f"policy-eval FAILED (rc {s['eval_rc']}):\n{s.get('eval_error')}")
        return 1
    e = s["eval"]
    su = e["summary"]
    steps = sum(ep["steps"] for ep in e["episodes"])
    calls = sum(math.ceil(ep["steps"] / e["n_action_steps"]) for ep in e["episodes"])
    pol_s = sum(ep["policy_s"] for ep in e["episodes"])
    env_s = sum(ep["env_s"] for ep in e["episodes"])
    print(f"policy-eval: {su['episodes']} episode(s), {steps} control steps, n_obs_steps {e['n_obs_steps']}, "
          f"n_action_steps {e['n_action_steps']}: {calls} policy calls, {pol_s / calls:.2f} s per policy call "
          f"({s['infer_steps']} DDPM steps), {env_s / steps:.3f} s per environment step "
          f"(three cameras rendered), wall {s['eval_wall_s']} s")
    print(f"  success {su['successes']}/{su['episodes']} (expected 0: {s['train_steps']} training steps)")
    print(f"\n{'PASS' if ok else 'FAIL'}: a checkpoint from their save_checkpoint ran closed-loop through the worker")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
