"""A LeRobot pretrained-policy folder (``config.json``, ``model.safetensors`` and, from lerobot
0.4 on, ``policy_preprocessor.json`` / ``policy_postprocessor.json``) as an fte policy, with
lerobot's own API (this file runs in a policy worker: standard library, numpy and lerobot, never fte).

Loading and acting are lerobot's evaluation loop (``lerobot_eval.py``'s ``rollout``):
``PreTrainedConfig.from_pretrained(folder)``, ``get_policy_class(cfg.type).from_pretrained(folder)``,
``make_pre_post_processors(cfg, pretrained_path=folder)`` (normalisation with the training
dataset's stats, device), then per control step ``postprocessor(policy.select_action(
preprocessor(observation)))``. ``select_action`` keeps lerobot's own observation and action
queues (``n_obs_steps``, ``n_action_steps``, ACT's temporal ensembling), so this policy asks fte
for one observation (``n_obs_steps = 1``) and answers one action per call (``n_action_steps =
1``); ``reset()`` clears lerobot's queues at each episode.

Observations: the policy's ``input_features`` named as fte's LeRobot export writes them
(:mod:`fte.io.lerobot`), from fte's observation (:mod:`fte.env.spaces`), see :func:`features_observation`:

- ``observation.state`` <- ``lowdim_ee_states`` (10);
- ``observation.state.joint_position`` <- ``lowdim_joint_states``;
- ``observation.environment_state`` <- the ``lowdim_object_<name>`` of every object, in the
  environment's ``object_names`` order (7 each);
- ``observation.images.<camera>`` <- ``rgb_<key>`` of the task's camera of that name (or of
  that dataset key): ``(H, W, 3)`` uint8 -> float32 ``(3, H, W)`` in [0, 1], in RGB (LeRobot's
  videos are RGB; fte's environment renders in the task's ``output.channel_order``, reversed
  here when that is BGR), resized (``cv2.INTER_AREA``) when the feature's size differs;
- ``obs_map`` names the source of anything else.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from _dp_checkpoint import MissingPackage, _resize, _torch_setup

__all__ = ["load", "LeRobotFolderPolicy", "feature_sources", "features_observation", "MissingPackage"]

#: fte's LeRobot export: feature -> environment key (:mod:`fte.io.lerobot`).
STATE_SOURCES = {"observation.state": "lowdim_ee_states", "observation.state.joint_position": "lowdim_joint_states"}
OBJECTS_FEATURE = "observation.environment_state"
IMAGE_PREFIX = "observation.images."


def feature_sources(input_features: dict, env_info: dict, obs_map: dict | None = None) -> dict:
    """Which fte observation key(s) feed each of the policy's ``input_features``.

    Parameters
    ----------
    input_features : dict key -> {"type": "STATE" | "VISUAL" | "ENV", "shape": [...]}
        The policy config's ``input_features`` (plain dicts).
    env_info : dict
        The environment (:func:`fte.env.remote.env_info`): ``observation``, ``camera_names``,
        ``object_names``.
    obs_map : dict feature -> fte key, optional

    Returns
    -------
    dict feature -> list of fte keys (concatenated in that order)

    Raises
    ------
    KeyError
        A feature with no source, naming what the environment has.
    """
    avail = set(env_info["observation"])
    by_name = {name: f"rgb_{key}" for key, name in (env_info.get("camera_names") or {}).items()}
    obs_map = dict(obs_map or {})
    out, missing = {}, []
    for feat in input_features:
        if feat in obs_map:
            src = [obs_map[feat]]
        elif feat in STATE_SOURCES:
            src = [STATE_SOURCES[feat]]
        elif feat == OBJECTS_FEATURE:
            src = [f"lowdim_object_{n}" for n in env_info.get("object_names", [])] or ["lowdim_object_*"]
        elif feat.startswith(IMAGE_PREFIX):
            cam = feat[len(IMAGE_PREFIX):]
            src = [by_name.get(cam, f"rgb_{cam}")]
        else:
            src = [feat]
        if all(s in avail for s in src):
            out[feat] = src
        else:
            missing.append(f"{feat} (looked for {', '.join(s for s in src if s not in avail)})")
    if missing:
        raise KeyError(f"the policy's input features {'; '.join(missing)} have no source among the environment's "
                       f"observations {sorted(avail)} (render the cameras, or map them with "
                       "--policy-arg obs_map='{\"FEATURE\": \"fte_key\"}')")
    return out


def features_observation(obs: dict, input_features: dict, sources: dict, *, to_rgb: bool) -> dict:
    """One fte observation (the latest of the history) as the policy's input features (numpy, no batch axis).

    Parameters
    ----------
    obs : dict fte key -> array
        One step: ``rgb_*`` ``(H, W, 3)`` uint8, ``lowdim_*`` ``(D,)``.
    input_features : dict
        As :func:`feature_sources`; images ``[3, H, W]``.
    sources : dict feature -> list of fte keys
    to_rgb : bool
        Reverse the channels (the environment renders BGR).

    Returns
    -------
    dict feature -> float32: images ``(3, H, W)`` in [0, 1], the others ``(D,)``

    Raises
    ------
    ValueError
        A size that is not the feature's.
    """
    out = {}
    for feat, spec in input_features.items():
        shape = tuple(int(s) for s in spec["shape"])
        if spec.get("type") == "VISUAL":
            (src,) = sources[feat]
            x = np.asarray(obs[src])
            if x.ndim != 3 or x.shape[-1] != 3 or len(shape) != 3 or shape[0] != 3:
                raise ValueError(f"{src}: expected (H, W, 3) images for {feat} {list(shape)}, got {x.shape}")
            if to_rgb:
                x = x[..., ::-1]
            if x.shape[:2] != shape[1:]:
                x = _resize(np.ascontiguousarray(x)[None], shape[1:])[0]
            out[feat] = np.ascontiguousarray(np.moveaxis(x.astype(np.float32) / 255.0, -1, 0))
        else:
            x = np.concatenate([np.asarray(obs[s], dtype=np.float32).reshape(-1) for s in sources[feat]])
            if x.shape != shape:
                raise ValueError(f"{feat}: the environment gives {x.shape[0]} values ({' + '.join(sources[feat])}), "
                                 f"the policy expects {list(shape)}")
            out[feat] = x
    return out


def _imports():
    try:
        import torch
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    except ImportError as e:
        raise MissingPackage(f"a LeRobot policy folder needs lerobot (and torch) in {sys.executable}: {e}") from None
    return torch, PreTrainedConfig, get_policy_class, make_pre_post_processors


class LeRobotFolderPolicy:
    """A LeRobot pretrained policy (any type lerobot's factory knows: ``act``, ``diffusion``, ...).

    Parameters
    ----------
    path : path
        The folder ``save_pretrained`` wrote (``config.json``, ``model.safetensors``, processors).
    env_info : dict
        The environment (:func:`fte.env.remote.env_info`).
    device : str
        Torch device (default ``cpu``).
    obs_map : dict feature -> fte key, optional
    task : str, optional
        The ``task`` text of language-conditioned policies (default: the environment's task name).
    threads : int, optional
        ``torch.set_num_threads``.
    seed : int, optional
        ``torch.manual_seed`` at load.
    num_inference_steps : int, optional
        Diffusion sampling steps (diffusion policies' config field of that name).

    Attributes
    ----------
    n_obs_steps, n_action_steps : int
        1 and 1: lerobot's ``select_action`` keeps the history and the chunk.
    config : the policy's config; policy : the module; n_params : int; processors : bool
    """

    n_obs_steps = 1
    n_action_steps = 1

    def __init__(self, path, env_info: dict, device: str = "cpu", obs_map: dict | None = None,
                 task: str | None = None, threads: int | None = None, seed: int | None = None,
                 num_inference_steps: int | None = None):
        torch, PreTrainedConfig, get_policy_class, make_pre_post_processors = _imports()
        self._torch = _torch_setup(torch, threads, seed)
        path = Path(path)
        cfg = PreTrainedConfig.from_pretrained(str(path))
        cfg.device = device
        if num_inference_steps is not None:
            if not hasattr(cfg, "num_inference_steps"):
                raise ValueError(f"num_inference_steps: a {cfg.type} policy has no such setting")
            cfg.num_inference_steps = int(num_inference_steps)
        policy = get_policy_class(cfg.type).from_pretrained(str(path), config=cfg)
        policy.eval()
        self.config, self.policy = cfg, policy
        self.n_params = int(sum(p.numel() for p in policy.parameters()))
        self.processors = (path / "policy_preprocessor.json").is_file()
        if self.processors:  # lerobot >= 0.4: normalisation and device moves live in the processors
            self.pre, self.post = make_pre_post_processors(cfg, pretrained_path=str(path),
                                                           preprocessor_overrides={"device_processor": {"device": device}})
        else:
            self.pre = self.post = None
        self.features = {k: {"type": getattr(f.type, "name", str(f.type)), "shape": list(f.shape)}
                         for k, f in cfg.input_features.items()}
        adim = [int(np.prod(f.shape)) for k, f in cfg.output_features.items() if k == "action"]
        if adim and adim[0] != int(env_info["action_dim"]):
            raise ValueError(f"{path}: the policy's actions have {adim[0]} values, the environment's "
                             f"{env_info['action_dim']}")
        self.sources = feature_sources(self.features, env_info, obs_map)
        self.to_rgb = env_info.get("channel_order", "rgb") == "bgr"
        self.task = env_info.get("task", "") if task is None else str(task)
        self.device = torch.device(device)

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        torch = self._torch
        last = {k: np.asarray(v)[-1] for k, v in obs.items()}  # the history's newest step
        x = features_observation(last, self.features, self.sources, to_rgb=self.to_rgb)
        batch = {k: torch.from_numpy(v).unsqueeze(0) for k, v in x.items()}
        batch["task"] = [self.task]
        # as lerobot_eval's rollout: the processors outside inference mode, select_action inside
        if self.pre is not None:
            batch = self.pre(batch)
        else:
            batch = {k: (v.to(self.device) if hasattr(v, "to") else v) for k, v in batch.items()}
        with torch.inference_mode():
            act = self.policy.select_action(batch)
        if self.post is not None:
            act = self.post(act)
        return act.detach().to("cpu").numpy().astype(np.float32).reshape(1, -1)


def load(path, env_info: dict, **kwargs) -> LeRobotFolderPolicy:
    """The policy in the folder ``path`` (keyword arguments: :class:`LeRobotFolderPolicy`)."""
    return LeRobotFolderPolicy(path, env_info, **kwargs)
