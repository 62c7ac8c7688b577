"""Loading trained checkpoints as :mod:`fte.env.policies` policies: a LeRobot pretrained policy
folder (``config.json``, lerobot's own ``from_pretrained``) or a Diffusion Policy workspace
checkpoint (``.ckpt``, its own workspace class), with the adapters in :mod:`fte.env.workers`.

Those packages rarely install beside fte (Diffusion Policy's code pins numpy 1.x, lerobot 0.6
needs Python 3.12), so the usual way is a worker in their own environment
(``--policy-python``, :mod:`fte.env.remote`); this module loads them in this interpreter when
they are importable here.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from ..errors import FteError

__all__ = ["load_checkpoint_policy"]


def _adapter(name: str):
    import sys

    here = str(Path(__file__).resolve().parent / "workers")
    if here not in sys.path:  # the adapters import each other as top-level modules, as in a worker
        sys.path.insert(0, here)
    return importlib.import_module(name)


def _load(adapter, path: Path, env, kwargs: dict):
    from .remote import env_info

    try:
        return adapter.load(path, env_info(env), **kwargs)
    except adapter.MissingPackage as e:  # a package the adapter needs (torch, cv2, ...) is missing here
        raise FteError(f"{path}: {e}") from None
    except (KeyError, ValueError, TypeError) as e:  # the checkpoint does not fit this environment
        raise FteError(f"{path}: {e}") from None


def load_checkpoint_policy(path: Path, env, **kwargs):
    """A policy from a LeRobot folder (``config.json``) or a Diffusion Policy ``.ckpt``, in this
    interpreter.

    Raises
    ------
    FteError
        The package that reads it is not importable here (use ``--policy-python``), or the path
        is neither.
    """
    path = Path(path)
    if path.is_dir() and (path / "config.json").is_file():
        if importlib.util.find_spec("lerobot") is None:
            raise FteError(f"{path}: a LeRobot policy folder needs lerobot, which is not installed here; run it in "
                           "lerobot's environment with --policy-python /that/venv/bin/python")
        return _load(_adapter("_lerobot_folder"), path, env, kwargs)
    if path.suffix == ".ckpt" and path.is_file():
        if importlib.util.find_spec("diffusion_policy") is None and "dp_code" not in kwargs:
            raise FteError(f"{path}: a Diffusion Policy checkpoint needs the diffusion_policy package and torch, which "
                           "are not importable here; run it in their environment with --policy-python "
                           "/that/venv/bin/python (and --policy-arg dp_code=/their/checkout)")
        return _load(_adapter("_dp_checkpoint"), path, env, kwargs)
    raise FteError(f"{path}: neither a LeRobot policy folder (config.json) nor a Diffusion Policy .ckpt")
