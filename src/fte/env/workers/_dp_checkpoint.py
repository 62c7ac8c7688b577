"""A Diffusion Policy workspace checkpoint (``.ckpt``) as an fte policy, with the Diffusion Policy
code's own loading (this file runs in a policy worker: standard library, numpy and that code, never fte).

Loading is their ``eval.py`` / ``rollout/spot_rollout.py`` (the Spot fork's)::

    payload = torch.load(open(ckpt, "rb"), pickle_module=dill)
    cfg = payload["cfg"]
    workspace = hydra.utils.get_class(cfg._target_)(cfg, output_dir=...)
    workspace.load_payload(payload, exclude_keys=None, include_keys=None)
    policy = workspace.ema_model if cfg.training.use_ema else workspace.model
    policy.eval().to(device)

(two departures, neither changing the policy: the file is memory-mapped (``mmap=True``) and the
optimizer's state is left out of ``load_payload``: acting does not use it, and for the Spot yaml's
278 M-parameter policy it is half of the 4.5 GB file; peak memory 5.1 GB instead of 7.3 here).

Observations: what their ``SpotZarrImageDataset.__getitem__`` feeds training and their Spot
rollout feeds ``predict_action``, from fte's observation history (the keys of ``dataset.zarr``'s
``data/``, :mod:`fte.env.spaces`), see :func:`policy_observation`:

- a ``shape_meta.obs`` key of type ``rgb`` named ``K`` reads fte's ``rgb_K`` (the dataset's
  ``rgb_keys`` are zarr names without the ``rgb_`` prefix), ``(To, H, W, 3)`` uint8 -> resized to
  shape_meta's ``(H, W)`` with ``cv2.INTER_AREA`` when it differs (as the rollout's
  ``_resize_bgr``), ``float32 / 255``, moved to ``(To, 3, H, W)``; the channel order is left as
  the environment renders it (the task's ``output.channel_order``, the one its ``dataset.zarr``
  stores and the checkpoint was trained on: the examples and the Spot rollout both BGR) unless
  ``channel_order`` says the checkpoint saw the other one;
- a ``low_dim`` key ``K`` reads fte's ``lowdim_K`` (``lowdim_keys``), ``(To, D)`` float32;
- an exact fte key is used as is, and ``obs_map`` renames anything else.

``predict_action`` gets them as ``(1, To, ...)`` tensors and its ``action`` ``(1, Ta, A)`` is the
chunk; ``n_obs_steps`` / ``n_action_steps`` are the checkpoint's ``cfg.n_obs_steps`` /
``cfg.n_action_steps``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

__all__ = ["load", "DPCheckpointPolicy", "policy_observation", "obs_sources", "MissingPackage"]



def _torch_setup(torch, threads: int | None, seed: int | None):
    """Apply the adapters' ``threads`` and ``seed`` policy arguments; returns ``torch``."""
    if threads is not None:
        torch.set_num_threads(int(threads))
    if seed is not None:
        torch.manual_seed(int(seed))
    return torch

class MissingPackage(RuntimeError):
    """A package the checkpoint needs is not importable here (the worker reports it in one line)."""

    one_line = True


def obs_sources(shape_meta_obs: dict, available, obs_map: dict | None = None) -> dict:
    """Which fte observation key feeds each of the checkpoint's ``shape_meta.obs`` keys.

    Parameters
    ----------
    shape_meta_obs : dict key -> {"shape": [...], "type": "rgb" | "low_dim"}
        The checkpoint's ``cfg.policy.shape_meta.obs`` (plain dicts).
    available : iterable of str
        The environment's observation keys (``rgb_images_0``, ``lowdim_ee_states``, ...).
    obs_map : dict policy key -> fte key, optional
        Explicit sources; the rest follow the dataset's naming (``rgb_K`` / ``lowdim_K``) or match exactly.

    Returns
    -------
    dict policy key -> fte key

    Raises
    ------
    KeyError
        A key with no source, naming what the environment has.
    """
    avail = set(available)
    obs_map = dict(obs_map or {})
    out, missing = {}, []
    for key, attr in shape_meta_obs.items():
        kind = attr.get("type", "low_dim")
        cands = [obs_map[key]] if key in obs_map else [("rgb_" if kind == "rgb" else "lowdim_") + key, key]
        src = next((c for c in cands if c in avail), None)
        if src is None:
            missing.append(f"{key} ({kind}, looked for {' or '.join(cands)})")
        else:
            out[key] = src
    if missing:
        raise KeyError(f"the checkpoint's shape_meta.obs keys {', '.join(missing)} have no source among the "
                       f"environment's observations {sorted(avail)} (render the cameras, or map them with "
                       "--policy-arg obs_map='{\"KEY\": \"fte_key\"}')")
    return out


