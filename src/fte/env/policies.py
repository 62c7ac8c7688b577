"""Policies for :class:`fte.env.TaskEnv`: the ``module:callable`` protocol, its loader, the
rollout loop, and the scripted reference policies the tests use.

**Protocol** (as Diffusion Policy's env runners call a policy): a policy is a callable
``policy(obs) -> actions``. ``obs`` is a dict of the environment's observation keys
(:mod:`fte.env.spaces`), each stacked over the last ``n_obs_steps`` control steps, oldest first
(``obs["lowdim_ee_states"]`` is ``(n_obs_steps, 10)``; at the start of an episode the first
observation is repeated). It returns an action chunk ``(k, 10)`` (or one action ``(10,)``) in the
dataset's layout; the first ``min(k, n_action_steps)`` are executed before the policy is called
again. ``n_obs_steps`` / ``n_action_steps`` are read from the callable's attributes of those names
(default 2 and 8, Diffusion Policy's), unless the caller gives them. A callable with a ``reset()``
method has it called at the start of every episode.

A ``module:name`` that names a class is instantiated with the environment, ``cls(env, **kwargs)``
(a policy that needs to know the task, like the reference policies below).
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect

import numpy as np

from ..errors import FteError

__all__ = ["load_policy", "rollout", "ExpertReplay", "DoNothing", "NoisyReplay", "hold_action",
           "DEFAULT_N_OBS_STEPS", "DEFAULT_N_ACTION_STEPS"]

#: Diffusion Policy's defaults.
DEFAULT_N_OBS_STEPS = 2
DEFAULT_N_ACTION_STEPS = 8


def hold_action(layout, state: np.ndarray) -> np.ndarray:
    """The action that keeps the tool where the state ``lowdim_ee_states`` (10,) says it is."""
    a = np.zeros(10, np.float32)
    a[9] = state[9]
    if layout.action == "delta":
        a[3:9] = [1, 0, 0, 0, 1, 0]  # the identity in either 6D layout
    else:
        a[:9] = state[:9]
    return a


class ExpertReplay:
    """The synthesized demo of the current instance, replayed open-loop from its stored actions
    (then holding still). Succeeds wherever the environment and the data agree."""

    n_obs_steps = 1
    n_action_steps = 8

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, obs: dict) -> np.ndarray:
        e = self.env
        acts = e.reference.actions[:-1]  # the last stored row has no successor
        k = e.steps
        chunk = acts[k:k + self.n_action_steps]
        if len(chunk) < self.n_action_steps:
            hold = hold_action(e.layout, obs["lowdim_ee_states"][-1])
            chunk = np.concatenate([chunk, np.repeat(hold[None], self.n_action_steps - len(chunk), axis=0)])
        return chunk


class NoisyReplay(ExpertReplay):
    """:class:`ExpertReplay` with Gaussian noise of ``noise_m`` (m, per axis, per step) on every
    action's position part and ``noise_rad`` on its rotation (a random rotation vector composed
    onto the 6D part); the noise of episode ``index`` is drawn from ``default_rng([seed, index])``."""

    def __init__(self, env, noise_m: float = 0.005, noise_rad: float = 0.0, seed: int = 0):
        super().__init__(env)
        self.noise_m, self.noise_rad, self.seed = float(noise_m), float(noise_rad), int(seed)
        self._rng = None

    def reset(self) -> None:
        self._rng = None

    def __call__(self, obs: dict) -> np.ndarray:
        from scipy.spatial.transform import Rotation

        from ..io.actions import rot6d_decode, rot6d_encode

        e = self.env
        if self._rng is None:
            self._rng = np.random.default_rng([self.seed, e.reference.index])
        chunk = super().__call__(obs).astype(np.float64)
        chunk[:, :3] += self._rng.normal(0.0, self.noise_m, (len(chunk), 3))
        if self.noise_rad > 0:
            r = Rotation.from_rotvec(self._rng.normal(0.0, self.noise_rad, (len(chunk), 3))).as_matrix()
            m = rot6d_decode(chunk[:, 3:9], e.layout.rot6d)
            chunk[:, 3:9] = rot6d_encode(m @ r, e.layout.rot6d)
        return chunk.astype(np.float32)


class DoNothing:
    """Holds the start pose and the gripper: must fail every task."""

    n_obs_steps = 1
    n_action_steps = 1

    def __init__(self, env):
        self.env = env.unwrapped

    def __call__(self, obs: dict) -> np.ndarray:
        return hold_action(self.env.layout, obs["lowdim_ee_states"][-1])


def _parse_value(v: str):
    import json

    try:
        return json.loads(v)
    except ValueError:
        return v


def load_policy(spec: str, env, kwargs: dict | None = None, *, python=None):
    """The policy a ``--policy`` SPEC names, built for ``env``.

    Parameters
    ----------
    spec : str
        ``module:callable`` (a function, or a class instantiated as ``cls(env, **kwargs)``;
        ``module`` may be a ``.py`` file's path), or a folder: a LeRobot pretrained policy
        (``config.json`` + ``model.safetensors``) or a Diffusion Policy checkpoint (``.ckpt``),
        loaded with those packages' own code when they are installed.
    env : TaskEnv
    kwargs : dict, optional
        Keyword arguments of a class (values given as text are read as JSON where they parse).
    python : path, optional
        Load and run the policy in this interpreter instead (a worker process,
        :class:`fte.env.remote.RemotePolicy`): for policies whose packages cannot be installed
        beside fte. A class there is built as ``cls(env_info, **kwargs)``.

    Raises
    ------
    FteError
        A SPEC that names nothing importable, a package that is not installed.
    """
    from pathlib import Path

    kwargs = {k: (_parse_value(v) if isinstance(v, str) else v) for k, v in (kwargs or {}).items()}
    if python is not None:
        from .remote import RemotePolicy

        return RemotePolicy(python, spec, env, kwargs)
    p = Path(spec)
    if p.exists() and (p.is_dir() or p.suffix == ".ckpt"):
        from .checkpoints import load_checkpoint_policy

        return load_checkpoint_policy(p, env, **kwargs)
    if ":" not in spec:
        raise FteError(f"--policy {spec!r}: expected module:callable, a LeRobot policy folder or a Diffusion "
                       "Policy .ckpt (no such file)")
    mod_name, _, attr = spec.rpartition(":")
    try:
        if mod_name.endswith(".py") or "/" in mod_name:
            mp = Path(mod_name)
            if not mp.is_file():
                raise FteError(f"--policy {spec!r}: {mp} is not a file")
            s = importlib.util.spec_from_file_location(mp.stem, mp)
            mod = importlib.util.module_from_spec(s)
            s.loader.exec_module(mod)
        else:
            mod = importlib.import_module(mod_name)
    except FteError:
        raise
    except Exception as e:  # the user's module failed to import: say which and why
        raise FteError(f"--policy {spec!r}: cannot import {mod_name!r} ({type(e).__name__}: {e})") from None
    obj = mod
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise FteError(f"--policy {spec!r}: {mod_name!r} has no attribute {attr!r}")
        obj = getattr(obj, part)
    if inspect.isclass(obj):
        try:
            return obj(env, **kwargs)
        except TypeError as e:
            raise FteError(f"--policy {spec!r}: cannot build {attr}(env, **{kwargs}) ({e})") from None
    if kwargs:
        raise FteError(f"--policy {spec!r}: --policy-arg is for classes; {attr!r} is a function")
    if not callable(obj):
        raise FteError(f"--policy {spec!r}: {attr!r} is not callable")
    return obj


def _stack(hist: list, n: int) -> dict:
    h = hist[-n:]
    h = [h[0]] * (n - len(h)) + h
    return {k: np.stack([o[k] for o in h]) for k in h[0]}


def rollout(env, policy, *, seed: int | None = None, options: dict | None = None, n_obs_steps: int | None = None,
            n_action_steps: int | None = None, on_step=None) -> dict:
    """Run one episode of ``policy`` in ``env`` (the protocol in the module docstring).

    Parameters
    ----------
    env : TaskEnv
    policy : callable
    seed, options : passed to ``env.reset``
    n_obs_steps, n_action_steps : int, optional
        Override the policy's attributes.
    on_step : callable(obs, info), optional
        Called after the reset and after every step (video frames, progress).

    Returns
    -------
    dict with ``info`` (the last step's), ``steps``, ``return``, ``policy_s`` (time in the
    policy), ``env_s`` (time in ``env.step``)
    """
    import time

    no = int(n_obs_steps or getattr(policy, "n_obs_steps", None) or DEFAULT_N_OBS_STEPS)
    na = int(n_action_steps or getattr(policy, "n_action_steps", None) or DEFAULT_N_ACTION_STEPS)
    if no < 1 or na < 1:
        raise FteError(f"n_obs_steps and n_action_steps must be >= 1, got {no}, {na}")
    if hasattr(policy, "reset"):
        policy.reset()
    obs, info = env.reset(seed=seed, options=options)
    if on_step is not None:
        on_step(obs, info)
    hist = [obs]
    ret, steps, t_pol, t_env = 0.0, 0, 0.0, 0.0
    done = False
    while not done:
        t0 = time.perf_counter()
        acts = np.asarray(policy(_stack(hist, no)), dtype=np.float32)
        t_pol += time.perf_counter() - t0
        if acts.ndim == 1:
            acts = acts[None]
        if acts.ndim != 2 or acts.shape[1] != 10 or not len(acts):
            raise FteError(f"policy returned actions of shape {acts.shape}; expected (k, 10) or (10,)")
        for a in acts[:na]:
            t0 = time.perf_counter()
            obs, r, term, trunc, info = env.step(a)
            t_env += time.perf_counter() - t0
            ret += float(r)
            steps += 1
            hist = hist[-(no - 1):] + [obs] if no > 1 else [obs]
            if on_step is not None:
                on_step(obs, info)
            if term or trunc:
                done = True
                break
    return {"info": info, "steps": steps, "return": ret, "policy_s": t_pol, "env_s": t_env}
