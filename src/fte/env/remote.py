"""A policy served by a worker process in another Python interpreter.

Trained policies need torch and their own packages (LeRobot, the Diffusion Policy code), which
often cannot share fte's environment: Diffusion Policy's code pins numpy 1.x, lerobot 0.6 needs
Python 3.12. :class:`RemotePolicy` starts ``PYTHON .../fte/env/workers/serve.py`` (a file that
imports only the standard library and numpy there), loads the policy in it and asks it for
actions, one :mod:`fte.env.workers._wire` message (an ``.npz`` archive of named arrays) per
request on the worker's stdin/stdout. The environment, the physics and the renderer stay here.

From the command line: ``fte policy-eval TASK --policy SPEC --policy-python /venv/bin/python``.
"""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..errors import FteError
from .workers._wire import read_message, text, write_message

__all__ = ["RemotePolicy", "env_info", "WORKER"]

#: The worker script run in the policy's interpreter.
WORKER = Path(__file__).resolve().parent / "workers" / "serve.py"


def env_info(env) -> dict:
    """What a worker-side policy is told about the environment (JSON-serialisable).

    Keys: ``task``, ``rate_hz`` (control rate, Hz), ``action`` (``delta`` | ``absolute``),
    ``rot6d`` (``columns`` | ``rows``), ``action_dim``, ``observation`` (key -> ``{"shape",
    "dtype"}`` of one step), ``camera_keys``, ``camera_names`` (every camera of the task, rendered or
    not: key -> name, as a LeRobot export names its ``observation.images.<name>``), ``channel_order`` (of the images),
    ``joint_names``, ``object_names``.
    """
    e = env.unwrapped
    lay = e.layout
    names = dict(zip(e.cfg.camera_keys, (c.name for c in e.cfg.cameras)))
    return {"task": e.cfg.name, "rate_hz": float(e.rate_hz), "action": lay.action, "rot6d": lay.rot6d,
            "action_dim": int(e.action_space.shape[0]),
            "observation": {k: {"shape": list(s.shape), "dtype": str(s.dtype)} for k, s in e.observation_space.spaces.items()},
            "camera_keys": list(lay.camera_keys), "camera_names": names,
            "channel_order": lay.channel_order,
            "joint_names": list(lay.joint_names), "object_names": list(lay.object_names)}


class RemotePolicy:
    """A policy (the :mod:`fte.env.policies` protocol) living in a worker process.

    Parameters
    ----------
    python : path
        The interpreter to run the worker with (a virtual environment's ``bin/python``).
    spec : str
        What the worker loads: ``module:callable`` (importable there, or a ``.py`` path; a class
        is built as ``cls(env_info, **kwargs)``), a Diffusion Policy ``.ckpt`` or a LeRobot
        pretrained-policy folder.
    env : TaskEnv
        Described to the worker by :func:`env_info`.
    kwargs : dict, optional
        The policy's keyword arguments (JSON-serialisable).

    Attributes
    ----------
    n_obs_steps, n_action_steps : int or None
        What the worker-side policy declares.

    Raises
    ------
    FteError
        The interpreter does not start, or the worker cannot load the policy (with its message).
    """

    def __init__(self, python, spec: str, env, kwargs: dict | None = None):
        self.python, self.spec = str(python), str(spec)
        if not Path(self.python).exists():
            raise FteError(f"--policy-python {self.python}: no such interpreter")
        self._log = tempfile.TemporaryFile()
        try:
            self._proc = subprocess.Popen([self.python, str(WORKER)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                          stderr=self._log)
        except OSError as e:
            raise FteError(f"--policy-python {self.python}: cannot start it ({e})") from None
        hello = self._ask({"op": "init", "spec": self.spec, "kwargs_json": json.dumps(kwargs or {}),
                           "env_json": json.dumps(env_info(env))}, "loading the policy")
        self.n_obs_steps = int(hello["n_obs_steps"]) if int(hello["n_obs_steps"]) > 0 else None
        self.n_action_steps = int(hello["n_action_steps"]) if int(hello["n_action_steps"]) > 0 else None
        self.name = text(hello["name"])

    def _stderr_tail(self, n: int = 1500) -> str:
        self._log.seek(0)
        return self._log.read().decode("utf-8", "replace")[-n:].strip()

    def _ask(self, msg: dict, what: str) -> dict:
        p = self._proc
        try:
            write_message(p.stdin, msg)
            ans = read_message(p.stdout)
        except (EOFError, BrokenPipeError, ValueError) as e:
            p.poll()
            tail = self._stderr_tail()
            self.close()
            raise FteError(f"policy worker ({self.python} {self.spec}) {what}: it stopped "
                           f"(exit {p.returncode}, {e})" + (f"; its stderr ends:\n{tail}" if tail else "")) from None
        if "error" in ans:
            err = text(ans["error"]).strip()
            if what == "loading the policy":
                self.close()
            raise FteError(f"policy worker ({self.spec}) {what}: {err}")
        return ans

    def reset(self) -> None:
        self._ask({"op": "reset"}, "reset")

    def __call__(self, obs: dict) -> np.ndarray:
        return self._ask({"op": "act", **{f"obs/{k}": np.asarray(v) for k, v in obs.items()}}, "act")["actions"]

    def close(self) -> None:
        """Stop the worker (also when it is garbage-collected)."""
        p = getattr(self, "_proc", None)
        if p is None:
            return
        self._proc = None
        if p.poll() is None:
            try:
                write_message(p.stdin, {"op": "close"})
                p.stdin.close()
                p.wait(timeout=10)
            except (OSError, ValueError, subprocess.TimeoutExpired):
                p.kill()
                p.wait()
        for f in (p.stdin, p.stdout):
            try:
                f.close()
            except (OSError, ValueError):
                pass

    def __del__(self):
        self.close()