def _resize(frames: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    # their rollout's _resize_bgr: cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
    try:
        import cv2
    except ImportError:
        raise MissingPackage(f"the checkpoint's images are {hw[0]}x{hw[1]}, the environment's "
                             f"{frames.shape[1]}x{frames.shape[2]}: resizing needs opencv (cv2), not importable in "
                             f"{sys.executable}") from None
    return np.stack([cv2.resize(f, (hw[1], hw[0]), interpolation=cv2.INTER_AREA) for f in frames])


def policy_observation(obs: dict, shape_meta_obs: dict, sources: dict, *, flip_channels: bool = False) -> dict:
    """fte's observation history as the checkpoint's policy reads it (numpy, no batch axis).

    Parameters
    ----------
    obs : dict fte key -> array
        Stacked over the history, oldest first: ``rgb_*`` ``(To, H, W, 3)`` uint8,
        ``lowdim_*`` ``(To, D)``.
    shape_meta_obs : dict
        The checkpoint's ``shape_meta.obs``: images ``[3, H, W]``, low-dim ``[D]``.
    sources : dict policy key -> fte key
        From :func:`obs_sources`.
    flip_channels : bool
        Reverse the image channels (the checkpoint saw the other channel order).

    Returns
    -------
    dict policy key -> float32 array: images ``(To, 3, H, W)`` in [0, 1], low-dim ``(To, D)``

    Raises
    ------
    ValueError
        An array whose shape is not what shape_meta says.
    """
    out = {}
    for key, attr in shape_meta_obs.items():
        x = np.asarray(obs[sources[key]])
        shape = tuple(int(s) for s in attr["shape"])
        if attr.get("type", "low_dim") == "rgb":
            if x.ndim != 4 or x.shape[-1] != 3 or len(shape) != 3 or shape[0] != 3:
                raise ValueError(f"{sources[key]}: expected (To, H, W, 3) images for shape_meta {key} {list(shape)}, "
                                 f"got {x.shape}")
            if flip_channels:
                x = x[..., ::-1]
            if x.shape[1:3] != shape[1:]:
                x = _resize(np.ascontiguousarray(x), shape[1:])
            # SpotZarrImageDataset: astype(float32) / 255, moveaxis(-1, 1)
            out[key] = np.ascontiguousarray(np.moveaxis(x.astype(np.float32) / 255.0, -1, 1))
        else:
            if x.ndim != 2 or x.shape[1:] != shape:
                raise ValueError(f"{sources[key]}: expected (To, {', '.join(map(str, shape))}) for shape_meta {key}, "
                                 f"got {x.shape}")
            out[key] = x.astype(np.float32)
    return out


def _imports(dp_code):
    if dp_code is not None:
        p = str(Path(dp_code).expanduser().resolve())
        if not (Path(p) / "diffusion_policy").is_dir():
            raise MissingPackage(f"dp_code={dp_code}: no diffusion_policy/ package in that folder")
        if p not in sys.path:
            sys.path.insert(0, p)
    try:
        import dill
        import hydra
        import torch
        from omegaconf import OmegaConf
        import diffusion_policy  # noqa: F401
    except ImportError as e:
        raise MissingPackage(f"a Diffusion Policy checkpoint needs torch, dill, hydra, omegaconf and the "
                             f"diffusion_policy code in {sys.executable}: {e} (a checkout of their code: "
                             "--policy-arg dp_code=/path/to/checkout)") from None
    # as their train.py / eval configs: the yaml's ${eval:...} resolver
    OmegaConf.register_new_resolver("eval", eval, replace=True)
    return torch, dill, hydra, OmegaConf


class DPCheckpointPolicy:
    """A Diffusion Policy workspace checkpoint's policy (EMA when the run used one).

    Parameters
    ----------
    path : path
        The ``.ckpt`` their ``save_checkpoint`` wrote.
    env_info : dict
        The environment (:func:`fte.env.remote.env_info`).
    device : str
        Torch device (default ``cpu``).
    num_inference_steps : int, optional
        Diffusion sampling steps (their rollout's ``--num-inference-steps``; default the checkpoint's).
    channel_order : {"rgb", "bgr"}, optional
        The image channel order the checkpoint was trained on (default: the environment's).
    obs_map : dict policy key -> fte key, optional
        Sources of shape_meta keys that do not follow the dataset's naming.
    dp_code : path, optional
        A checkout of the Diffusion Policy code, when it is not installed.
    threads : int, optional
        ``torch.set_num_threads``.
    seed : int, optional
        ``torch.manual_seed`` at load (the sampling noise).

    Attributes
    ----------
    n_obs_steps, n_action_steps : int
    cfg : the checkpoint's config; policy : its torch module; n_params : int
    """

    def __init__(self, path, env_info: dict, device: str = "cpu", num_inference_steps: int | None = None,
                 channel_order: str | None = None, obs_map: dict | None = None, dp_code=None,
                 threads: int | None = None, seed: int | None = None):
        torch, dill, hydra, OmegaConf = _imports(dp_code)
        self._torch = _torch_setup(torch, threads, seed)
        path = Path(path)
        # their eval.py: torch.load(open(ckpt, "rb"), pickle_module=dill); memory-mapped here, so
        # that the optimizer's half of the file (not loaded below) is never read
        try:
            payload = torch.load(str(path), pickle_module=dill, map_location="cpu", weights_only=False, mmap=True)
        except RuntimeError:  # a legacy (not zip) torch file cannot be mapped
            with open(path, "rb") as f:
                payload = torch.load(f, pickle_module=dill, map_location="cpu", weights_only=False)
        cfg = payload["cfg"]
        cls = hydra.utils.get_class(cfg._target_)
        ws = cls(cfg, output_dir=str(path.parent))
        ws.load_payload(payload, exclude_keys=("optimizer",), include_keys=None)
        del payload
        policy = ws.ema_model if cfg.training.use_ema else ws.model
        self.device = torch.device(device)
        policy.eval().to(self.device)
        if num_inference_steps is not None:
            policy.num_inference_steps = int(num_inference_steps)
        self.cfg, self.policy = cfg, policy
        self.n_params = int(sum(p.numel() for p in policy.parameters()))
        self.n_obs_steps = int(cfg.n_obs_steps)
        self.n_action_steps = int(cfg.n_action_steps)

        sm = cfg.policy.shape_meta if "shape_meta" in cfg.policy else cfg.task.shape_meta
        sm = OmegaConf.to_container(sm, resolve=True)
        self.shape_meta_obs = sm["obs"]
        adim = int(np.prod(sm["action"]["shape"]))
        if adim != int(env_info["action_dim"]):
            raise ValueError(f"{path}: the checkpoint's actions have {adim} values, the environment's "
                             f"{env_info['action_dim']}")
        self.sources = obs_sources(self.shape_meta_obs, env_info["observation"], obs_map)
        env_order = env_info.get("channel_order", "rgb")
        if channel_order not in (None, "rgb", "bgr"):
            raise ValueError(f"channel_order: expected rgb or bgr, got {channel_order!r}")
        self.flip_channels = channel_order is not None and channel_order != env_order
        del ws

    def reset(self) -> None:
        if hasattr(self.policy, "reset"):
            self.policy.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        torch = self._torch
        x = policy_observation(obs, self.shape_meta_obs, self.sources, flip_channels=self.flip_channels)
        with torch.no_grad():
            batch = {k: torch.from_numpy(v).unsqueeze(0).to(self.device) for k, v in x.items()}
            act = self.policy.predict_action(batch)["action"][0]
        return act.detach().to("cpu").numpy().astype(np.float32)


def load(path, env_info: dict, **kwargs) -> DPCheckpointPolicy:
    """The policy of the checkpoint at ``path`` (keyword arguments: :class:`DPCheckpointPolicy`)."""
    return DPCheckpointPolicy(path, env_info, **kwargs)
