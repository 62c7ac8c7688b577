"""robomimic's BC policy on an fte dataset (low-dimensional, or with images): conversion, training, serving.

Runs in a venv of its own with robomimic (``benchmarks/requirements-policy.txt``; robomimic pins
numpy < 2, fte needs numpy >= 2, so fte is never imported here). Driven by
``benchmarks/bench_policy.py``; every subcommand also works by hand:

``convert ZARR OUT.hdf5``
    fte's ``dataset.zarr`` (the control-rate dataset ``fte policy-eval``'s observations are rows
    of; ``demos.h5`` is at the expert's full rate, not the environment's) to robomimic's hdf5
    layout: ``data/demo_<i>/obs/<key>``, ``next_obs/<key>``, ``actions``, ``rewards``, ``dones``,
    ``num_samples``, and ``data.attrs["env_args"]`` (what
    ``robomimic.utils.file_utils.get_env_metadata_from_dataset`` reads). robomimic's BC actor ends
    in a tanh, so the targets are stored min-max scaled to [-1, 1] per dimension (as Diffusion
    Policy normalises them); the scale, the observations' normalisation and the settings are kept
    in ``data.attrs["fte_action_scale"]`` (and the training's ``train.json``).
``train HDF5 OUT_DIR --seed S --steps N``
    robomimic BC (``config_factory("bc")``, ``algo_factory``, ``SequenceDataset``,
    ``TrainUtils.run_epoch``, ``TrainUtils.save_model``: robomimic's own training step, the
    ``scripts/train.py`` loop without its env rollouts; ``--arch mlp`` BC-MLP, ``--arch rnn``
    BC-RNN), on the observations the conversion z-scored; writes ``OUT_DIR/model.pth`` and ``OUT_DIR/train.json``.
``policy``: :class:`RobomimicPolicy`
    the trained checkpoint as an ``fte policy-eval`` policy (``module:callable`` protocol),
    loaded with ``FileUtils.policy_from_checkpoint``; served to the environment through fte's
    policy-worker bridge.

The policy (the same for every method's data; settings in :func:`convert`, :func:`train`):

- inputs: every low-dimensional key of the dataset (``lowdim_ee_states``,
  ``lowdim_joint_states``, ``lowdim_object_<name>``) at the current and the previous control step
  (Diffusion Policy's ``n_obs_steps = 2``, given to the MLP as ``<key>_prev1`` inputs), z-scored
  with a floor on the spread (``STD_FLOOR``), and the control step since the episode's start
  (``step``; the policy counts the steps it has executed);
- with images (``convert --keys lowdim_ee_states lowdim_joint_states rgb_``, bench_policy's
  ``--obs image``): each camera's current frame as robomimic's ``rgb`` modality (uint8 HWC in
  the file, in its channel order; robomimic's own scaling to CHW in [0, 1]), encoded per camera by
  ShallowConv + spatial softmax (``train --encoder resnet18`` for robomimic's default ResNet-18,
  untrained weights: nothing is downloaded); the low-dimensional keys as above;
- outputs: a chunk of 8 end-effector targets (Diffusion Policy's ``n_action_steps = 8``, one
  80-wide output), each the absolute ``[pos, rot6d, gripper]`` the corresponding stored action
  leads to; :class:`RobomimicPolicy` turns them into the dataset's delta actions from the
  observed pose (``_deltas``; exact on the data to 5e-8). Why absolute and why the step input:
  with delta targets, with one frame, or without the floor, the BC-MLP trained here left
  write-a's board within 30-40 steps (writing error 0.93-0.98 on 10 held-out boards, against
  0.60 with all three; see the README's Policy-level comparison).
  ``n_action_steps`` (a policy argument) re-plans more often; 2 instead of 8 made write-a
  worse (writing error 0.81 against 0.58, 50 boards).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import sys
import time

import numpy as np

#: Smallest spread an observation entry is normalised by (its units: m, rad, quaternion, open fraction).
STD_FLOOR = 0.01
ENV_META = {"env_name": "fte", "type": 1, "env_kwargs": {}}  # robomimic needs one; never built here


def _zarr_episodes(path: str, prefixes=("lowdim_",)):
    """The dataset's keys that start with one of ``prefixes``: low-dimensional ones as float32,
    camera images (``rgb_*``, (T, H, W, 3) uint8 in the file's channel order) as stored."""
    import zarr

    z = zarr.open(path, mode="r")
    keys = sorted(k for k in z["data"].array_keys() if k.startswith(tuple(prefixes)))
    ends = np.asarray(z["meta/episode_ends"][:])
    data = {k: np.asarray(z["data"][k][:], dtype=np.uint8 if _is_image(k) else np.float32) for k in keys}
    act = np.asarray(z["data/action"][:], dtype=np.float32)
    return keys, ends, data, act


def _is_image(key: str) -> bool:
    return key.startswith("rgb_")


def _shift(x: np.ndarray, j: int) -> np.ndarray:
    """``x`` delayed by ``j`` rows, the first row repeated (as the environment's history starts)."""
    return np.concatenate([np.repeat(x[:1], j, axis=0), x[:len(x) - j]]) if j else x


def _chunks(x: np.ndarray, k: int) -> np.ndarray:
    """(T, A) -> (T, k * A): row t holds actions t .. t+k-1, the last row repeated past the end
    (the stored last row is the layout's zero motion)."""
    pad = np.concatenate([x, np.repeat(x[-1:], k - 1, axis=0)])
    return np.concatenate([pad[j:j + len(x)] for j in range(k)], axis=1)


def convert(zarr_path: str, out: str, n_obs: int = 2, chunk: int = 8, prefixes=("lowdim_",),
            target: str = "absolute", phase: bool = True) -> dict:
    """fte dataset.zarr -> robomimic hdf5 (see the module docstring). Returns the action scale.

    ``n_obs`` frames per observation (the current one and ``n_obs - 1`` earlier ones, as keys
    ``<key>_prev<j>``) and ``chunk`` actions per label (``actions`` (T, chunk x 10)): robomimic's
    BC-MLP maps one observation to one action vector, so Diffusion Policy's 2-frame history and
    8-action chunk are given to it as wider inputs and outputs.

    ``target``: ``delta``, the stored actions; ``absolute``, the end-effector state each stored
    action leads to (``lowdim_ee_states`` of the next sample: position, rot6d, gripper), which
    :class:`RobomimicPolicy` turns back into the layout's delta actions from the observed pose.
    A delta policy's small errors integrate (as the noisy replay's do: 3 mm per step leaves
    write-a's pen off the board, README); an absolute one is pulled back to the data's poses."""
    import h5py
    import zarr

    keys, ends, data, act = _zarr_episodes(zarr_path, prefixes)
    if target == "absolute":
        ee = np.asarray(zarr.open(zarr_path, mode="r")["data/lowdim_ee_states"][:], dtype=np.float32)
        st = np.concatenate([[0], ends[:-1]])
        act = np.concatenate([np.concatenate([ee[a + 1:b], ee[b - 1:b]]) for a, b in zip(st, ends)])
    elif target != "delta":
        raise ValueError(f"target: expected 'absolute' or 'delta', got {target!r}")
    if phase:  # the control step since the episode's start (the policy counts its own steps)
        st = np.concatenate([[0], ends[:-1]])
        data["step"] = np.concatenate([np.arange(b - a, dtype=np.float32) for a, b in zip(st, ends)])[:, None]
        keys = keys + ["step"]
    lo, hi = act.min(0), act.max(0)
    span = np.where(hi - lo > 1e-9, hi - lo, 1.0)  # a constant dimension (a never-used gripper)
    mid = np.where(hi - lo > 1e-9, (hi + lo) / 2, lo)
    scaled = (act - mid) / (span / 2)
    # Observations are stored z-scored, with the spread floored at STD_FLOOR: an entry that the
    # data holds (nearly) constant, like the board's height and tilt, must not become a huge input
    # when the environment moves it a little (the physics twin's board sinks 0.5 mm and tilts
    # under the pen, which the datasets' kinematic board never does). Done here, not by
    # robomimic's hdf5_normalize_obs: 0.3.0's breaks on sequences ("shape mismatch").
    norm = {}
    for k in keys:
        if _is_image(k):  # robomimic scales images itself (uint8 HWC -> float CHW in [0, 1])
            continue
        m, sd = data[k].mean(0), data[k].std(0)
        norm[k] = {"mean": m.tolist(), "std": np.maximum(sd, STD_FLOOR if k != "step" else 1.0).tolist()}
        data[k] = ((data[k] - m) / np.asarray(norm[k]["std"], np.float32)).astype(np.float32)
    tmp = out + ".tmp"
    with h5py.File(tmp, "w") as f:
        g = f.create_group("data")
        starts = np.concatenate([[0], ends[:-1]])
        total = 0
        for i, (a, b) in enumerate(zip(starts, ends)):
            d = g.create_group(f"demo_{i}")
            n = int(b - a)
            for k in keys:
                for j in range(_frames(k, n_obs)):
                    x = _shift(data[k][a:b], j)
                    name = k if j == 0 else f"{k}_prev{j}"
                    d.create_dataset(f"obs/{name}", data=x)
                    d.create_dataset(f"next_obs/{name}", data=np.concatenate([x[1:], x[-1:]]))
            d.create_dataset("actions", data=_chunks(scaled[a:b], chunk).astype(np.float32))
            r = np.zeros(n, np.float32)
            r[-1] = 1
            d.create_dataset("rewards", data=r)
            d.create_dataset("dones", data=r.astype(np.int64))
            d.attrs["num_samples"] = n
            total += n
        g.attrs["total"] = total
        g.attrs["env_args"] = json.dumps(ENV_META)
        model_keys = [k if j == 0 else f"{k}_prev{j}" for k in keys for j in range(_frames(k, n_obs))]
        scale = {"mid": mid.tolist(), "half_span": (span / 2).tolist(), "obs_keys": model_keys, "base_keys": keys,
                 "obs_norm": norm, "n_obs": n_obs, "chunk": chunk, "target": target, "phase": phase}
        g.attrs["fte_action_scale"] = json.dumps(scale)
        g.attrs["fte_source"] = os.path.abspath(zarr_path)
    os.replace(tmp, out)
    return scale


def _frames(key: str, n_obs: int) -> int:
    """Frames of ``key`` the policy sees: images and the step counter only the current one (an
    image encoder per earlier frame would double the CPU training cost)."""
    return 1 if key == "step" or _is_image(key) else n_obs


def _config(hdf5: str, keys: list, seed: int, batch: int, hidden: tuple, lr: float, arch: str = "mlp",
            horizon: int = 10, encoder: str = "shallow", cuda: bool = False):
    from robomimic.config import config_factory

    c = config_factory("bc")
    with c.unlocked():
        c.train.data = hdf5
        c.train.seed = seed
        c.train.batch_size = batch
        c.train.num_data_workers = 0
        c.train.hdf5_cache_mode = "all"
        c.train.hdf5_normalize_obs = False  # done by convert()
        c.train.frame_stack = 1
        c.train.seq_length = 1
        c.train.cuda = bool(cuda)
        c.experiment.rollout.enabled = False
        c.experiment.validate = False
        c.experiment.logging.log_tb = False
        c.observation.modalities.obs.low_dim = [k for k in keys if not _is_image(k)]
        c.observation.modalities.obs.rgb = [k for k in keys if _is_image(k)]
        if c.observation.modalities.obs.rgb:
            # encoder "shallow", CPU-sized: robomimic's ShallowConv (4 conv layers) with its spatial
            # softmax (32 keypoints) and a 64-wide projection per camera; "resnet18": robomimic's
            # default image encoder (ResNet-18 trunk, 11 M parameters per camera; for a GPU).
            enc = c.observation.encoder.rgb
            if encoder == "resnet18":
                enc.core_kwargs.backbone_class = "ResNet18Conv"
                enc.core_kwargs.backbone_kwargs = {"pretrained": False, "input_coord_conv": False}
            elif encoder == "shallow":
                enc.core_kwargs.backbone_class = "ShallowConv"
                enc.core_kwargs.backbone_kwargs = {"output_channel": 32}
            else:
                raise ValueError(f"encoder: expected 'shallow' or 'resnet18', got {encoder!r}")
            enc.core_kwargs.pool_class = "SpatialSoftmax"
            enc.core_kwargs.pool_kwargs = {"num_kp": 32, "learnable_temperature": False, "temperature": 1.0,
                                           "noise_std": 0.0}
            enc.core_kwargs.feature_dimension = 64
            c.train.hdf5_cache_mode = "low_dim"  # images read per batch: all of them would not fit
        if arch == "rnn":  # robomimic's BC-RNN (its low-dim configs: LSTM 2 x hidden, no MLP after it)
            c.train.seq_length = horizon
            c.algo.rnn.enabled = True
            c.algo.rnn.horizon = horizon
            c.algo.rnn.hidden_dim = int(hidden[0])
            c.algo.rnn.num_layers = len(hidden)
            c.algo.actor_layer_dims = ()
        else:
            c.algo.actor_layer_dims = tuple(hidden)
        c.algo.optim_params.policy.learning_rate.initial = lr
    return c


def train(hdf5: str, out_dir: str, seed: int, steps: int, batch: int = 100, hidden=(256, 256),
          lr: float = 1e-4, steps_per_epoch: int = 500, arch: str = "mlp", horizon: int = 10,
          encoder: str = "shallow", cuda: bool = False) -> dict:
    """robomimic BC on ``hdf5``; writes ``out_dir/model.pth`` and ``out_dir/train.json``.
    ``encoder`` (datasets with images): see :func:`_config`; ``cuda``: train on the GPU."""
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
    cfg = _config(hdf5, keys, seed, batch, hidden, lr, arch, horizon, encoder, cuda)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    ObsUtils.initialize_obs_utils_with_config(cfg)
    shape_meta = FileUtils.get_shape_metadata_from_dataset(dataset_path=hdf5, all_obs_keys=keys)
    if cuda and not torch.cuda.is_available():
        raise SystemExit("--cuda: torch sees no CUDA device")
    device = torch.device("cuda" if cuda else "cpu")
    model = algo_factory(algo_name="bc", config=cfg, obs_key_shapes=shape_meta["all_shapes"],
                         ac_dim=shape_meta["ac_dim"], device=device)
    trainset, _ = TrainUtils.load_data_for_training(cfg, obs_keys=keys)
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
                          ckpt_path=os.path.join(out_dir, "model.pth"))
    info = {"hdf5": os.path.abspath(hdf5), "seed": seed, "steps": steps, "batch_size": batch,
            "arch": arch, "horizon": horizon if arch == "rnn" else None, "encoder": encoder if any(
                _is_image(k) for k in keys) else None, "device": str(device), "hidden": list(hidden), "lr": lr, "obs_keys": keys, "action_scale": scale,
            "train_s": wall, "loss": log, "n_samples": len(trainset), "robomimic": _robomimic_version(),
            "torch": torch.__version__}
    with open(os.path.join(out_dir, "train.json"), "w") as f:
        json.dump(info, f, indent=1)
    return info


