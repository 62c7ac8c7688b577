"""Teleop sessions saved as NumPy ``.npz`` archives.

Arrays::

    ee_pose        (N, 7)  [tx, ty, tz, qx, qy, qz, qw], robot base frame, m
    gripper        (N,) or (N, 1)
    t              (N,) or (N, 1), s
    marks          optional: split indices, or (N,) per-step flags
    segment_marks  optional: split indices (used when ``marks`` is absent)
    arm_q          optional: (N, J) joint positions, rad, with optional ``arm_joint_names`` (J,)
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from ..demo import Demo, make_demo
from ..errors import input_error
from .teleop_h5 import decode_strings, marks_from_value

__all__ = ["read_npz"]


def read_npz(path: str | os.PathLike) -> Demo:
    """Read a teleop NPZ session.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    Demo with ``source`` = the path.

    Raises
    ------
    FteError
        Missing file or array (the message names the file and the array and lists those
        present), or any :func:`fte.demo.make_demo` check.
    """
    p = Path(path)
    src = str(path)
    if not p.is_file():
        raise input_error(src, None, "file not found" if not p.exists() else "not a file")
    if p.stat().st_size == 0:
        raise input_error(src, None, "an empty file (0 bytes); expected an .npz archive of named arrays")
    try:
        z = np.load(p, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise input_error(src, None, f"not a readable .npz archive ({e})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise input_error(src, None, "expected an .npz archive of named arrays, got a single .npy array")
    with z:
        have = sorted(z.files)

        def need(name):
            if name not in z.files:
                raise input_error(src, name, f"missing array (found: {', '.join(have) or 'nothing'})")
            try:
                return z[name]
            except ValueError as e:  # object arrays need pickle, which we refuse
                raise input_error(src, name, f"unreadable array ({e})") from None

        pose = need("ee_pose")
        if pose.ndim != 2 or pose.shape[1] != 7:
            raise input_error(src, "ee_pose", f"expected shape (N, 7) [tx, ty, tz, qx, qy, qz, qw], got {pose.shape}")
        if pose.dtype.kind not in "biuf":
            raise input_error(src, "ee_pose", f"expected numbers, got dtype {pose.dtype}")
        t = need("t")
        grip = need("gripper")
        n = len(pose)
        marks = None
        for name in ("marks", "segment_marks"):
            if name in z.files:
                marks = marks_from_value(need(name), n, form="indices" if name == "segment_marks" else None,
                                         source=f"{src} {name}",
                                         hint="name the array segment_marks to say they are split indices")
                break
        joints = need("arm_q") if "arm_q" in z.files else None
        names = decode_strings(need("arm_joint_names")) if joints is not None and "arm_joint_names" in z.files else ()
    return make_demo(
        t, pose[:, 0:3], pose[:, 3:7], grip, marks=marks, joints=joints, joint_names=names, source=src,
    )
