"""Closed-loop policy evaluation: every task as a gymnasium environment (``fte[env]``).

``make_env("push-pick-place")`` (or a task.yaml) gives a :class:`TaskEnv`; the built-in examples are
registered as ``fte/PushPickPlace-v0``, ``fte/Sweep-v0`` and ``fte/WriteA-v0``
(``gymnasium.make("fte/Sweep-v0", render=False)`` after ``import fte.env``). Importing
:mod:`fte.env` needs gymnasium; nothing heavy loads before an environment is made.
"""

from __future__ import annotations

__all__ = ["make_env", "TaskEnv", "ENV_IDS", "register_envs"]

#: gymnasium id -> built-in example.
ENV_IDS = {"fte/PushPickPlace-v0": "push-pick-place", "fte/Sweep-v0": "sweep", "fte/WriteA-v0": "write-a"}


def make_env(task, **kwargs):
    """A :class:`TaskEnv` of ``task`` (a TaskConfig, a task.yaml or an example's name); keyword
    arguments as :class:`TaskEnv`."""
    from .env import TaskEnv

    return TaskEnv(task, **kwargs)


_SUBMODULES = ("env", "instances", "spaces", "outcome", "policies", "evaluate", "checkpoints", "remote")


def __getattr__(name):
    import importlib

    if name == "TaskEnv":
        from .env import TaskEnv

        return TaskEnv
    if name in _SUBMODULES:  # fte.env.policies etc. after ``import fte.env``
        return importlib.import_module(f"fte.env.{name}")
    raise AttributeError(f"module 'fte.env' has no attribute {name!r}")


def register_envs() -> None:
    """Register the examples' environments with gymnasium (done on import)."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # gymnasium missing: make_env says so when called
        return
    for env_id, example in ENV_IDS.items():
        if env_id not in registry:
            register(id=env_id, entry_point="fte.env.env:TaskEnv", kwargs={"task": example})


register_envs()