def _robomimic_version() -> str:
    import robomimic

    return getattr(robomimic, "__version__", "?")


def _rot6d_to_matrix(x: np.ndarray, layout: str) -> np.ndarray:
    """(N, 6) -> (N, 3, 3) by Gram-Schmidt; ``columns``: the first two columns of R, ``rows``: rows."""
    a, b = x[:, :3], x[:, 3:6]
    e1 = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b - (e1 * b).sum(1, keepdims=True) * e1
    e2 = b / np.linalg.norm(b, axis=1, keepdims=True)
    m = np.stack([e1, e2, np.cross(e1, e2)], axis=2)  # columns e1, e2, e3
    return m if layout == "columns" else np.transpose(m, (0, 2, 1))


def _matrix_to_rot6d(m: np.ndarray, layout: str) -> np.ndarray:
    if layout == "columns":
        return np.concatenate([m[:, :, 0], m[:, :, 1]], axis=1)
    return np.concatenate([m[:, 0, :], m[:, 1, :]], axis=1)


def _deltas(state: np.ndarray, targets: np.ndarray, layout: str) -> np.ndarray:
    """Absolute end-effector targets (k, 10) -> the delta layout's actions from ``state`` (10,):
    ``[p_{j+1} - p_j, rot6d(R_j^T R_{j+1}), g_{j+1}]`` with the observed pose as step 0."""
    p = np.concatenate([state[None, :3], targets[:, :3]])
    r = _rot6d_to_matrix(np.concatenate([state[None, 3:9], targets[:, 3:9]]), layout)
    rel = np.einsum("nji,njk->nik", r[:-1], r[1:])  # R_j^T R_{j+1}
    return np.concatenate([p[1:] - p[:-1], _matrix_to_rot6d(rel, layout), targets[:, 9:10]], axis=1)


