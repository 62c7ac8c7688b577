"""Merge completed shards into the run's single demos.h5, dataset.zarr and LeRobot dataset.

Streaming, one shard (and within it one demo) at a time, into the same writers an unsharded run
uses, so the merged files are the ones an unsharded run writes:

- demos.h5: each demo group is copied with HDF5's object copy (chunks as stored), renamed to its
  run index (``demo_<i>``, the expert ``demo_0`` and an offset of one with ``include_expert``);
- dataset.zarr: low-dim rows appended, image chunks (one per frame, already encoded in the
  shard, Blosc or JPEG XL) hard-linked into place (:meth:`~fte.io.zarr_dp.DPZarrWriter.append_zarr`);
- lerobot/: every episode rebuilt from the inputs the shard kept and its lossless frames, and
  added to one :class:`~fte.io.lerobot.LeRobotWriter`: the videos are one continuous stream
  per camera, encoded once, as in an unsharded run.

The writers are finished, not published: the caller publishes them with the run's other outputs.
:class:`ShardMerge` takes the shards one at a time, so a run can merge each shard as soon as it
and the ones before it are complete, while later shards still run.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import FteError
from .shards import load_episodes

__all__ = ["ShardMerge", "merge_shards"]


def _h5_layout(path: Path):
    import h5py

    from ..io.teleop_h5 import decode_strings

    with h5py.File(path, "r") as f:
        attrs = {k: v for k, v in f["data"].attrs.items() if k not in ("total", "env_args")}
        names = decode_strings(f["arm_joint_names"][()]) if "arm_joint_names" in f else None
    v = attrs.get("fte_cameras", "[]")
    cams = tuple(json.loads(v)) if isinstance(v, (str, bytes)) else decode_strings(v)
    return attrs, names, cams


class ShardMerge:
    """Merge completed shards, one at a time and in demo order, into the run's writers.

    The writers are opened at the first :meth:`add` (from that shard's layout: attributes, joint
    names, cameras) and appended to ``staged`` (demos.h5 first); :meth:`finish` finishes them
    (not published). A sharded run adds each shard as soon as it and every shard before it are
    complete, in a background thread, while the next shards render (:func:`fte.pipeline`).

    Parameters
    ----------
    out : Path
    staged : list
        Receives the writers (the caller publishes or aborts them).
    make_zarr, make_lerobot : callable ``(path, cameras, has_joints, joint_names)``, optional
        The run's dataset writers (None: that format is not written).
    progress : callable ``(demos_done)``, optional
    """

    def __init__(self, out: Path, staged: list, *, make_zarr=None, make_lerobot=None, progress=None):
        self.out = Path(out)
        self.staged = staged
        self.make_zarr, self.make_lerobot, self.progress = make_zarr, make_lerobot, progress
        self.info = {"demos_h5": self.out / "demos.h5"}
        self.done = 0
        self._writers: list = []
        self._h5 = self._zw = self._lw = None
        self._cams: tuple = ()
        self._offset = 0

    def _open(self, first: Path) -> None:
        from ..io.teleop_h5 import TeleopH5Writer

        out = self.out
        attrs, joint_names, cams = _h5_layout(first / "demos.h5")
        has_j = joint_names is not None
        self._cams = cams
        self._h5 = TeleopH5Writer(out / "demos.h5", joint_names=joint_names, attrs=attrs)
        self._writers.append(self._h5)
        self.staged.append(self._h5)
        if self.make_zarr is not None:
            self._zw = self.make_zarr(out / "dataset.zarr", cams, has_j, tuple(joint_names or ()))
            self._writers.append(self._zw)
            self.staged.append(self._zw)
            self.info["dp_zarr"] = out / "dataset.zarr"
        if self.make_lerobot is not None:
            self._lw = self.make_lerobot(out / "lerobot", cams, has_j, tuple(joint_names or ()))
            self._writers.append(self._lw)
            self.staged.append(self._lw)
            self.info["lerobot"] = out / "lerobot"

    def add(self, folder: Path) -> int:
        """Append one completed shard (the next in demo order); returns its demo count."""
        import h5py

        from ..io.episode import Episode
        from ..io.zarr_dp import FrameReader

        folder = Path(folder)
        first = self._h5 is None
        if first:
            self._open(folder)
        with h5py.File(folder / "demos.h5", "r") as f:
            groups = list(f["data"].values())
            if first and any(bool(g.attrs.get("fte_expert", False)) for g in groups):
                self._offset = 1
            for g in sorted(groups, key=lambda g: (not g.attrs.get("fte_expert", False), int(g.attrs.get("fte_index", -1)))):
                key = "demo_0" if g.attrs.get("fte_expert", False) else f"demo_{int(g.attrs['fte_index']) + self._offset}"
                self._h5.copy_demo(g, key)
            n_demos = sum(1 for g in groups if not g.attrs.get("fte_expert", False))
        if self._zw is not None:
            self._zw.append_zarr(folder / "dataset.zarr")
        if self._lw is not None:
            # Lossless frames: the shard's own frames.zarr, else its (Blosc) dataset.zarr.
            cams = self._cams
            src = folder / "frames.zarr"
            fz = FrameReader(src if src.exists() else folder / "dataset.zarr") if cams else None
            names = [] if fz is None else [f"rgb_{k}" for k in fz.group.attrs["fte"]["camera_keys"]]
            row = 0
            for _, ep_in in load_episodes(folder):
                n = len(ep_in["t"])
                images = {c: fz.read(k, row, row + n) for c, k in zip(cams, names)} if fz is not None else {}
                if fz is not None and fz.channel_order == "bgr":  # LeRobot stores RGB
                    images = {c: np.ascontiguousarray(v[..., ::-1]) for c, v in images.items()}
                self._lw.add_episode(Episode(images=images, **ep_in))
                row += n
        self.done += n_demos
        if self.progress is not None:
            self.progress(self.done)
        return n_demos

    def finish(self) -> dict:
        """Finish every writer (not published); returns the written paths (``demos_h5``, ``dp_zarr``, ``lerobot``)."""
        if self._h5 is None:
            raise FteError(f"{self.out}: no shards to merge")
        for w in self._writers:
            w.finish()
        return dict(self.info)


def merge_shards(folders: list[Path], out: Path, staged: list, *, make_zarr=None, make_lerobot=None,
                 progress=None) -> dict:
    """Write the merged outputs of ``folders`` (completed shards, in demo order) into ``out``.

    Parameters
    ----------
    folders : list of Path
        Shard folders (:mod:`fte.runs.shards`).
    out : Path
    staged : list
        Receives the finished writers (demos.h5 first).
    make_zarr, make_lerobot : callable ``(path, cameras, has_joints, joint_names)``, optional
        The run's dataset writers (None: that format is not written).
    progress : callable ``(demos_done)``, optional

    Returns
    -------
    dict with the written paths (``demos_h5``, ``dp_zarr``, ``lerobot``).
    """
    if not folders:
        raise FteError(f"{out}: no shards to merge")
    m = ShardMerge(out, staged, make_zarr=make_zarr, make_lerobot=make_lerobot, progress=progress)
    for folder in folders:
        m.add(folder)
    return m.finish()
