"""A real LeRobot pretrained-policy folder, written by lerobot's own training script on fte's LeRobot
export of push-pick-place, evaluated closed-loop in the splat by ``fte policy-eval --policy-python``.

    python benchmarks/bench_lerobot_folder.py [--python VENV_PYTHON] [--out DIR] [--data DIR]

lerobot runs in a virtual environment of its own (default ``/tmp/lerobot-venv/bin/python``;
lerobot 0.6 needs Python >= 3.12, so on Python 3.11 this is 0.4.4, the newest there, which pins
torch < 2.11: pip downloads torch 2.10 with its CUDA 12 wheels, about 6 GB in all)::

    python -m venv /tmp/lerobot-venv
    /tmp/lerobot-venv/bin/pip install lerobot==0.4.4

What runs, in order:

1. fte writes the push-pick-place example (``fte synth --example push-pick-place``, 2 demos:
   ``OUT/data/lerobot``, fte's LeRobot v3.0 export; skipped when ``--data`` has one, e.g.
   ``bench_dp_checkpoint.py``'s ``OUT/data``).
2. lerobot's ``lerobot_train.py``, unmodified, in its venv: ``--policy.type=act`` on
   ``LeRobotDataset(root=OUT/data/lerobot)`` (every feature of the export: the three cameras,
   ``observation.state``, the joints, the objects' poses), ``--steps`` (default 2) at batch 2
   on the CPU, videos decoded by PyAV; small-run settings only: ``chunk_size`` 16 /
   ``n_action_steps`` 8 (instead of ACT's 100: the episodes are 130 steps long), no pretrained
   ResNet weights (torchvision would download them). It writes
   ``checkpoints/last/pretrained_model`` (``config.json``, ``model.safetensors``,
   ``policy_preprocessor.json`` / ``policy_postprocessor.json`` with the dataset's stats).
3. ``lerobot_folder_worker.py`` in lerobot's venv: fte's adapter's observation mapping
   (``src/fte/env/workers/_lerobot_folder.py``) against lerobot's ``LeRobotDataset`` decoding
   fte's export (states equal; images equal up to the video compression, and far off with the
   channels left in the zarr's BGR), then the folder loaded by the adapter and called once.
4. ``fte policy-eval push-pick-place --policy THAT_FOLDER --policy-python VENV_PYTHON --render
   --episodes N --max-steps K`` (defaults 1 and 16): lerobot's ``from_pretrained``, its
   processors and ``select_action`` in the worker, one observation per control step.

Prints what ran and writes ``OUT/summary.json``. Two training steps: success 0 is the expected
result; the run shows that a real LeRobot folder loads and acts in the loop.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from bench_dp_checkpoint import fte_cmd, policy_eval_step, sh  # noqa: E402  (run by path: benchmarks/ on sys.path)

HERE = Path(__file__).resolve().parent
ADAPTERS = HERE.parent / "src" / "fte" / "env" / "workers"


def write_frames(zarr_path: Path, dst: Path, rows=(0, 57, -1)) -> None:
    """Rows of every ``data/`` array of fte's zarr (lerobot's venv has no zarr), with their channel order."""
    import numpy as np
    import zarr

    data = zarr.open_group(str(zarr_path), mode="r")["data"]
    n = data["action"].shape[0]
    idx = [r % n for r in rows]
    cam = next(k for k in data.array_keys() if k.startswith("rgb_"))
    arrays = {k: data[k][...][idx] if not k.startswith("rgb_") else np.stack([data[k][i] for i in idx])
              for k in data.array_keys()}
    np.savez(dst, index=np.array(idx), channel_order=np.array(data[cam].attrs.get("channel_order", "rgb")), **arrays)


def train_args(root: Path, out: Path, steps: int) -> list[str]:
    return [f"--dataset.repo_id=fte/push-pick-place", f"--dataset.root={root}", "--dataset.video_backend=pyav",
            "--policy.type=act", "--policy.device=cpu", "--policy.push_to_hub=false",
            "--policy.pretrained_backbone_weights=null", "--policy.chunk_size=16", "--policy.n_action_steps=8",
            "--batch_size=2", f"--steps={steps}", f"--save_freq={steps}", "--log_freq=1", "--eval_freq=0",
            "--num_workers=0", "--wandb.enable=false", f"--output_dir={out}", "--job_name=fte_act"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--python", default="/tmp/lerobot-venv/bin/python", help="the lerobot venv's python")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fte-bench-lerobot"))
    ap.add_argument("--data", type=Path, help="an fte output folder with lerobot/ (default: OUT/data, made here)")
    ap.add_argument("--steps", type=int, default=2, help="training steps")
    ap.add_argument("--episodes", type=int, default=1)
    ap.add_argument("--max-steps", type=int, default=16)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    out = a.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    s: dict = {"python": a.python, "out": str(out)}
    env = {**os.environ, "OMP_NUM_THREADS": str(a.threads), "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled"}

    print("1. fte writes push-pick-place (its LeRobot export)")
    data = (a.data or out / "data").resolve()
    if not (data / "lerobot" / "meta" / "info.json").is_file():
        p = sh(fte_cmd(["synth", "--example", "push-pick-place", "--out", data, "--num-demos", 2, "--seed", 0,
                        "--no-plots", "--no-report", "--quiet"]), out / "fte_synth.log")
        if p.returncode:
            raise SystemExit(f"fte synth failed, see {out / 'fte_synth.log'}")
    s["dataset"] = str(data / "lerobot")

    print("2. lerobot's own training script (ACT) on fte's export")
    run = out / "train"
    folder = run / "checkpoints" / "last" / "pretrained_model"
    if not (folder / "config.json").is_file():
        if run.exists():  # lerobot refuses an existing output_dir without --resume
            import shutil

            shutil.rmtree(run)
        t0 = time.perf_counter()
        p = sh(["nice", "-n", "10", a.python, "-m", "lerobot.scripts.lerobot_train",
                *train_args(data / "lerobot", run, a.steps)], out / "train.log", env=env)
        s["train_rc"], s["train_s"] = p.returncode, round(time.perf_counter() - t0, 1)
        if p.returncode or not (folder / "config.json").is_file():
            print(f"lerobot_train failed (rc {p.returncode}), see {out / 'train.log'}:\n{p.stderr[-3000:]}")
            return 1
    s["folder"] = str(folder)
    s["files"] = sorted(f.name for f in folder.iterdir())
    cfg = json.loads((folder / "config.json").read_text())
    s["policy_type"] = cfg.get("type")
    s["input_features"] = {k: v.get("shape") for k, v in cfg.get("input_features", {}).items()}
    log = (out / "train.log").read_text() if (out / "train.log").exists() else ""
    s["train_log_tail"] = [ln for ln in log.splitlines() if "loss" in ln or "num_learnable_params" in ln][-4:]

    print("3. the adapter's observations vs lerobot's LeRobotDataset on fte's export")
    frames = out / "frames.npz"
    write_frames(data / "dataset.zarr", frames)
    p = sh(["nice", "-n", "10", a.python, HERE / "lerobot_folder_worker.py", "--folder", folder, "--run", data,
            "--frames", frames, "--adapter-dir", ADAPTERS], out / "obs_check.log", env=env)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
    s["obs_check"] = json.loads(lines[-1]) if lines else {"ok": False, "error": p.stderr[-2000:]}

    print("4. fte policy-eval with the folder in lerobot's venv")
    policy_eval_step(s, folder, [], a, out, env)
    return report(s)


def report(s: dict) -> int:
    print("\n=== summary ===")
    print(f"LeRobot folder {s['folder']} ({s['policy_type']}, files {s['files']}), written by lerobot_train "
          f"({s.get('train_s', 'earlier')} s) on {s['dataset']}")
    print(f"  input features {s['input_features']}")
    for ln in s["train_log_tail"]:
        print(f"  their log: {ln.strip()[-160:]}")
    oc = s["obs_check"]
    ok = bool(oc.get("ok"))
    print(f"observation mapping vs LeRobotDataset: {'agrees' if ok else 'DIFFERS'}"
          + (f" (zarr {oc['channel_order']}; {oc['n_params'] / 1e6:.1f} M parameters, processors {oc['processors']}, "
             f"load {oc['load_s']} s, first select_action {oc['first_call_s']} s, action {oc['action_shape']})"
             if "frames" in oc and "n_params" in oc else f": {oc.get('error')}"))
    for r in oc.get("frames", []):
        print(f"  frame {r['index']}: " + "; ".join(
            f"{k.replace('observation.', '')} " + (f"mean |diff| {v['mean_abs']:.4f} (max {v['max_abs']:.3f}; unswapped "
                                                   f"{v['mean_abs_unswapped']:.4f}{', gray' if v.get('gray') else ''})" if "mean_abs" in v else f"max |diff| {v['max_abs']:g}")
            for k, v in r.items() if k != "index"))
    if s["eval_rc"]:
        print(f"policy-eval FAILED (rc {s['eval_rc']}):\n{s.get('eval_error')}")
        return 1
    e = s["eval"]
    su = e["summary"]
    steps = sum(ep["steps"] for ep in e["episodes"])
    pol_s = sum(ep["policy_s"] for ep in e["episodes"])
    env_s = sum(ep["env_s"] for ep in e["episodes"])
    print(f"policy-eval: {su['episodes']} episode(s), {steps} control steps, one select_action per step: "
          f"{pol_s / steps:.3f} s per policy call (a chunk inferred every {8} calls), {env_s / steps:.3f} s per "
          f"environment step (three cameras rendered), wall {s['eval_wall_s']} s")
    print(f"  success {su['successes']}/{su['episodes']} (expected 0: two training steps)")
    print(f"\n{'PASS' if ok else 'FAIL'}: a folder from lerobot's own training ran closed-loop through the worker")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
