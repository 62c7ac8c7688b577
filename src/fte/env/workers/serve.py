"""A policy worker: loads a policy in this interpreter and answers :mod:`fte.env.remote`'s
requests on stdin/stdout (:mod:`_wire` messages).

Run by path in the policy's own environment (``/venv/bin/python .../fte/env/workers/serve.py``);
it imports only the standard library, numpy and what the policy needs, never fte. Anything the
policy prints goes to stderr: stdout carries the protocol only.

Requests (field ``op``) and answers:

- ``init`` (``spec``, ``kwargs_json``, ``env_json``): load the policy; answers ``n_obs_steps``,
  ``n_action_steps`` (-1: the policy does not say) and ``name``.
- ``reset``: a new episode (the policy's ``reset()`` if it has one).
- ``act`` (``obs/<key>`` arrays, each stacked over the observation history): answers ``actions``,
  ``(k, A)`` or ``(A,)``.
- ``close``: exit.

Any failure answers ``error`` (the exception and its traceback's last lines) instead.

SPEC is ``module:callable`` (``module`` importable here or a ``.py`` path; a class is built as
``cls(env_info, **kwargs)``, with ``env_info`` the environment's description, see
:func:`fte.env.remote.env_info`), a Diffusion Policy ``.ckpt`` or a LeRobot pretrained-policy
folder (``config.json``), these two by the adapters beside this file.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import json
import os
import sys
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

from _wire import read_message, text, write_message  # noqa: E402


def _import_callable(spec: str):
    mod_name, _, attr = spec.rpartition(":")
    if not mod_name:
        raise ValueError(f"{spec!r}: expected module:callable")
    if mod_name.endswith(".py") or "/" in mod_name:
        p = Path(mod_name)
        if not p.is_file():
            raise FileNotFoundError(f"{p} is not a file")
        s = importlib.util.spec_from_file_location(p.stem, p)
        mod = importlib.util.module_from_spec(s)
        sys.modules[p.stem] = mod
        s.loader.exec_module(mod)
    else:
        mod = importlib.import_module(mod_name)
    obj = mod
    for part in attr.split("."):
        obj = getattr(obj, part)
    return obj


def load(spec: str, kwargs: dict, env_info: dict):
    """The policy SPEC names (see the module docstring)."""
    p = Path(spec)
    if p.suffix == ".ckpt" and p.is_file():
        import _dp_checkpoint

        return _dp_checkpoint.load(p, env_info, **kwargs)
    if p.is_dir() and (p / "config.json").is_file():
        import _lerobot_folder

        return _lerobot_folder.load(p, env_info, **kwargs)
    obj = _import_callable(spec)
    if inspect.isclass(obj):
        return obj(env_info, **kwargs)
    if kwargs:
        raise TypeError(f"{spec!r} is a function: keyword arguments are for classes")
    if not callable(obj):
        raise TypeError(f"{spec!r} is not callable")
    return obj


def _error(e: BaseException) -> dict:
    if getattr(e, "one_line", False):  # the adapters' "package X is missing here": the message says it all
        return {"error": f"{e}"}
    tb = traceback.format_exception(type(e), e, e.__traceback__)
    return {"error": f"{type(e).__name__}: {e}\n" + "".join(tb[-6:])}


def main() -> int:
    # the protocol keeps the real stdout; everything printed from here on goes to stderr
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    inp = sys.stdin.buffer
    policy = None
    while True:
        try:
            msg = read_message(inp)
        except EOFError:
            return 0
        op = text(msg.get("op", ""))
        try:
            if op == "init":
                policy = load(text(msg["spec"]), json.loads(text(msg["kwargs_json"])), json.loads(text(msg["env_json"])))
                ans = {"n_obs_steps": int(getattr(policy, "n_obs_steps", -1) or -1),
                       "n_action_steps": int(getattr(policy, "n_action_steps", -1) or -1),
                       "name": type(policy).__name__}
            elif op == "reset":
                if hasattr(policy, "reset"):
                    policy.reset()
                ans = {"ok": True}
            elif op == "act":
                obs = {k[4:]: v for k, v in msg.items() if k.startswith("obs/")}
                ans = {"actions": np.asarray(policy(obs), dtype=np.float32)}
            elif op == "close":
                write_message(out, {"ok": True})
                return 0
            else:
                raise ValueError(f"unknown request {op!r}")
        except Exception as e:  # the parent shows it as one error
            ans = _error(e)
        write_message(out, ans)


if __name__ == "__main__":
    sys.exit(main())
