"""Worker of ``bench_spot_fork.py``: runs the paper authors' Diffusion Policy fork on fte's output.

It runs in the fork's own virtual environment (torch, robomimic, zarr 2.x, ...; see
``requirements-spot-fork.txt``), never imports fte, and imports the fork's code from a checkout
given on the command line (``sys.path``), unmodified. Nothing of the fork is copied here: this
file only does what their ``train.py`` and ``TrainDiffusionUnetHybridWorkspace.run`` do, step by
step, up to one optimizer step, so that each step reports on its own.

What it does with the fork's ``push_pick_place_task.yaml``:

1. load it with OmegaConf, register the ``eval`` resolver (as their ``train.py``), apply the
   overrides named on the command line (the zarr path, the device, the dataloader's batch size
   and workers), ``OmegaConf.resolve`` it (as their ``train.py``);
2. ``dataset``: ``hydra.utils.instantiate(cfg.task.dataset)`` (their ``SpotZarrImageDataset``),
   ``get_normalizer()``, ``get_validation_dataset()``, one batch of a ``DataLoader(dataset,
   **cfg.dataloader)``, and the batch checked against ``shape_meta`` (what the policy reads);
3. ``train`` (implies 2): their workspace class ``cfg._target_`` built from the config (it
   instantiates the policy, its EMA copy and the AdamW optimizer), ``set_normalizer``, their LR
   scheduler and EMA, then training steps as in ``run()`` (default 2: the first runs at lr 0, the
   start of the yaml's warmup): ``compute_loss``, ``backward``, ``optimizer.step``,
   ``lr_scheduler.step``, ``ema.step``; then ``predict_action`` on the batch's observations (the
   rollout's call) with the EMA policy.

Prints one JSON object (the last line of stdout) with what ran and the numbers.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
import traceback


def _shape(x) -> list[int]:
    return [int(s) for s in x.shape]


def load_cfg(fork: pathlib.Path, args) -> tuple[object, list[str]]:
    """The fork's yaml with the named overrides, resolved as their train.py does."""
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("eval", eval, replace=True)  # as their train.py
    cfg = OmegaConf.load(fork / "push_pick_place_task.yaml")
    applied = [f"task.dataset.zarr_path={args.zarr}"]
    cfg.task.dataset.zarr_path = str(args.zarr)
    if args.device is not None:
        cfg.training.device = args.device
        applied.append(f"training.device={args.device}")
    if args.batch_size is not None:
        for dl in ("dataloader", "val_dataloader"):
            cfg[dl].batch_size = args.batch_size
            applied.append(f"{dl}.batch_size={args.batch_size}")
    if args.num_workers is not None:
        for dl in ("dataloader", "val_dataloader"):
            cfg[dl].num_workers = args.num_workers
            applied.append(f"{dl}.num_workers={args.num_workers}")
            if args.num_workers == 0:
                # torch refuses persistent_workers without workers; pin_memory needs a GPU.
                cfg[dl].persistent_workers = False
                cfg[dl].pin_memory = False
                applied += [f"{dl}.persistent_workers=false", f"{dl}.pin_memory=false"]
    for sub in args.substitute_camera or ():
        # A fallback for a dataset that lacks one of the yaml's cameras: the camera key is replaced
        # in rgb_keys and in both shape_meta copies (task and policy), nothing else.
        old, new = sub.split("=")
        cfg.task.dataset.rgb_keys = [new if k == old else k for k in cfg.task.dataset.rgb_keys]
        for sm in (cfg.policy.shape_meta, cfg.task.shape_meta):
            obs = OmegaConf.to_container(sm.obs)
            sm.obs = {(new if k == old else k): v for k, v in obs.items()}
        applied.append(f"camera {old} -> {new} (task.dataset.rgb_keys, policy/task shape_meta.obs)")
    OmegaConf.resolve(cfg)  # as their train.py
    return cfg, applied


