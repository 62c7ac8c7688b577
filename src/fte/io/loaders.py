"""One entry point for expert demos in any supported format: :func:`load_demo`."""

from __future__ import annotations

import os
from pathlib import Path

import h5py

from ..demo import Demo, make_demo
from ..errors import input_error
from .conventions import Conventions
from .csvfile import read_csv
from .npz import read_npz
from .robomimic import read_robomimic
from .teleop_h5 import _data_group, demo_keys_of, open_h5, read_teleop_h5

__all__ = ["load_demo", "sniff_h5_format", "DEMO_FORMATS"]

#: Accepted values of ``fmt`` (aliases map to the first name of each group).
DEMO_FORMATS = ("teleop-h5", "robomimic", "npz", "csv")
_ALIASES = {
    "teleop-h5": "teleop-h5", "teleop": "teleop-h5", "teleop_h5": "teleop-h5", "h5": "teleop-h5", "hdf5": "teleop-h5",
    "robomimic": "robomimic",
    "npz": "npz",
    "csv": "csv",
}
_EXT = {".h5": "h5", ".hdf5": "h5", ".npz": "npz", ".csv": "csv"}


def sniff_h5_format(path: str | os.PathLike, demo_key: str | int | None = None) -> str:
    """``"teleop-h5"`` or ``"robomimic"``, by which observation datasets the demo group holds.

    Looks at ``data/<demo_key>/obs`` (the first demo when no key is given): ``eef_pos`` or
    ``eef_quat`` means teleop, any ``robot0_*`` dataset robomimic.
    """
    with open_h5(path) as f:
        data = _data_group(f, path)
        keys = demo_keys_of(data)
        if not keys:
            raise input_error(path, "data", "no demo groups found")
        k = str(demo_key) if demo_key is not None else keys[0]
        if k not in keys and f"demo_{k}" in keys:
            k = f"demo_{k}"
        if k not in keys:
            raise input_error(path, "demo_key", f"no demo {k!r}; available: {', '.join(keys)}")
        obs = data[k].get("obs")
        have = sorted(obs.keys()) if isinstance(obs, h5py.Group) else []
    # Decide on any of the format's own names, so a file missing one dataset still reaches its
    # reader, whose error names the missing dataset.
    if "eef_pos" in have or "eef_quat" in have:
        return "teleop-h5"
    if any(h.startswith("robot0_") for h in have):
        return "robomimic"
    raise input_error(
        f"{path}[{k}]", f"data/{k}/obs",
        f"expected eef_pos (teleop) or robot0_eef_pos (robomimic); it holds: {', '.join(have) or 'nothing'}",
    )


def load_demo(
    path: str | os.PathLike,
    *,
    demo_key: str | int | None = None,
    fmt: str | None = None,
    load_images: bool = False,
    conventions: Conventions | None = None,
) -> Demo:
    """Load and validate an expert demo, in fte's frames.

    Parameters
    ----------
    path : str or path-like
        ``.h5`` / ``.hdf5`` (teleop or robomimic, told apart by their datasets), ``.npz`` or ``.csv``.
    demo_key : str or int, optional
        Which demo of an HDF5 file (``"demo_3"`` or ``3``); default the first, with a warning
        when there are several. Not accepted for single-demo formats.
    fmt : str, optional
        Force the format: one of :data:`DEMO_FORMATS` (``"teleop"`` is an alias of ``"teleop-h5"``).
    load_images : bool
        HDF5 only: keep image observations in ``Demo.extras``.
    conventions : Conventions, optional
        The frames and gripper value the file stores (:mod:`fte.io.conventions`; for a task with
        a robot, the robot's: :func:`fte.task.robot.task_conventions`). A teleop HDF5 file that
        records its own (written by fte) is read in those. None: fte's own frames.

    Returns
    -------
    Demo, validated by :func:`fte.demo.make_demo`, with ``source`` naming the file (and key).

    Raises
    ------
    FteError
        Missing file, unknown extension or format, and every reader/validation error.
    """
    p = Path(path)
    if not p.exists():
        raise input_error(path, None, "file not found")
    if not p.is_file():
        raise input_error(path, None, "not a file")
    if fmt is not None:
        kind = _ALIASES.get(str(fmt).strip().lower())
        if kind is None:
            raise input_error(path, "fmt", f"unknown format {fmt!r}; expected one of {', '.join(DEMO_FORMATS)}")
    else:
        ext = _EXT.get(p.suffix.lower())
        if ext is None:
            raise input_error(
                path, None,
                f"unknown extension {p.suffix!r}; expected .h5/.hdf5 (teleop or robomimic), .npz or .csv, or pass fmt",
            )
        kind = sniff_h5_format(path, demo_key) if ext == "h5" else ext
    if kind in ("npz", "csv") and demo_key is not None:
        raise input_error(path, "demo_key", f"a {kind} file holds one demo; demo_key applies to HDF5 files only")
    if kind == "teleop-h5":
        return read_teleop_h5(path, demo_key, load_images=load_images, conventions=conventions)
    if kind == "robomimic":
        demo = read_robomimic(path, demo_key, load_images=load_images)
    elif kind == "npz":
        demo = read_npz(path)
    else:
        demo = read_csv(path)
    if conventions is None or conventions.is_identity:
        return demo
    pos, quat = conventions.poses_from_file(demo.pos, demo.quat_xyzw)
    return make_demo(demo.t, pos, quat, conventions.gripper_from_file(demo.gripper), marks=demo.marks,
                     joints=demo.joints, joint_names=demo.joint_names, source=demo.source, extras=demo.extras)
