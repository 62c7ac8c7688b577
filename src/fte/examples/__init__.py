"""Built-in examples: the paper's three tasks, generated procedurally (no network needed).

Each example has a human-like expert demo and a task config; :func:`write_example` writes both
(``expert.h5`` in the teleop HDF5 schema and ``task.yaml``) into a directory.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Callable

from ..errors import FteError
from . import push_pick_place, sweep, write_a

__all__ = ["Example", "list_examples", "get_example", "write_example", "example_task"]


@dataclass(frozen=True)
class Example:
    """A built-in task: ``expert()`` makes its demo, ``config()`` its task config mapping."""

    name: str
    description: str
    expert: Callable
    config: Callable[[], dict]
    module: ModuleType


_REGISTRY = {m.NAME: Example(m.NAME, m.DESCRIPTION, m.expert, m.config, m) for m in (sweep, push_pick_place, write_a)}


def list_examples() -> list[Example]:
    """All built-in examples, by name."""
    return [_REGISTRY[k] for k in sorted(_REGISTRY)]


def get_example(name: str) -> Example:
    """The example called ``name``."""
    if name not in _REGISTRY:
        raise FteError(f"unknown example {name!r}; available: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def _plain(x):
    """Numpy scalars and arrays to Python numbers and lists (for YAML)."""
    import numpy as np

    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, np.generic):
        return x.item()
    return x


def example_task(name: str, directory: Path | str):
    """Example ``name``'s task config (as if written into ``directory``) and expert demo, in memory.

    What :func:`write_example` would write, for checking a run before anything is written.
    """
    from ..config import config_from_dict

    ex = get_example(name)
    return config_from_dict(_plain(ex.config()), base_dir=Path(directory), source=f"example {name}"), ex.expert()


def write_example(name: str, directory: Path | str, *, scene_assets: bool = True) -> Path:
    """Write example ``name``'s expert demo and task config (and scene assets) into ``directory``.

    With ``scene_assets``, the example's scene is also written as a splat (``scene.ply``) with a
    per-Gaussian object label file (``scene_labels.npy``): open it in any 3DGS viewer, or point the
    config's ``scene`` at it, the path a real capture takes (see the comment at the end of
    ``task.yaml``).

    Returns
    -------
    Path of the written ``task.yaml``.
    """
    import yaml

    from ..io.atomic import atomic_path
    from ..io.teleop_h5 import write_teleop_h5

    from ..config import config_from_dict
    from ..demo import make_demo
    from ..task.robot import task_conventions

    ex = get_example(name)
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    cfg = _plain(ex.config())
    # The expert as the robot records it (the Spot: body frame, hand frame, open fraction), its
    # conventions recorded too; fte reads it back into its own frames.
    conv = task_conventions(config_from_dict(cfg, base_dir=d, source=f"example {name}"))
    e = ex.expert()
    pos, quat = conv.poses_to_file(e.pos, e.quat_xyzw)
    stored = make_demo(e.t, pos, quat, conv.gripper_to_file(e.gripper), marks=e.marks, joints=e.joints,
                       joint_names=e.joint_names, source=e.source, extras=e.extras)
    write_teleop_h5(d / cfg["expert"], [stored], keys=["demo_0"], attrs=conv.attrs())
    tail = ""
    if scene_assets and cfg.get("scene"):
        import numpy as np

        from ..io.splat import write_ply
        from ..task.scene import build_task_scene

        sc = build_task_scene(config_from_dict(cfg)).composed()
        write_ply(d / "scene.ply", sc)
        with atomic_path(d / "scene_labels.npy") as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, sc.labels.astype(np.int32))
        names = {i: nm for i, nm in enumerate(sc.label_names)}
        tail = ("\n# The same scene as a splat with per-Gaussian labels (the path a real capture takes):\n"
                f"# scene: {{source: scene.ply, labels: scene_labels.npy, label_names: {names}}}\n")
    with atomic_path(d / "task.yaml") as tmp:
        Path(tmp).write_text(f"# {ex.description}\n# written by `fte example write {name}`\n"
                             + yaml.safe_dump(cfg, sort_keys=False) + tail)
    return d / "task.yaml"