def run_dataset(cfg, out: dict):
    import hydra
    import numpy as np
    import torch
    from torch.utils.data import DataLoader

    t0 = time.perf_counter()
    dataset = hydra.utils.instantiate(cfg.task.dataset)
    out["dataset_class"] = f"{type(dataset).__module__}.{type(dataset).__qualname__}"
    out["dataset_len"] = len(dataset)
    out["n_episodes"] = int(len(dataset.episode_ends))
    out["n_frames"] = int(dataset.action.shape[0])
    normalizer = dataset.get_normalizer()
    stats = {}
    for key in normalizer.params_dict.keys():
        f = normalizer[key]
        st = f.get_input_stats()
        stats[key] = {k: np.asarray(v.detach().cpu()).round(6).tolist() for k, v in st.items()}
    out["normalizer_keys"] = sorted(normalizer.params_dict.keys())
    out["normalizer_input_stats"] = stats
    val = dataset.get_validation_dataset()
    out["val_len"] = len(val)
    if len(val):  # the validation set reads the zarr without the cache (use_cache is not passed on)
        v = val[len(val) - 1]
        out["val_sample"] = {"action": _shape(v["action"]), **{k: _shape(x) for k, x in v["obs"].items()}}

    loader = DataLoader(dataset, **cfg.dataloader)
    batch = next(iter(loader))
    out["batch"] = {"action": {"shape": _shape(batch["action"]), "dtype": str(batch["action"].dtype)},
                    "obs": {k: {"shape": _shape(v), "dtype": str(v.dtype),
                                "min": float(v.min()), "max": float(v.max())} for k, v in batch["obs"].items()}}
    # What the policy reads: shape_meta's obs shapes after (B, To).
    mismatch = []
    for key, attr in cfg.policy.shape_meta.obs.items():
        want = list(attr.shape)
        got = _shape(batch["obs"][key])[2:] if key in batch["obs"] else None
        if got != want:
            mismatch.append(f"obs/{key}: shape_meta {want}, batch {got}")
    if _shape(batch["action"])[1:] != [cfg.horizon] + list(cfg.policy.shape_meta.action.shape):
        mismatch.append(f"action: batch {_shape(batch['action'])}")
    out["shape_meta_mismatch"] = mismatch
    nobs = normalizer.normalize(batch["obs"])
    out["normalized_obs_range"] = {k: [float(v.min()), float(v.max())] for k, v in nobs.items()}
    nact = normalizer["action"].normalize(batch["action"])
    out["normalized_action_range"] = [float(nact.min()), float(nact.max())]
    out["dataset_s"] = round(time.perf_counter() - t0, 2)
    return dataset, normalizer, batch


