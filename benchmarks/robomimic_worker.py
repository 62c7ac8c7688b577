"""robomimic's BC policy on an fte low-dimensional dataset: conversion, training, serving.

Runs in a venv of its own with robomimic (``benchmarks/requirements-policy.txt``; robomimic pins
numpy < 2, fte needs numpy >= 2, so fte is never imported here). Driven by
``benchmarks/bench_policy.py``; every subcommand also works by hand:

``convert ZARR OUT.hdf5``
    fte's ``dataset.zarr`` (the control-rate dataset ``fte policy-eval``'s observations are rows
    of; ``demos.h5`` is at the expert's full rate, not the environment's) to robomimic's hdf5
    layout: ``data/demo_<i>/obs/<key>``, ``next_obs/<key>``, ``actions``, ``rewards``, ``dones``,
    ``num_samples``, and ``data.attrs["env_args"]`` (what
    ``robomimic.utils.file_utils.get_env_metadata_from_dataset`` reads). robomimic's BC actor ends
    in a tanh, so the actions are stored min-max scaled to [-1, 1] per dimension (as Diffusion
    Policy normalises them) and the scale is kept in ``data.attrs["fte_action_scale"]``.
``train HDF5 OUT_DIR --seed S --steps N``
    robomimic BC (``config_factory("bc")``, ``algo_factory``, ``SequenceDataset``,
    ``TrainUtils.run_epoch``, ``TrainUtils.save_model``: robomimic's own training step, the
    ``scripts/train.py`` loop without its env rollouts), observations normalised by robomimic
    (``hdf5_normalize_obs``); writes ``OUT_DIR/model.pth`` and ``OUT_DIR/train.json``.
``policy``: :class:`RobomimicPolicy`
    the trained checkpoint as an ``fte policy-eval`` policy (``module:callable`` protocol),
    loaded with ``FileUtils.policy_from_checkpoint``; served to the environment through fte's
    policy-worker bridge.

Observation keys: every low-dimensional key of the dataset (``lowdim_ee_states``,
``lowdim_joint_states``, ``lowdim_object_<name>``); one observation per decision
(``n_obs_steps = 1``: robomimic's BC-MLP conditions on the current frame) and one action per
call (``n_action_steps = 1``: it predicts one).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time

import numpy as np

ENV_META = {"env_name": "fte", "type": 1, "env_kwargs": {}}  # robomimic needs one; never built here


def _zarr_episodes(path: str):
    import zarr

    z = zarr.open(path, mode="r")
    keys = sorted(k for k in z["data"].array_keys() if k.startswith("lowdim_"))
    ends = np.asarray(z["meta/episode_ends"][:])
    data = {k: np.asarray(z["data"][k][:], dtype=np.float32) for k in keys}
    act = np.asarray(z["data/action"][:], dtype=np.float32)
    return keys, ends, data, act


def convert(zarr_path: str, out: str) -> dict:
    """fte dataset.zarr -> robomimic hdf5 (see the module docstring). Returns the action scale."""
    import h5py

    keys, ends, data, act = _zarr_episodes(zarr_path)
    lo, hi = act.min(0), act.max(0)
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)  # a constant dimension (a never-used gripper)
    mid = np.where(hi - lo > 1e-9, (hi + lo) / 2, lo)
    scaled = (act - mid) / (span / 2)
    tmp = out + ".tmp"
    with h5py.File(tmp, "w") as f:
        g = f.create_group("data")
        starts = np.concatenate([[0], ends[:-1]])
        total = 0
        for i, (a, b) in enumerate(zip(starts, ends)):
            d = g.create_group(f"demo_{i}")
            n = int(b - a)
            for k in keys:
                x = data[k][a:b]
                d.create_dataset(f"obs/{k}", data=x)
                d.create_dataset(f"next_obs/{k}", data=np.concatenate([x[1:], x[-1:]]))
            d.create_dataset("actions", data=scaled[a:b].astype(np.float32))
            r = np.zeros(n, np.float32)
            r[-1] = 1
            d.create_dataset("rewards", data=r)
            d.create_dataset("dones", data=r.astype(np.int64))
            d.attrs["num_samples"] = n
            total += n
        g.attrs["total"] = total
        g.attrs["env_args"] = json.dumps(ENV_META)
        scale = {"mid": mid.tolist(), "half_span": (span / 2).tolist(), "obs_keys": keys}
        g.attrs["fte_action_scale"] = json.dumps(scale)
        g.attrs["fte_source"] = os.path.abspath(zarr_path)
    os.replace(tmp, out)
    return scale


def _config(hdf5: str, keys: list, seed: int, batch: int, hidden: tuple, lr: float):
    from robomimic.config import config_factory

    c = config_factory("bc")
    with c.unlocked():
        c.train.data = hdf5
        c.train.seed = seed
        c.train.batch_size = batch
        c.train.num_data_workers = 0
        c.train.hdf5_cache_mode = "all"
        c.train.hdf5_normalize_obs = True
        c.train.frame_stack = 1
        c.train.seq_length = 1
        c.train.cuda = False
        c.experiment.rollout.enabled = False
        c.experiment.validate = False
        c.experiment.logging.log_tb = False
        c.observation.modalities.obs.low_dim = list(keys)
        c.observation.modalities.obs.rgb = []
        c.algo.actor_layer_dims = tuple(hidden)
        c.algo.optim_params.policy.learning_rate.initial = lr
    return c


def train(hdf5: str, out_dir: str, seed: int, steps: int, batch: int = 100, hidden=(256, 256),
          lr: float = 1e-4, steps_per_epoch: int = 500) -> dict:
    """robomimic BC on ``hdf5``; writes ``out_dir/model.pth`` and ``out_dir/train.json``."""
    import h5py
    import torch
    from torch.utils.data import DataLoader

    import robomimic.utils.file_utils as FileUtils
    import robomimic.utils.obs_utils as ObsUtils
    import robomimic.utils.train_utils as TrainUtils
    from robomimic.algo import algo_factory

    torch.set_num_threads(1)  # a shared machine: one core per run
    with h5py.File(hdf5, "r") as f:
        scale = json.loads(f["data"].attrs["fte_action_scale"])
    keys = scale["obs_keys"]
    cfg = _config(hdf5, keys, seed, batch, hidden, lr)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    ObsUtils.initialize_obs_utils_with_config(cfg)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=hdf5, all_obs_keys=keys)
    device = torch.device("cpu")
    model = algo_factory(algo_name="bc", config=cfg, obs_key_shapes=shape_meta["all_shapes"],
                         ac_dim=shape_meta["ac_dim"], device=device)
    trainset, _ = TrainUtils.load_data_for_training(cfg, obs_keys=keys)
    stats = trainset.get_obs_normalization_stats()
    g = torch.Generator()
    g.manual_seed(seed)
    loader = DataLoader(trainset, batch_size=batch, shuffle=True, num_workers=0, drop_last=True, generator=g)
    os.makedirs(out_dir, exist_ok=True)
    t0 = time.time()
    log = []
    done, epoch = 0, 1
    while done < steps:
        n = min(steps_per_epoch, steps - done)
        step_log = TrainUtils.run_epoch(model=model, data_loader=loader, epoch=epoch, num_steps=n)
        model.on_epoch_end(epoch)
        done += n
        log.append({"step": done, "loss": step_log.get("Loss", step_log.get("L2_Loss"))})
        epoch += 1
    wall = time.time() - t0
    TrainUtils.save_model(model=model, config=cfg, env_meta=ENV_META, shape_meta=shape_meta,
                          ckpt_path=os.path.join(out_dir, "model.pth"), obs_normalization_stats=stats)
    info = {"hdf5": os.path.abspath(hdf5), "seed": seed, "steps": steps, "batch_size": batch,
            "actor_layer_dims": list(hidden), "lr": lr, "obs_keys": keys, "action_scale": scale,
            "train_s": wall, "loss": log, "n_samples": len(trainset), "robomimic": _robomimic_version(),
            "torch": torch.__version__}
    with open(os.path.join(out_dir, "train.json"), "w") as f:
        json.dump(info, f, indent=1)
    return info


def _robomimic_version() -> str:
    import robomimic

    return getattr(robomimic, "__version__", "?")


class RobomimicPolicy:
    """A checkpoint written by :func:`train` as an ``fte policy-eval`` policy.

    Parameters
    ----------
    env : ignored (the ``cls(env, **kwargs)`` protocol; the bridge may pass None)
    ckpt : str
        The training folder (``model.pth`` + ``train.json``) or ``model.pth``.

    ``__call__(obs)`` takes the protocol's observation history (each key ``(n_obs_steps, D)``),
    feeds robomimic the last frame and returns one action ``(10,)`` in the dataset's layout
    (the inverse of the conversion's scaling).
    """

    n_obs_steps = 1
    n_action_steps = 1

    def __init__(self, env=None, ckpt: str = ""):
        import torch

        import robomimic.utils.file_utils as FileUtils

        torch.set_num_threads(1)
        d = ckpt if os.path.isdir(ckpt) else os.path.dirname(ckpt)
        path = os.path.join(ckpt, "model.pth") if os.path.isdir(ckpt) else ckpt
        with open(os.path.join(d, "train.json")) as f:
            info = json.load(f)
        self.keys = info["obs_keys"]
        self.mid = np.asarray(info["action_scale"]["mid"], np.float32)
        self.half = np.asarray(info["action_scale"]["half_span"], np.float32)
        self.policy, _ = FileUtils.policy_from_checkpoint(ckpt_path=path, device=torch.device("cpu"))

    def reset(self) -> None:
        self.policy.start_episode()

    def __call__(self, obs: dict) -> np.ndarray:
        ob = {k: np.asarray(obs[k], np.float32)[-1] for k in self.keys}
        a = np.asarray(self.policy(ob), np.float32)
        return (a * self.half + self.mid).astype(np.float32)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert")
    c.add_argument("zarr")
    c.add_argument("out")
    t = sub.add_parser("train")
    t.add_argument("hdf5")
    t.add_argument("out_dir")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--steps", type=int, default=10000)
    t.add_argument("--batch-size", type=int, default=100)
    t.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    t.add_argument("--lr", type=float, default=1e-4)
    a = p.parse_args(argv)
    if a.cmd == "convert":
        convert(a.zarr, a.out)
    else:
        info = train(a.hdf5, a.out_dir, a.seed, a.steps, a.batch_size, tuple(a.hidden), a.lr)
        print(json.dumps({k: info[k] for k in ("seed", "steps", "train_s", "n_samples")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