class RobomimicPolicy:
    """A checkpoint written by :func:`train` as an ``fte policy-eval`` policy.

    Parameters
    ----------
    env : ignored (the ``cls(env, **kwargs)`` protocol; the bridge may pass None)
    ckpt : str
        The training folder (``model.pth`` + ``train.json``) or ``model.pth``.
    n_action_steps : int, optional
        How many of each predicted chunk's actions the environment executes before it asks
        again (default: the whole chunk, as trained). Fewer re-plans more often from the
        observed state: the chunk's later targets are the least accurate.

    ``__call__(obs)`` takes the protocol's observation history (each key ``(n_obs_steps, D)``),
    feeds robomimic the last frame and returns one action ``(10,)`` in the dataset's layout
    (the conversion's observation normalisation, and the inverse of its action scaling).
    """

    def __init__(self, env=None, ckpt: str = "", n_action_steps: int | str | None = None):
        import torch

        import robomimic.utils.file_utils as FileUtils

        torch.set_num_threads(1)
        d = ckpt if os.path.isdir(ckpt) else os.path.dirname(ckpt)
        path = os.path.join(ckpt, "model.pth") if os.path.isdir(ckpt) else ckpt
        with open(os.path.join(d, "train.json")) as f:
            info = json.load(f)
        sc = info["action_scale"]
        self.keys = [k for k in sc["base_keys"] if k != "step" and not _is_image(k)]
        self.image_keys = [k for k in sc["base_keys"] if _is_image(k)]
        self.phase = bool(sc.get("phase", False))
        self._step = 0
        self.n_obs_steps, self.chunk = int(sc["n_obs"]), int(sc["chunk"])
        self.n_action_steps = int(n_action_steps) if n_action_steps not in (None, "") else self.chunk
        if not 1 <= self.n_action_steps <= self.chunk:
            raise ValueError(f"n_action_steps: expected 1 .. {self.chunk} (the trained chunk), got {n_action_steps!r}")
        self.target = sc.get("target", "delta")
        info_env = env if isinstance(env, dict) else {}
        self.rot6d = info_env.get("rot6d", "columns")
        if self.target == "absolute" and info_env.get("action", "delta") != "delta":
            self.target = "absolute-passthrough"  # the environment takes absolute actions itself
        self.mid = np.asarray(info["action_scale"]["mid"], np.float32)
        self.half = np.asarray(info["action_scale"]["half_span"], np.float32)
        norm = info["action_scale"]["obs_norm"]
        self.norm = {k: (np.asarray(v["mean"], np.float32), np.asarray(v["std"], np.float32)) for k, v in norm.items()}
        self.policy, _ = FileUtils.policy_from_checkpoint(ckpt_path=path, device=torch.device("cpu"))
        import robomimic.utils.obs_utils as ObsUtils  # initialised from the checkpoint's config just above

        self._process = ObsUtils.process_obs

    def reset(self) -> None:
        self.policy.start_episode()
        self._step = 0

    def __call__(self, obs: dict) -> np.ndarray:
        ob = {}
        for k in self.keys:
            h = (np.asarray(obs[k], np.float32) - self.norm[k][0]) / self.norm[k][1]  # (n_obs_steps, D), oldest first
            for j in range(self.n_obs_steps):
                ob[k if j == 0 else f"{k}_prev{j}"] = h[max(len(h) - 1 - j, 0)]
        for k in self.image_keys:  # the current frame, through robomimic's own rgb processing (HWC uint8 -> CHW [0, 1])
            ob[k] = self._process(np.asarray(obs[k])[-1], obs_key=k)
        if self.phase:
            m, sd = self.norm["step"]
            ob["step"] = (np.array([self._step], np.float32) - m) / sd
            self._step += self.n_action_steps  # the protocol executes the chunk's first n_action_steps
        a = (np.asarray(self.policy(ob), np.float32).reshape(self.chunk, -1) * self.half + self.mid)
        if self.target == "absolute":
            a = _deltas(np.asarray(obs["lowdim_ee_states"], np.float64)[-1], a.astype(np.float64), self.rot6d)
        return a.astype(np.float32)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("convert")
    c.add_argument("zarr")
    c.add_argument("out")
    c.add_argument("--n-obs", type=int, default=2, help="observation frames per decision")
    c.add_argument("--chunk", type=int, default=8, help="actions per prediction")
    c.add_argument("--keys", nargs="+", default=["lowdim_"], help="observation keys (prefixes) the policy sees")
    c.add_argument("--target", choices=("absolute", "delta"), default="absolute",
                   help="what the policy predicts (see convert())")
    c.add_argument("--no-phase", action="store_true", help="no control-step input")
    t = sub.add_parser("train")
    t.add_argument("hdf5")
    t.add_argument("out_dir")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--steps", type=int, default=10000)
    t.add_argument("--batch-size", type=int, default=100)
    t.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    t.add_argument("--lr", type=float, default=1e-4)
    t.add_argument("--arch", choices=("mlp", "rnn"), default="mlp", help="BC-MLP or BC-RNN (LSTM)")
    t.add_argument("--horizon", type=int, default=10, help="BC-RNN: sequence length and hidden-state reset period")
    t.add_argument("--encoder", choices=("shallow", "resnet18"), default="shallow",
                   help="image encoder per camera (datasets with rgb_ keys)")
    t.add_argument("--cuda", action="store_true", help="train on the GPU")
    a = p.parse_args(argv)
    if a.cmd == "convert":
        convert(a.zarr, a.out, a.n_obs, a.chunk, tuple(a.keys), a.target, not a.no_phase)
    else:
        info = train(a.hdf5, a.out_dir, a.seed, a.steps, a.batch_size, tuple(a.hidden), a.lr, arch=a.arch,
                     horizon=a.horizon, encoder=a.encoder, cuda=a.cuda)
        print(json.dumps({k: info[k] for k in ("seed", "steps", "train_s", "n_samples")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