def run_train(cfg, dataset, normalizer, batch, out: dict, outdir: pathlib.Path, n_steps: int = 2,
              infer_steps: int | None = None):
    import hydra
    import torch
    from diffusion_policy.common.pytorch_util import dict_apply, optimizer_to
    from diffusion_policy.model.common.lr_scheduler import get_scheduler
    from torch.utils.data import DataLoader

    t0 = time.perf_counter()
    cls = hydra.utils.get_class(cfg._target_)  # as their train.py
    ws = cls(cfg, output_dir=str(outdir))  # builds the policy, its EMA copy and the optimizer
    out["workspace_class"] = f"{cls.__module__}.{cls.__qualname__}"
    model = ws.model
    out["policy_class"] = f"{type(model).__module__}.{type(model).__qualname__}"
    out["policy_params_M"] = round(sum(p.numel() for p in model.parameters()) / 1e6, 2)
    out["workspace_init_s"] = round(time.perf_counter() - t0, 2)

    # As run(): normalizer, LR scheduler, EMA, device.
    model.set_normalizer(normalizer)
    if cfg.training.use_ema:
        ws.ema_model.set_normalizer(normalizer)
    n_batches = len(DataLoader(dataset, **cfg.dataloader))
    lr_scheduler = get_scheduler(cfg.training.lr_scheduler, optimizer=ws.optimizer,
                                 num_warmup_steps=cfg.training.lr_warmup_steps,
                                 num_training_steps=(n_batches * cfg.training.num_epochs)
                                 // cfg.training.gradient_accumulate_every,
                                 last_epoch=ws.global_step - 1)
    ema = hydra.utils.instantiate(cfg.ema, model=ws.ema_model) if cfg.training.use_ema else None
    device = torch.device(cfg.training.device)
    model.to(device)
    if ws.ema_model is not None:
        ws.ema_model.to(device)
    optimizer_to(ws.optimizer, device)

    # Training steps, as in run() (its first step runs at lr 0: the yaml's linear warmup starts
    # there, so a second step is what shows the parameters move).
    t1 = time.perf_counter()
    loader = iter(DataLoader(dataset, **cfg.dataloader))
    out["steps"] = []
    for k in range(n_steps):
        b = batch if k == 0 else next(loader)
        b = dict_apply(b, lambda x: x.to(device, non_blocking=True))
        before = [p.detach().clone() for p in model.parameters()]
        lr = float(ws.optimizer.param_groups[0]["lr"])
        raw_loss = model.compute_loss(b)
        loss = raw_loss / cfg.training.gradient_accumulate_every
        loss.backward()
        grads = [p.grad for p in model.parameters() if p.grad is not None]
        gnorm = float(torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads])))
        ws.optimizer.step()
        ws.optimizer.zero_grad()
        lr_scheduler.step()
        if ema is not None:
            ema.step(model)
        change = float(max((p.detach() - q).abs().max() for p, q in zip(model.parameters(), before) if p.numel()))
        out["steps"].append({"loss": float(raw_loss.detach()), "lr": lr, "grad_norm": gnorm,
                             "n_params_with_grad": len(grads), "max_param_change": change})
    out["train_step_s"] = round((time.perf_counter() - t1) / n_steps, 2)

    # The rollout's call: predict_action on observations (EMA policy, as their checkpoints use).
    t2 = time.perf_counter()
    policy = ws.ema_model if ws.ema_model is not None else model
    policy.eval()
    if infer_steps is not None:  # the yaml's 100 DDPM steps take minutes on a CPU
        policy.num_inference_steps = infer_steps
        out["overrides"].append(f"policy.num_inference_steps={infer_steps} (predict_action only)")
    with torch.no_grad():
        res = policy.predict_action(batch["obs"])
    out["predict_action"] = {k: _shape(v) for k, v in res.items()}
    act = res["action"]
    out["predict_action_finite"] = bool(torch.isfinite(act).all())
    out["predict_action_range"] = [float(act.min()), float(act.max())]
    out["predict_s"] = round(time.perf_counter() - t2, 2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("step", choices=["dataset", "train"])
    ap.add_argument("--fork", required=True, type=pathlib.Path, help="checkout of MnAkash/diffusion_policy")
    ap.add_argument("--zarr", required=True, type=pathlib.Path)
    ap.add_argument("--device", default=None)
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--num-workers", type=int, default=None)
    ap.add_argument("--substitute-camera", action="append", metavar="OLD=NEW")
    ap.add_argument("--steps", type=int, default=2, help="training steps (default 2)")
    ap.add_argument("--infer-steps", type=int, default=None, help="DDPM steps of predict_action (default: the yaml's)")
    ap.add_argument("--outdir", type=pathlib.Path, default=pathlib.Path("/tmp/spot-fork-worker"))
    args = ap.parse_args(argv)

    fork = args.fork.resolve()
    sys.path.insert(0, str(fork))
    out: dict = {"step": args.step, "ok": False}
    try:
        import diffusers
        import numpy
        import omegaconf
        import robomimic
        import torch
        import zarr

        out["versions"] = {m.__name__: getattr(m, "__version__", "?")
                           for m in (torch, numpy, zarr, diffusers, robomimic, omegaconf)}
        cfg, out["overrides"] = load_cfg(fork, args)
        torch.manual_seed(0)
        dataset, normalizer, batch = run_dataset(cfg, out)
        if args.step == "train":
            args.outdir.mkdir(parents=True, exist_ok=True)
            run_train(cfg, dataset, normalizer, batch, out, args.outdir, args.steps, args.infer_steps)
        out["ok"] = True
    except Exception as e:  # reported to the driver, which decides what is expected
        out["error"] = f"{type(e).__name__}: {e}"
        out["traceback"] = traceback.format_exc(limit=6)
    print(json.dumps(out))
    return 0 if out["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
