"""Diffusion Policy's zarr replay buffer: a streaming, atomic writer.

Layout (zarr format v2, which Diffusion Policy's zarr 2.x reads; written here with zarr 3), with
the key names of the paper's Diffusion Policy fork (``rgb_images_<k>``, ``lowdim_ee_states``,
``lowdim_joint_states``; upstream Diffusion Policy picks keys by name in its task config)::

    .zgroup  .zattrs  .zmetadata        root group (attrs: ``fte`` = writer info, camera names and
                                        keys, rot6d / action layouts, joint states; + caller's attrs)
    data/action                (ΣT, 10) float32  delta (default) or absolute (:mod:`fte.io.actions`)
    data/lowdim_ee_states      (ΣT, 10) float32  [eef_pos, rot6d(R_t), gripper]
    data/lowdim_joint_states   (ΣT, J)  float32  only when the episodes have joints (attr ``names``);
                                        otherwise the root attrs say ``joint_states: "absent"``
    data/lowdim_object_<name>  (ΣT, 7)  float32  [x, y, z, qx, qy, qz, qw] of each task object, when the
                                        episodes have object poses (root attrs ``object_names``)
    data/rgb_<key>             (ΣT, H, W, 3) uint8, one chunk per frame; ``key`` is the camera's
                                        dataset key (default ``images_<i>``, as demos.h5 ``obs/<key>``),
                                        attrs ``camera`` and ``key``; Blosc or JPEG XL
                                        (:mod:`fte.io.image_codecs`)
    meta/episode_ends          (E,) int64, cumulative ends (episode i is rows
                               ``episode_ends[i-1]:episode_ends[i]``), uncompressed, one chunk

What is matched from Diffusion Policy's ``diffusion_policy/common/replay_buffer.py``
(``ReplayBuffer``): the ``data``/``meta`` groups; ``meta/episode_ends`` as int64 cumulative
ends with ``compressor=None`` and a single chunk (as ``save_to_store`` writes meta arrays);
time-only chunking (``(n, ...)`` with the trailing dimensions whole, as ``get_optimal_chunks``
does), the low-dim chunk length chosen by its 2 MB target; images one frame per chunk as its
image datasets use; Blosc compression (its ``'disk'`` preset is ``Blosc('zstd', clevel=5,
BITSHUFFLE)``, ours defaults to the same codec at ``clevel=3``, faster to write). ``ReplayBuffer``
checks only that ``data`` and ``meta/episode_ends`` exist and that every data array holds
``episode_ends[-1]`` rows, which is what is written.

Streaming: low-dim rows are buffered only until a chunk is full (≤ 2 MB per array), images are
written frame-chunk by frame-chunk as each episode arrives, so memory does not grow with the
number of episodes. Everything goes to a temporary directory beside the target, renamed onto it
by :meth:`DPZarrWriter.close`; on an exception (or :meth:`DPZarrWriter.abort`) nothing is left.
A target ending in ``.zip`` (``x.zarr.zip``) is written as a directory first and packed into an
uncompressed zip at close, the layout zarr's ``ZipStore`` reads.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import FteError, input_error
from ..extras import require
from .actions import ACTION_DIM, STATE_DIM, action_names, convention_attrs, state_names
from .atomic import move_into_place
from .conventions import CHANNEL_ORDERS
from .writer import StagedWriter
from .episode import Episode, episode_layout

__all__ = ["DPZarrWriter", "FrameReader", "write_dp_zarr", "default_compressor", "TARGET_CHUNK_BYTES"]

#: Diffusion Policy's ``get_optimal_chunks`` target chunk size, bytes.
TARGET_CHUNK_BYTES = 2_000_000

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def default_compressor():
    """``numcodecs.Blosc(cname="zstd", clevel=3, shuffle=BITSHUFFLE)``."""
    import numcodecs

    return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.BITSHUFFLE)


class _Appender:
    """Append rows to a growing zarr array, writing only whole chunks until :meth:`flush`.

    Every chunk is then encoded exactly once (no read-modify-write of partial chunks) and at
    most ``chunk_len - 1`` rows wait in memory. With ``chunk_dir`` (an array of one row per
    chunk, the image arrays), each row is encoded by the array's compressor and its chunk file
    written directly, the bytes zarr writes for it (a row equal to the fill value 0 gets no
    file, as zarr's ``write_empty_chunks=False``), without zarr's per-chunk overhead (its event
    loop and store calls cost about as much as the Blosc encoding of a 240x320 frame).
    """

    def __init__(self, arr, chunk_len: int, row_shape: tuple[int, ...], dtype, chunk_dir: Path | None = None) -> None:
        self.arr = arr
        self.chunk_len = int(chunk_len)
        self.row_shape = row_shape
        self.dtype = np.dtype(dtype)
        self.written = 0
        self._pending: list[np.ndarray] = []
        self._n_pending = 0
        self._dir = chunk_dir
        if chunk_dir is not None:
            if self.chunk_len != 1 or arr.metadata.filters or arr.metadata.order != "C":
                raise ValueError("direct chunk writes need one row per chunk, no filters, C order")
            sep = arr.metadata.dimension_separator or "."
            self._tail = sep + sep.join("0" * len(row_shape))
            self._codec = arr.metadata.compressor
            chunk_dir.mkdir(parents=True, exist_ok=True)

    def append(self, rows: np.ndarray) -> None:
        rows = np.ascontiguousarray(rows, dtype=self.dtype)
        if self.chunk_len == 1:
            self._write(rows)
            return
        self._pending.append(rows)
        self._n_pending += len(rows)
        if self._n_pending >= self.chunk_len:
            buf = np.concatenate(self._pending, axis=0)
            m = (len(buf) // self.chunk_len) * self.chunk_len
            self._write(buf[:m])
            rest = buf[m:]
            self._pending = [rest] if len(rest) else []
            self._n_pending = len(rest)

    def _write(self, block: np.ndarray) -> None:
        if len(block) == 0:
            return
        new = self.written + len(block)
        self.arr.resize((new,) + self.row_shape)
        if self._dir is None:
            self.arr[self.written:new] = block
        else:
            for k in range(len(block)):
                row = block[k]
                if row.any():
                    data = row.tobytes() if self._codec is None else self._codec.encode(row)
                    with open(self._dir / f"{self.written + k}{self._tail}", "wb") as f:
                        f.write(data)
        self.written = new

    def flush(self) -> None:
        if self._pending:
            self._write(np.concatenate(self._pending, axis=0))
        self._pending, self._n_pending = [], 0


class DPZarrWriter(StagedWriter):
    """Stream :class:`fte.io.episode.Episode` objects into a Diffusion Policy zarr replay buffer.

    Parameters
    ----------
    path : str or path-like
        Destination ``.zarr`` directory (or ``.zarr.zip``); replaced if it exists, only at close.
    cameras : sequence of str
        Camera names (keys of ``Episode.images``); every episode must have images for each
        (extra cameras of an episode are not written).
    camera_keys : sequence of str, optional
        Dataset key of each camera, written as ``data/rgb_<key>`` (default ``images_<i>``).
    image_shape : (H, W), optional
        Image size; default: taken from the first episode. Every episode must match.
    has_joints : bool, optional
        Write ``data/lowdim_joint_states`` (every episode must then have joints, all with the
        same J). Default: whether the first episode has joints.
    joint_names : sequence of str, optional
        Stored as the ``names`` attribute of ``data/lowdim_joint_states`` (implies
        ``has_joints``; fixes J). Default: the first episode's ``joint_names``.
    compressor : numcodecs codec, optional
        Compressor of the low-dim arrays (default :func:`default_compressor`).
    image_compressor : numcodecs codec, optional
        Compressor of the image arrays (default: ``compressor``); e.g.
        :func:`fte.io.image_codecs.image_compressor` ``("jpegxl", quality)``.
    chunk_frames : int, optional
        Chunk length (rows) of the low-dim arrays. Default: Diffusion Policy's 2 MB target,
        ``ceil(2e6 / row_bytes)`` (50 000 rows for 10 float32).
    attrs : dict, optional
        JSON-serialisable attributes of the root group.
    channel_order : {"rgb", "bgr"}
        Channel order of the stored images (the episodes' images are RGB): ``bgr`` for a robot
        stack that feeds its policy OpenCV images (the Spot rollout of the paper's authors); recorded
        in the root's ``fte`` attributes and each image array's ``channel_order``.

    Examples
    --------
    >>> with DPZarrWriter("demos.zarr", cameras=["front"]) as w:      # doctest: +SKIP
    ...     for ep in episodes:
    ...         w.add_episode(ep)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        cameras: Sequence[str] = (),
        camera_keys: Sequence[str] | None = None,
        image_shape: tuple[int, int] | None = None,
        has_joints: bool | None = None,
        joint_names: Sequence[str] | None = None,
        compressor: Any = None,
        image_compressor: Any = None,
        chunk_frames: int | None = None,
        attrs: Mapping[str, Any] | None = None,
        channel_order: str = "rgb",
    ) -> None:
        zarr = require("zarr", "datasets", "the Diffusion Policy zarr export")

        self.path = Path(path)
        parent = self.path.parent
        if not parent.is_dir():
            raise input_error(self.path, None, f"output directory {str(parent)!r} does not exist")
        if channel_order not in CHANNEL_ORDERS:
            raise input_error(path, "channel_order", f"expected one of {list(CHANNEL_ORDERS)}, got {channel_order!r}")
        self.channel_order = channel_order
        self.cameras = tuple(str(c) for c in cameras)
        if len(set(self.cameras)) != len(self.cameras):
            raise input_error(self.path, "cameras", f"duplicate camera names in {list(self.cameras)}")
        keys = [f"images_{i}" for i in range(len(self.cameras))] if camera_keys is None else camera_keys
        self.camera_keys = tuple(str(k) for k in keys)
        if len(self.camera_keys) != len(self.cameras):
            raise input_error(self.path, "camera_keys", f"{len(self.camera_keys)} keys for {len(self.cameras)} cameras")
        for k in self.camera_keys:
            if not _NAME_RE.match(k):
                raise input_error(self.path, "camera_keys", f"camera key {k!r}: use letters, digits, '_', '-', '.'")
        if len(set(self.camera_keys)) != len(self.camera_keys):
            raise input_error(self.path, "camera_keys", f"duplicate camera keys in {list(self.camera_keys)}")
        self.image_shape = None if image_shape is None else _check_hw(image_shape, self.path)
        self.joint_names = None if joint_names is None else tuple(str(n) for n in joint_names)
        self.has_joints = None if has_joints is None and self.joint_names is None else (
            bool(has_joints) or self.joint_names is not None)
        self.n_joints = None if self.joint_names is None else len(self.joint_names)
        self.object_names: tuple[str, ...] | None = None  # from the first episode (or a merged zarr)
        self.compressor = default_compressor() if compressor is None else compressor
        self.image_compressor = self.compressor if image_compressor is None else image_compressor
        self.rot6d: str | None = None
        self.action_kind: str | None = None
        if chunk_frames is not None and (int(chunk_frames) != chunk_frames or chunk_frames < 1):
            raise input_error(self.path, "chunk_frames", f"expected a positive integer, got {chunk_frames!r}")
        self.chunk_frames = None if chunk_frames is None else int(chunk_frames)
        self._attrs = dict(attrs or {})
        self._ends: list[int] = []
        self._total = 0
        self._app: dict[str, _Appender] = {}
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=parent))
        try:
            self._root = zarr.open_group(str(self._tmp), mode="w", zarr_format=2)
            self._data = self._root.create_group("data")
            self._meta = self._root.create_group("meta")
        except BaseException:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise

    @property
    def n_episodes(self) -> int:
        """Episodes added so far."""
        return len(self._ends)

    @property
    def n_frames(self) -> int:
        """Rows (samples) added so far, ``ΣT``."""
        return self._total

    def _chunk_len(self, row_shape: tuple[int, ...], itemsize: int) -> int:
        if self.chunk_frames is not None:
            return self.chunk_frames
        row_bytes = itemsize * int(np.prod(row_shape))
        return max(1, math.ceil(TARGET_CHUNK_BYTES / row_bytes))

    def _array(self, name: str, row_shape: tuple[int, ...], dtype, chunk_len: int, attrs=None,
               compressor=None, direct: bool = False) -> _Appender:
        arr = self._data.create_array(
            name,
            shape=(0,) + row_shape,
            chunks=(chunk_len,) + row_shape,
            dtype=dtype,
            compressors=self.compressor if compressor is None else compressor,
            fill_value=0,
        )
        if attrs:
            arr.attrs.update(attrs)
        return _Appender(arr, chunk_len, row_shape, dtype, chunk_dir=self._tmp / "data" / name if direct else None)

    def _create_arrays(self, ep: Episode) -> None:
        f32 = np.dtype(np.float32)
        conv = convention_attrs(self.action_kind, self.rot6d)
        self._app["action"] = self._array(
            "action", (ACTION_DIM,), f32, self._chunk_len((ACTION_DIM,), 4),
            {"names": list(action_names(self.action_kind, self.rot6d)), "layout": conv["action_layout"],
             "rot6d": self.rot6d},
        )
        self._app["lowdim_ee_states"] = self._array(
            "lowdim_ee_states", (STATE_DIM,), f32, self._chunk_len((STATE_DIM,), 4),
            {"names": list(state_names(self.rot6d)), "layout": conv["state_layout"], "rot6d": self.rot6d},
        )
        if self.has_joints:
            j = self.n_joints
            attrs = {"names": list(self.joint_names)} if self.joint_names else None
            self._app["lowdim_joint_states"] = self._array(
                "lowdim_joint_states", (j,), f32, self._chunk_len((j,), 4), attrs
            )
        for nm in self.object_names or ():
            self._app[f"lowdim_object_{nm}"] = self._array(
                f"lowdim_object_{nm}", (7,), f32, self._chunk_len((7,), 4),
                {"names": ["x", "y", "z", "qx", "qy", "qz", "qw"], "object": nm})
        for c, k in zip(self.cameras, self.camera_keys):
            h, w = self.image_shape
            self._app[f"rgb_{k}"] = self._array(f"rgb_{k}", (h, w, 3), np.dtype(np.uint8), 1,
                                                {"camera": c, "key": k, "channel_order": self.channel_order},
                                                compressor=self.image_compressor,
                                                direct=True)

    def _check(self, ep: Episode) -> None:
        where = f"{self.path}[episode {len(self._ends)}]"
        if not isinstance(ep, Episode):
            raise input_error(where, None, f"expected an Episode, got {type(ep).__name__}")
        for c in self.cameras:
            if c not in ep.images:
                raise input_error(where, f"images[{c!r}]", f"missing camera (episode has {list(ep.images)})")
            shape = ep.images[c].shape[1:3]
            if self.image_shape is None:
                self.image_shape = (int(shape[0]), int(shape[1]))
            if tuple(shape) != tuple(self.image_shape):
                raise input_error(where, f"images[{c!r}]", f"frames are {tuple(shape)}, expected {self.image_shape}")
        self.rot6d, self.action_kind = episode_layout((self.rot6d, self.action_kind), ep, where)
        if self.has_joints is None:
            self.has_joints = ep.joints is not None
        if self.has_joints and self.joint_names is None and not self._ends and ep.joint_names:
            self.joint_names = tuple(ep.joint_names)
        if self.has_joints:
            if ep.joints is None:
                raise input_error(where, "joints", "the writer has joints but this episode has none")
            if self.n_joints is None:
                self.n_joints = int(ep.joints.shape[1])
            if ep.joints.shape[1] != self.n_joints:
                raise input_error(where, "joints", f"{ep.joints.shape[1]} columns, expected {self.n_joints}")
        elif ep.joints is not None:
            raise input_error(where, "joints", "this episode has joints but the writer has none "
                                               "(has_joints=False, or the first episode had none)")
        if self.object_names is None:
            self.object_names = tuple(ep.object_names)
            for nm in self.object_names:
                if not _NAME_RE.match(nm):
                    raise input_error(where, "object_names", f"object {nm!r}: use letters, digits, '_', '-', '.'")
        if tuple(ep.object_names) != self.object_names:
            raise input_error(where, "objects", f"objects {list(ep.object_names)}, expected {list(self.object_names)}")

    def add_episode(self, ep: Episode) -> None:
        """Append one episode (its rows, images and a new ``episode_ends`` entry)."""
        self._check_open()
        self._check(ep)
        if not self._app:
            self._create_arrays(ep)
        self._app["action"].append(ep.actions)
        self._app["lowdim_ee_states"].append(ep.lowdim_ee_states)
        if self.has_joints:
            self._app["lowdim_joint_states"].append(ep.joints.astype(np.float32))
        for j, nm in enumerate(self.object_names):
            self._app[f"lowdim_object_{nm}"].append(ep.objects[:, j].astype(np.float32))
        for c, k in zip(self.cameras, self.camera_keys):
            im = ep.images[c]
            self._app[f"rgb_{k}"].append(np.ascontiguousarray(im[..., ::-1]) if self.channel_order == "bgr" else im)
        self._total += ep.n
        self._ends.append(self._total)

    def append_zarr(self, src: str | os.PathLike) -> int:
        """Append every episode of a finished zarr that a writer with the same settings wrote.

        Low-dim rows are read and appended (the same float32 values); image chunks, one per
        frame, are hard-linked (or copied) as they were encoded, so nothing is encoded again and
        the result is the file one writer given all the episodes would have written. The merge of
        a sharded run uses it. Returns the number of episodes appended.
        """
        import zarr

        self._check_open()
        s = zarr.open_group(str(src), mode="r", zarr_format=2)
        info = dict(s.attrs).get("fte", {})
        if self.cameras and info.get("channel_order", "rgb") != self.channel_order:
            raise input_error(src, "channel_order", f"images stored {info.get('channel_order', 'rgb')}, this writer "
                                                    f"stores {self.channel_order}")
        if tuple(info.get("cameras", ())) != self.cameras or tuple(info.get("camera_keys", ())) != self.camera_keys:
            raise input_error(src, "cameras", f"cameras {info.get('cameras')} / keys {info.get('camera_keys')} differ "
                                              f"from this writer's {list(self.cameras)} / {list(self.camera_keys)}")
        ends = np.asarray(s["meta/episode_ends"][:], dtype=np.int64)
        if not len(ends):
            return 0
        kind, rot6d = info["action"], info["rot6d"]
        if self.rot6d is None:
            self.rot6d, self.action_kind = rot6d, kind
        if (rot6d, kind) != (self.rot6d, self.action_kind):
            raise input_error(src, "rot6d/action_kind", f"({rot6d}, {kind}) differs from ({self.rot6d}, {self.action_kind})")
        has_j = info.get("joint_states") != "absent"
        if self.has_joints is None:
            self.has_joints = has_j
            if has_j and self.joint_names is None and info.get("joint_names"):
                self.joint_names = tuple(info["joint_names"])
        if has_j != bool(self.has_joints):
            raise input_error(src, "joints", "joint states present in one zarr and absent in the other")
        names = tuple(info.get("object_names", ()))
        if self.object_names is None:
            self.object_names = names
        if names != self.object_names:
            raise input_error(src, "objects", f"objects {list(names)} differ from this writer's {list(self.object_names)}")
        data = s["data"]
        if has_j and self.n_joints is None:
            self.n_joints = int(data["lowdim_joint_states"].shape[1])
        if self.cameras and self.image_shape is None:
            self.image_shape = tuple(int(v) for v in data[f"rgb_{self.camera_keys[0]}"].shape[1:3])
        if not self._app:
            self._create_arrays(None)
        m = int(ends[-1])
        for name, app in self._app.items():
            if not name.startswith("rgb_"):
                app.append(data[name][:])
                continue
            # One chunk per frame: chunk k of the source becomes chunk written + k here.
            sep = data[name].metadata.dimension_separator or "."
            tail = sep.join("0" * 3)
            sdir, ddir = Path(src) / "data" / name, self._tmp / "data" / name
            ddir.mkdir(parents=True, exist_ok=True)
            for k in range(m):
                a, b = sdir / f"{k}{sep}{tail}", ddir / f"{app.written + k}{sep}{tail}"
                if a.exists():  # an all-zero frame has no chunk (the fill value)
                    try:
                        os.link(a, b)
                    except OSError:
                        shutil.copyfile(a, b)
            app.written += m
            app.arr.resize((app.written,) + app.row_shape)
        self._ends.extend((ends + self._total).tolist())
        self._total += m
        return len(ends)

    def _finish(self) -> None:
        # Flush the buffered rows, write meta/episode_ends and the attributes, consolidate.
        import zarr

        if not self._ends:
            raise FteError(f"{self.path}: no episodes were added; nothing written")
        for a in self._app.values():
            a.flush()
        ends = np.asarray(self._ends, dtype=np.int64)
        arr = self._meta.create_array(
            "episode_ends", shape=ends.shape, chunks=ends.shape, dtype=np.int64, compressors=None, fill_value=0
        )
        arr[:] = ends
        self._root.attrs.update({
            "fte": {"writer": "fte.io.zarr_dp.DPZarrWriter", "n_episodes": len(ends), "n_frames": int(ends[-1]),
                    "cameras": list(self.cameras), "camera_keys": list(self.camera_keys),
                    "rgb_keys": {c: f"rgb_{k}" for c, k in zip(self.cameras, self.camera_keys)},
                    **convention_attrs(self.action_kind, self.rot6d),
                    "joint_states": "data/lowdim_joint_states" if self.has_joints else "absent",
                    "joint_names": list(self.joint_names or ()),
                    "object_names": list(self.object_names or ()),
                    "image_codec": _codec_id(self.image_compressor) if self.cameras else None,
                    "channel_order": self.channel_order},
            **self._attrs,
        })
        zarr.consolidate_metadata(str(self._tmp), zarr_format=2)

    def _release(self) -> None:
        # After a failed write (a full disk), zarr's other chunk writes of that call are still
        # running on its event loop: let them end before the temporary is removed, or they
        # recreate files in it and die pending at exit ("Task was destroyed but it is pending!").
        _drain_zarr_loop()

    def _publish(self) -> None:
        if self.path.name.endswith(".zip"):
            self._finish_zip()
        else:
            move_into_place(self._tmp, self.path)

    def _finish_zip(self) -> None:
        fd, tmpzip = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        os.close(fd)
        try:
            # Stored, not deflated: chunks are already compressed and zarr's ZipStore reads either.
            with zipfile.ZipFile(tmpzip, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as z:
                for dirpath, _, files in os.walk(self._tmp):
                    for fn in sorted(files):
                        full = Path(dirpath) / fn
                        z.write(full, arcname=full.relative_to(self._tmp).as_posix())
            move_into_place(tmpzip, self.path)
        except BaseException:
            Path(tmpzip).unlink(missing_ok=True)
            raise
        shutil.rmtree(self._tmp, ignore_errors=True)



class FrameReader:
    """Rows of the one-row-per-chunk arrays of a zarr (v2, directory) written here, read from the
    chunk files directly (missing chunk: the fill value), the arrays zarr reads, without its
    per-chunk overhead. The merge of a sharded run reads its frames back this way.

    Parameters
    ----------
    root : path of the zarr group (e.g. ``dataset.zarr``; register the jpegxl codec first for one
        that uses it, :func:`fte.io.image_codecs.register_codecs`)
    """

    def __init__(self, root: str | os.PathLike) -> None:
        import zarr

        self.root = Path(root)
        self.group = zarr.open_group(str(self.root), mode="r", zarr_format=2)
        self._meta: dict[str, tuple] = {}
        #: Channel order of the stored images (``rgb`` for zarrs written before it was recorded).
        self.channel_order = str(dict(self.group.attrs.get("fte", {})).get("channel_order", "rgb"))

    def read(self, name: str, start: int, stop: int) -> np.ndarray:
        """Rows ``start:stop`` of ``data/<name>`` as an array (rows, *row_shape)."""
        if name not in self._meta:
            md = self.group["data"][name].metadata
            if md.chunks[0] != 1 or tuple(md.chunks[1:]) != tuple(md.shape[1:]) or md.filters or md.order != "C":
                raise input_error(self.root, name, "expected one row per chunk, no filters, C order")
            sep = md.dimension_separator or "."
            dtype = np.dtype(md.dtype.to_native_dtype())
            self._meta[name] = (md.compressor, sep + sep.join("0" * (len(md.shape) - 1)), tuple(md.shape[1:]), dtype,
                                int(md.shape[0]), md.fill_value)
        codec, tail, row_shape, dtype, n, fill = self._meta[name]
        if not (0 <= start <= stop <= n):
            raise input_error(self.root, name, f"rows {start}:{stop} outside 0:{n}")
        out = np.empty((stop - start,) + row_shape, dtype)
        d = self.root / "data" / name
        for k in range(start, stop):
            try:
                data = (d / f"{k}{tail}").read_bytes()
            except FileNotFoundError:
                out[k - start] = fill
                continue
            raw = data if codec is None else codec.decode(data)
            out[k - start] = np.frombuffer(raw, dtype).reshape(row_shape)
        return out


def _drain_zarr_loop(timeout: float = 30.0) -> None:
    """Wait for every task on zarr's event loop (its background thread) to finish."""
    import asyncio

    try:
        from zarr.core.sync import _get_loop

        loop = _get_loop()
    except Exception:  # another zarr version, or no loop yet: nothing pending
        return

    async def drain():
        me = asyncio.current_task()
        while True:
            rest = [t for t in asyncio.all_tasks() if t is not me and not t.done()]
            if not rest:
                return
            await asyncio.gather(*rest, return_exceptions=True)

    if loop.is_running():
        try:
            asyncio.run_coroutine_threadsafe(drain(), loop).result(timeout)
        except Exception:  # already failing; the temporary goes anyway
            pass


def _codec_id(codec) -> str | None:
    if codec is None:
        return None
    try:
        return str(codec.get_config()["id"])
    except Exception:  # a codec without numcodecs' config interface
        return type(codec).__name__


def _check_hw(shape, where) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in shape)
    except (TypeError, ValueError):
        raise input_error(where, "image_shape", f"expected (H, W), got {shape!r}") from None
    if h < 1 or w < 1:
        raise input_error(where, "image_shape", f"expected positive (H, W), got {shape!r}")
    return h, w


def write_dp_zarr(path: str | os.PathLike, episodes, **kwargs) -> int:
    """Write episodes to a Diffusion Policy zarr in one call; returns the number of frames.

    ``kwargs`` go to :class:`DPZarrWriter`; ``cameras`` defaults to the first episode's cameras
    (and ``has_joints`` to whether it has joints).
    """
    it = iter(episodes)
    try:
        first = next(it)
    except StopIteration:
        raise input_error(path, "episodes", "no episodes given") from None
    kwargs.setdefault("cameras", list(first.images))
    with DPZarrWriter(path, **kwargs) as w:
        w.add_episode(first)
        for ep in it:
            w.add_episode(ep)
        return w.n_frames
