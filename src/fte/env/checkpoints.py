"""Loading trained checkpoints as :mod:`fte.env.policies` policies: a LeRobot pretrained policy
folder (lerobot's own ``PreTrainedPolicy.from_pretrained``) or a Diffusion Policy workspace
checkpoint (its own ``hydra`` workspace), when those packages are importable.

Neither installs here (lerobot 0.6.1 declares Python >= 3.12; Diffusion Policy is not on PyPI),
so this module only says so; see the README's policy-eval section.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import FteError

__all__ = ["load_checkpoint_policy"]


def load_checkpoint_policy(path: Path, env, **kwargs):
    """A policy from a LeRobot folder (``config.json``) or a Diffusion Policy ``.ckpt``.

    Raises
    ------
    FteError
        The package that reads it is not installed, or the folder is neither.
    """
    path = Path(path)
    if path.is_dir() and (path / "config.json").is_file():
        try:
            import lerobot  # noqa: F401
        except ImportError:
            raise FteError(f"{path}: a LeRobot policy folder needs lerobot (pip install lerobot; lerobot 0.6.1 "
                           "needs Python >= 3.12)") from None
        raise FteError(f"{path}: loading LeRobot policies is not implemented yet (lerobot is importable, "
                       "but no LeRobot install was available to build and test the adapter)")
    if path.suffix == ".ckpt":
        try:
            import diffusion_policy  # noqa: F401
        except ImportError:
            raise FteError(f"{path}: a Diffusion Policy checkpoint needs the diffusion_policy package "
                           "(github.com/real-stanford/diffusion_policy) and torch on the path") from None
        raise FteError(f"{path}: loading Diffusion Policy checkpoints is not implemented yet")
    raise FteError(f"{path}: neither a LeRobot policy folder (config.json) nor a Diffusion Policy .ckpt")
