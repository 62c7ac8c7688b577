"""LeRobot dataset v3.0: a streaming, atomic writer (pyarrow + PyAV, without the lerobot package).

Layout written (as ``LeRobotDataset`` / ``LeRobotDatasetMetadata`` of lerobot's v3.0 code load it)::

    meta/info.json                      codebase_version "v3.0", fps, features, path templates, totals
    meta/stats.json                     per feature: min, max, mean, std, count, q01 q10 q50 q90 q99
    meta/tasks.parquet                  task_index (int64), task strings as the pandas index "task"
    meta/fte.json                       fte's own record (lerobot ignores it): camera names and
                                        dataset keys, rot6d / action layouts, joint states
    meta/episodes/chunk-000/file-000.parquet   one row per episode (indices, video spans, stats/…)
    data/chunk-CCC/file-FFF.parquet     one row per frame, one row group per episode
    videos/observation.images.<cam>/chunk-CCC/file-FFF.mp4   all episodes of a camera, back to back

What is matched (against lerobot 0.6.1's source; ``tests/test_lerobot_meta.py`` checks the
keys and types of every metadata file against a fixture taken from it), from lerobot's
``src/lerobot/datasets/utils.py`` (``DEFAULT_DATA_PATH``,
``DEFAULT_VIDEO_PATH``, ``DEFAULT_EPISODES_PATH``, ``DEFAULT_TASKS_PATH``, ``DEFAULT_FEATURES``,
``create_empty_dataset_info``, ``update_chunk_file_indices``, ``load_tasks``),
``lerobot_dataset.py`` (``CODEBASE_VERSION = "v3.0"``, ``save_episode``,
``_save_episode_data``, ``_save_episode_video``, ``_save_episode_metadata``, ``_query_videos``),
``compute_stats.py`` (``compute_episode_stats``, ``aggregate_feature_stats``, ``DEFAULT_QUANTILES``)
and ``video_utils.py`` (``encode_video_frames``, ``get_video_info``):

* ``info.json`` keys of ``create_empty_dataset_info`` (``codebase_version``, ``robot_type``,
  ``total_episodes``, ``total_frames``, ``total_tasks``, ``chunks_size``,
  ``data_files_size_in_mb``, ``video_files_size_in_mb``, ``fps``, ``splits`` = ``{"train":
  "0:E"}``, ``data_path``, ``video_path``, ``features``); the five default features
  (``timestamp`` float32, ``frame_index``, ``episode_index``, ``index``, ``task_index`` int64,
  shape ``[1]``); video features ``dtype "video"``, shape ``[H, W, 3]``, names ``["height",
  "width", "channels"]`` and the ``info`` block of ``get_video_info`` read back from the
  written mp4 (``video.height``, ``video.width``, ``video.codec``, ``video.pix_fmt``,
  ``video.fps``, ``video.channels``, ``has_audio``) followed by the encoder settings as
  ``get_video_info(path, video_encoder)`` records a ``VideoEncoderConfig`` (``video.g``,
  ``video.crf``, ``video.preset``, ``video.fast_decode``, ``video.video_backend``,
  ``video.extra_options``) and ``is_depth_map`` (``configs/video.py``, ``video_utils.py``).
* the task objects' poses, when the episodes have them, as ``observation.environment_state``
  (float32, 7 per object: ``<name>.x .. <name>.qw``), lerobot's key for the environment's state;
* arm joints, when the episodes have them, as ``observation.state.joint_position`` (float32,
  ``names`` = joint names), the key of Hugging Face's own DROID port; lerobot's
  ``dataset_to_policy_features`` types it as a state feature. Without joints the feature is
  absent and ``meta/fte.json`` says ``"joint_states": "absent"``.
* ``names`` of ``observation.state`` and ``action`` spell the layout (``eef_R10`` is row 1,
  column 0 of the rotation matrix; ``delta_*`` or ``target_*`` actions, :mod:`fte.io.actions`).
* data columns in feature order; 1-D float features as fixed-size lists (the arrow type of
  ``datasets.Sequence(length=D)``, which ``get_hf_features_from_features`` asks for), with the
  ``huggingface`` schema metadata ``datasets`` 4.x writes (``Sequence`` serialises as
  ``"_type": "List"``); snappy compression, dictionary encoding.
* episode rows with ``episode_index``, ``tasks`` (list of str), ``length``,
  ``data/chunk_index``, ``data/file_index``, ``dataset_from_index``, ``dataset_to_index``,
  ``videos/<key>/{chunk_index,file_index,from_timestamp,to_timestamp}``,
  ``stats/<feature>/<stat>`` (``flatten_dict({"stats": ...})``) and
  ``meta/episodes/{chunk_index,file_index}``. A camera's episodes follow each other in one
  stream, so ``from_timestamp`` is the frame offset of the episode in its file over ``fps``
  (lerobot's running sum of episode durations) and ``from_timestamp + timestamp`` is the pts
  of each frame (how ``_query_videos`` seeks).
* ``tasks.parquet`` as ``pandas.DataFrame({"task_index": ...}, index=pd.Index(tasks,
  name="task")).to_parquet`` writes it (``save_episode_tasks``): columns ``task_index``, ``task``
  and the ``pandas`` schema metadata naming ``task`` as the index, so ``pd.read_parquet`` gives
  the task strings back as the index (``load_tasks``) and HF ``datasets`` sees a ``task`` column.
* stats: per episode over all its frames, images per channel scaled to 0..1 with shape
  ``(3, 1, 1)``; the dataset's as ``aggregate_feature_stats`` combines them (count-weighted
  means, parallel-variance std, count-weighted quantiles). Unlike lerobot, image stats use every
  frame (exact, from a 256-bin histogram), not a subsample, so ``count`` is the frame count.
* video: lerobot's encoder settings (``pix_fmt yuv420p``, ``g`` = 2 so every other frame is a
  key frame for fast random access), ``crf`` 18 for h264 / 23 for hevc / 30 for AV1 by default;
  files roll over to the next ``file-FFF`` (and ``chunk-CCC`` after ``chunks_size`` files) past
  ``video_files_size_in_mb`` / ``data_files_size_in_mb`` (lerobot's defaults 200 and 100 MB).

Streaming: each camera's container stays open across episodes, frames go to the encoder as
each episode arrives, rows go through a ``pyarrow.parquet.ParquetWriter``; what is kept
between episodes is a few running sums per feature, so memory does not grow with the number of
episodes. All files are written under a temporary directory beside ``root`` that is renamed
onto it at :meth:`LeRobotWriter.close`; on an exception nothing is left.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np

from ..errors import FteError, input_error
from ..extras import require
from .actions import ACTION_DIM, STATE_DIM, action_names, convention_attrs, state_names
from .writer import StagedWriter
from .episode import Episode, episode_layout

__all__ = [
    "LeRobotWriter",
    "write_lerobot",
    "CODEBASE_VERSION",
    "DEFAULT_STATE_NAMES",
    "DEFAULT_ACTION_NAMES",
    "available_codecs",
]

CODEBASE_VERSION = "v3.0"
DEFAULT_CHUNK_SIZE = 1000
DEFAULT_DATA_FILE_SIZE_IN_MB = 100
DEFAULT_VIDEO_FILE_SIZE_IN_MB = 200
CHUNK_FILE_PATTERN = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DEFAULT_DATA_PATH = "data/" + CHUNK_FILE_PATTERN + ".parquet"
DEFAULT_VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE_PATTERN + ".mp4"
DEFAULT_EPISODES_PATH = "meta/episodes/" + CHUNK_FILE_PATTERN + ".parquet"
DEFAULT_TASKS_PATH = "meta/tasks.parquet"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)

#: Names of the 10 ``observation.state`` columns (:attr:`Episode.lowdim_ee_states`), default layout.
DEFAULT_STATE_NAMES = state_names("columns")
#: Names of the 10 ``action`` columns (:func:`fte.io.actions.actions_from_poses`), default layout.
DEFAULT_ACTION_NAMES = action_names("delta", "columns")
#: Feature key of the arm joint positions (Hugging Face's DROID port uses it).
JOINT_FEATURE = "observation.state.joint_position"
#: Feature key of the task objects' poses (lerobot's key for the environment's state).
OBJECTS_FEATURE = "observation.environment_state"
FTE_META_PATH = "meta/fte.json"
_DEFAULT_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
# Our codec names -> PyAV encoders to try, in order, and the default crf.
_CODECS = {
    "h264": (("libx264",), 18),
    "hevc": (("libx265",), 23),
    "av1": (("libsvtav1", "libaom-av1"), 30),
}
_ENCODER_ALIASES = {"libx264": "h264", "libx265": "hevc", "libsvtav1": "av1", "libaom-av1": "av1"}
_EPISODE_ROWS_PER_WRITE = 64


def _has_encoder(name: str) -> bool:
    import av

    try:
        av.codec.Codec(name, "w")
    except Exception:  # UnknownCodecError and friends: this build lacks it
        return False
    return True


def available_codecs() -> dict[str, str | None]:
    """Which PyAV encoder each codec name maps to in this build (None: unavailable)."""
    return {k: next((e for e in encs if _has_encoder(e)), None) for k, (encs, _) in _CODECS.items()}


def _update_chunk_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    # lerobot's update_chunk_file_indices
    return (chunk + 1, 0) if file == chunks_size - 1 else (chunk, file + 1)


# ------------------------------------------------------------------------------------------
# stats


def _vector_stats(x: np.ndarray) -> dict[str, np.ndarray]:
    """Stats over the first axis of (T, D) float64 data, each (D,); ``count`` (1,)."""
    out = {
        "min": x.min(axis=0),
        "max": x.max(axis=0),
        "mean": x.mean(axis=0),
        "std": x.std(axis=0),
        "count": np.array([len(x)], dtype=np.int64),
    }
    qs = np.quantile(x, QUANTILES, axis=0)
    for k, q in zip(QUANTILE_KEYS, qs):
        out[k] = q
    return out


@numba.njit(cache=True, nogil=True)
def _rgb_histogram(flat: np.ndarray) -> np.ndarray:
    """(3, 256) pixel counts of (N, 3) uint8 pixels, one pass without widening copies."""
    h = np.zeros((3, 256), dtype=np.int64)
    for i in range(flat.shape[0]):
        h[0, flat[i, 0]] += 1
        h[1, flat[i, 1]] += 1
        h[2, flat[i, 2]] += 1
    return h


def _image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """Per-channel stats of (T, H, W, 3) uint8 frames scaled to 0..1, each (3, 1, 1).

    One 256-bin histogram per channel gives every statistic exactly; quantiles use numpy's
    default linear interpolation between order statistics.
    """
    t = len(frames)
    hist = _rgb_histogram(np.ascontiguousarray(frames).reshape(-1, 3)).astype(np.float64)
    n = hist.sum(axis=1)  # pixels per channel
    v = np.arange(256, dtype=np.float64)
    mean = hist @ v / n
    var = hist @ (v * v) / n - mean**2
    nz = hist > 0
    vmin = np.argmax(nz, axis=1).astype(np.float64)
    vmax = 255.0 - np.argmax(nz[:, ::-1], axis=1)
    cum = np.cumsum(hist, axis=1)
    out = {"min": vmin, "max": vmax, "mean": mean, "std": np.sqrt(np.maximum(var, 0.0))}
    for key, q in zip(QUANTILE_KEYS, QUANTILES):
        h = (n - 1) * q
        lo, hi = np.floor(h), np.ceil(h)
        # value of the k-th smallest pixel = first bin whose cumulative count exceeds k
        vlo = np.array([np.searchsorted(cum[c], lo[c], side="right") for c in range(3)], dtype=np.float64)
        vhi = np.array([np.searchsorted(cum[c], hi[c], side="right") for c in range(3)], dtype=np.float64)
        out[key] = vlo + (h - lo) * (vhi - vlo)
    res = {k: (val / 255.0).reshape(3, 1, 1) for k, val in out.items()}
    res["count"] = np.array([t], dtype=np.int64)
    return res


class _RunningStats:
    """lerobot's ``aggregate_feature_stats`` kept as running sums (constant memory)."""

    def __init__(self) -> None:
        self.n = 0
        self.s1 = self.s2 = self.mn = self.mx = None
        self.q: dict[str, np.ndarray] = {}

    def add(self, st: Mapping[str, np.ndarray]) -> None:
        c = float(st["count"][0])
        m, s = st["mean"], st["std"]
        if self.n == 0:
            self.s1, self.s2 = c * m, c * (s * s + m * m)
            self.mn, self.mx = st["min"].copy(), st["max"].copy()
            self.q = {k: c * st[k] for k in QUANTILE_KEYS}
        else:
            self.s1 = self.s1 + c * m
            self.s2 = self.s2 + c * (s * s + m * m)
            self.mn = np.minimum(self.mn, st["min"])
            self.mx = np.maximum(self.mx, st["max"])
            self.q = {k: self.q[k] + c * st[k] for k in QUANTILE_KEYS}
        self.n += int(st["count"][0])

    def result(self) -> dict[str, np.ndarray]:
        mean = self.s1 / self.n
        out = {
            "min": self.mn,
            "max": self.mx,
            "mean": mean,
            "std": np.sqrt(np.maximum(self.s2 / self.n - mean * mean, 0.0)),
            "count": np.array([self.n], dtype=np.int64),
        }
        out.update({k: v / self.n for k, v in self.q.items()})
        return out


def _tolist(st: Mapping[str, np.ndarray]) -> dict[str, list]:
    return {k: np.asarray(v).tolist() for k, v in st.items()}


# ------------------------------------------------------------------------------------------
# video


@dataclass
class _VideoFile:
    key: str
    chunk: int = 0
    file: int = 0
    frames: int = 0  # frames already in the open file
    container: Any = None
    stream: Any = None
    path: Path | None = None


class LeRobotWriter(StagedWriter):
    """Stream :class:`fte.io.episode.Episode` objects into a LeRobot v3.0 dataset, atomically.

    Parameters
    ----------
    root : str or path-like
        Dataset directory (the one holding ``meta/``); replaced if it exists, only at close.
    fps : int
        Dataset rate, Hz. Episodes must be sampled at it (``median(diff(t))`` within 1 %).
    cameras : sequence of str
        Written as video features ``observation.images.<camera>``.
    camera_keys : sequence of str, optional
        The cameras' dataset keys (demos.h5 ``obs/<key>``, zarr ``rgb_<key>``; default
        ``images_<i>``), recorded in ``meta/fte.json``.
    image_shape : (H, W), optional
        Default: taken from the first episode. Even sizes are required for ``yuv420p``.
    robot_type : str
    default_task : str, optional
        Task of episodes whose ``task`` is empty (otherwise such an episode is refused).
    codec : {"h264", "av1", "hevc"} or a PyAV encoder name
        ``h264`` = libx264; ``av1`` = libsvtav1, else libaom-av1; ``hevc`` = libx265.
    crf : int, optional
        Constant rate factor (default 18 for h264, 23 for hevc, 30 for AV1 as lerobot).
    gop : int
        Key-frame interval ``g`` (lerobot's 2: random access decodes at most one extra frame).
    pix_fmt : str
        Encoder pixel format (lerobot's ``yuv420p``; ``yuv444p`` avoids chroma subsampling
        with h264 but fewer decoders take it).
    encoder_options : dict, optional
        Extra encoder options (e.g. ``{"preset": "veryfast"}`` for libx264, ~2x faster to
        write); they override ``crf`` / ``gop``.
    state_names, action_names : sequence of 10 str, optional
        ``names`` of ``observation.state`` / ``action`` (default: spelled from the episodes'
        layout, :func:`fte.io.actions.state_names`, :func:`fte.io.actions.action_names`).
    has_joints : bool, optional
        Write the episodes' joints as ``observation.state.joint_position`` (float32, J).
        Default: whether the first episode has joints.
    joint_names : sequence of str, optional
        ``names`` of the joint feature (implies ``has_joints``); default: the first episode's
        ``joint_names``, else ``joint_<j>``.
    chunks_size, data_files_size_in_mb, video_files_size_in_mb
        lerobot's file-rollover limits (1000 files per chunk, 100 MB, 200 MB, lerobot 0.6.1's
        defaults), also stored in ``info.json``.
    extra_meta : dict, optional
        More entries of ``meta/fte.json`` (the run's conventions: :mod:`fte.io.conventions`).
        Images are always RGB, LeRobot's convention (``"channel_order": "rgb"``).

    Examples
    --------
    >>> with LeRobotWriter("ds", fps=10, cameras=["front"], default_task="pick") as w:  # doctest: +SKIP
    ...     for ep in episodes:
    ...         w.add_episode(ep)
    """

    def __init__(
        self,
        root: str | os.PathLike,
        *,
        fps: int = 10,
        cameras: Sequence[str] = (),
        camera_keys: Sequence[str] | None = None,
        image_shape: tuple[int, int] | None = None,
        robot_type: str | None = "spot",
        default_task: str | None = None,
        codec: str = "h264",
        crf: int | None = None,
        gop: int | None = 2,
        pix_fmt: str = "yuv420p",
        encoder_options: Mapping[str, str] | None = None,
        state_names: Sequence[str] | None = None,
        action_names: Sequence[str] | None = None,
        has_joints: bool | None = None,
        joint_names: Sequence[str] | None = None,
        chunks_size: int = DEFAULT_CHUNK_SIZE,
        data_files_size_in_mb: float = DEFAULT_DATA_FILE_SIZE_IN_MB,
        video_files_size_in_mb: float = DEFAULT_VIDEO_FILE_SIZE_IN_MB,
        extra_meta: Mapping[str, Any] | None = None,
    ) -> None:
        for m in ("pyarrow", "av"):
            require(m, "datasets", "the LeRobot export")
        self.root = Path(root)
        self._extra_meta = dict(extra_meta or {})
        self.path = self.root
        parent = self.root.parent
        if not parent.is_dir():
            raise input_error(self.root, None, f"output directory {str(parent)!r} does not exist")
        if isinstance(fps, bool) or int(fps) != fps or fps <= 0:
            raise input_error(self.root, "fps", f"expected a positive integer (LeRobot stores int fps), got {fps!r}")
        self.fps = int(fps)
        self.cameras = tuple(str(c) for c in cameras)
        if len(set(self.cameras)) != len(self.cameras):
            raise input_error(self.root, "cameras", f"duplicate camera names in {list(self.cameras)}")
        for c in self.cameras:
            if not c or "/" in c:
                raise input_error(self.root, "cameras", f"invalid camera name {c!r} (no '/', as lerobot requires)")
        self.video_keys = tuple(f"observation.images.{c}" for c in self.cameras)
        keys = [f"images_{i}" for i in range(len(self.cameras))] if camera_keys is None else camera_keys
        self.camera_keys = tuple(str(k) for k in keys)
        if len(self.camera_keys) != len(self.cameras) or len(set(self.camera_keys)) != len(self.camera_keys):
            raise input_error(self.root, "camera_keys", f"expected {len(self.cameras)} distinct keys, "
                                                        f"got {list(self.camera_keys)}")
        self.image_shape = None if image_shape is None else self._check_hw(image_shape)
        self.robot_type = robot_type
        self.default_task = default_task or None
        self.encoder, self.codec = self._resolve_codec(codec)
        self.crf = _CODECS[self.codec][1] if crf is None else int(crf)
        self.gop = None if gop is None else int(gop)
        self.pix_fmt = str(pix_fmt)
        self.encoder_options = {str(k): str(v) for k, v in (encoder_options or {}).items()}
        self._state_names = None if state_names is None else self._names(state_names, None, STATE_DIM, "state_names")
        self._action_names = None if action_names is None else self._names(action_names, None, ACTION_DIM,
                                                                            "action_names")
        self.rot6d: str | None = None
        self.action_kind: str | None = None
        self.joint_names = None if joint_names is None else tuple(str(n) for n in joint_names)
        self.has_joints = None if has_joints is None and self.joint_names is None else (
            bool(has_joints) or self.joint_names is not None)
        self.object_names: tuple[str, ...] | None = None  # from the first episode
        if int(chunks_size) < 1:
            raise input_error(self.root, "chunks_size", f"expected a positive integer, got {chunks_size!r}")
        self.chunks_size = int(chunks_size)
        self.data_files_size_in_mb = data_files_size_in_mb
        self.video_files_size_in_mb = video_files_size_in_mb

        self._tasks: dict[str, int] = {}
        self._n_eps = 0
        self._n_frames = 0
        self._stats: dict[str, _RunningStats] = {}
        self._data_writer = None
        self._schema = None
        self._data_loc = (0, 0)
        self._data_bytes = 0
        self._ep_writer = None
        self._ep_rows: list[dict] = []
        self._ep_schema = None
        self._videos = {k: _VideoFile(k) for k in self.video_keys}
        self._tmp = Path(tempfile.mkdtemp(prefix=f".{self.root.name}.", suffix=".tmp", dir=parent))

    # construction helpers -----------------------------------------------------------------
    def _check_hw(self, shape) -> tuple[int, int]:
        try:
            h, w = (int(v) for v in shape)
        except (TypeError, ValueError):
            raise input_error(self.root, "image_shape", f"expected (H, W), got {shape!r}") from None
        if h < 2 or w < 2:
            raise input_error(self.root, "image_shape", f"expected (H, W) of at least 2 pixels, got {shape!r}")
        return h, w

    def _resolve_codec(self, codec: str) -> tuple[str, str]:
        c = str(codec).lower()
        if c in _ENCODER_ALIASES:
            if not _has_encoder(c):
                raise input_error(self.root, "codec", f"encoder {c!r} is not in this PyAV build ({available_codecs()})")
            return c, _ENCODER_ALIASES[c]
        if c not in _CODECS:
            raise input_error(self.root, "codec", f"unknown codec {codec!r}; expected one of {sorted(_CODECS)}")
        for enc in _CODECS[c][0]:
            if _has_encoder(enc):
                return enc, c
        raise input_error(self.root, "codec", f"no {c} encoder in this PyAV build (tried {_CODECS[c][0]})")

    def _names(self, names, default, n, field) -> tuple[str, ...]:
        out = tuple(default if names is None else (str(v) for v in names))
        if len(out) != n:
            raise input_error(self.root, field, f"expected {n} names, got {len(out)}")
        return out

    @property
    def n_episodes(self) -> int:
        """Episodes added so far."""
        return self._n_eps

    @property
    def n_frames(self) -> int:
        """Frames added so far."""
        return self._n_frames

    @property
    def tasks(self) -> dict[str, int]:
        """Task string -> task_index, in order of first use."""
        return dict(self._tasks)

    @property
    def state_names(self) -> tuple[str, ...]:
        """``names`` of ``observation.state`` (spelled from the layout once the first episode is in)."""
        return self._state_names or state_names(self.rot6d or "columns")

    @property
    def action_names(self) -> tuple[str, ...]:
        """``names`` of ``action``."""
        return self._action_names or action_names(self.action_kind or "delta", self.rot6d or "columns")

    # features / schema --------------------------------------------------------------------
    def _features(self) -> dict[str, dict]:
        f: dict[str, dict] = {
            "observation.state": {"dtype": "float32", "shape": [STATE_DIM], "names": list(self.state_names)},
            "action": {"dtype": "float32", "shape": [ACTION_DIM], "names": list(self.action_names)},
        }
        if self.has_joints:
            f[JOINT_FEATURE] = {"dtype": "float32", "shape": [len(self.joint_names)],
                                "names": list(self.joint_names)}
        if self.object_names:
            f[OBJECTS_FEATURE] = {"dtype": "float32", "shape": [7 * len(self.object_names)],
                                  "names": [f"{nm}.{c}" for nm in self.object_names
                                            for c in ("x", "y", "z", "qx", "qy", "qz", "qw")]}
        for k in self.video_keys:
            h, w = self.image_shape
            f[k] = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
        for k, v in _DEFAULT_FEATURES.items():
            f[k] = dict(v)
        return f

    def _data_schema(self):
        import pyarrow as pa

        fields, hf = [], {}
        for k, ft in self._features().items():
            if ft["dtype"] == "video":
                continue
            scalar = pa.float32() if ft["dtype"] == "float32" else pa.int64()
            if ft["shape"] == [1]:
                fields.append(pa.field(k, scalar))
                hf[k] = {"dtype": ft["dtype"], "_type": "Value"}
            else:
                fields.append(pa.field(k, pa.list_(scalar, ft["shape"][0])))
                hf[k] = {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": ft["shape"][0],
                         "_type": "List"}
        meta = {b"huggingface": json.dumps({"info": {"features": hf}}).encode()}
        return pa.schema(fields, metadata=meta)

    # episode ------------------------------------------------------------------------------
    def _check(self, ep: Episode) -> str:
        where = f"{self.root}[episode {self._n_eps}]"
        if not isinstance(ep, Episode):
            raise input_error(where, None, f"expected an Episode, got {type(ep).__name__}")
        for c in self.cameras:
            if c not in ep.images:
                raise input_error(where, f"images[{c!r}]", f"missing camera (episode has {list(ep.images)})")
            shape = tuple(int(s) for s in ep.images[c].shape[1:3])
            if self.image_shape is None:
                self.image_shape = self._check_hw(shape)
            if shape != self.image_shape:
                raise input_error(where, f"images[{c!r}]", f"frames are {shape}, expected {self.image_shape}")
        if self.cameras and self.pix_fmt in ("yuv420p", "yuv422p") and any(s % 2 for s in self.image_shape):
            raise input_error(where, "images", f"{self.pix_fmt} needs even (H, W), got {self.image_shape}")
        self.rot6d, self.action_kind = episode_layout((self.rot6d, self.action_kind), ep, where)
        if self.has_joints is None:
            self.has_joints = ep.joints is not None
        if self.has_joints and self.joint_names is None and ep.joints is not None:
            self.joint_names = tuple(ep.joint_names) or tuple(f"joint_{j}" for j in range(ep.joints.shape[1]))
        if self.has_joints:
            if ep.joints is None or ep.joints.shape[1] != len(self.joint_names):
                got = None if ep.joints is None else ep.joints.shape[1]
                raise input_error(where, "joints", f"expected {len(self.joint_names)} joint columns, got {got}")
        elif ep.joints is not None:
            raise input_error(where, "joints", "this episode has joints but the writer has none "
                                               "(has_joints=False, or the first episode had none)")
        if self.object_names is None:
            self.object_names = tuple(ep.object_names)
        if tuple(ep.object_names) != self.object_names:
            raise input_error(where, "objects", f"objects {list(ep.object_names)}, expected {list(self.object_names)}")
        if ep.n > 1:
            dt = float(np.median(np.diff(ep.t)))
            if abs(dt * self.fps - 1.0) > 0.01:
                raise input_error(where, "t", f"sampled every {dt:.6g} s, but the dataset is {self.fps} fps "
                                              f"(use fte.io.episode.resample_episode)")
        task = ep.task or self.default_task
        if not task:
            raise input_error(where, "task", "empty task and no default_task given")
        return task

    def add_episode(self, ep: Episode) -> None:
        """Append one episode: its frames to the data file, its images to each camera's video,
        its row (indices, video spans, stats) to the episodes table."""
        self._check_open()
        task = self._check(ep)
        task_index = self._tasks.setdefault(task, len(self._tasks))
        ep_index, start, n = self._n_eps, self._n_frames, ep.n

        cols = {
            "observation.state": ep.lowdim_ee_states,
            "action": ep.actions.astype(np.float32),
        }
        if self.has_joints:
            cols[JOINT_FEATURE] = ep.joints.astype(np.float32)
        if self.object_names:
            cols[OBJECTS_FEATURE] = ep.objects.reshape(n, -1).astype(np.float32)
        frame_index = np.arange(n, dtype=np.int64)
        cols["timestamp"] = (frame_index / self.fps).astype(np.float32)
        cols["frame_index"] = frame_index
        cols["episode_index"] = np.full(n, ep_index, dtype=np.int64)
        cols["index"] = start + frame_index
        cols["task_index"] = np.full(n, task_index, dtype=np.int64)

        row: dict[str, Any] = {"episode_index": ep_index, "tasks": [task], "length": n}
        row.update(self._write_data(cols))
        row["dataset_from_index"], row["dataset_to_index"] = start, start + n
        for c, key in zip(self.cameras, self.video_keys):
            row.update(self._write_video(key, ep.images[c]))

        ep_stats: dict[str, dict[str, np.ndarray]] = {}
        for k, v in cols.items():
            a = np.asarray(v, dtype=np.float64)
            ep_stats[k] = _vector_stats(a[:, None] if a.ndim == 1 else a)
        for c, key in zip(self.cameras, self.video_keys):
            ep_stats[key] = _image_stats(ep.images[c])
        # stats/<feature>/<stat> columns in feature order, as flatten_dict({"stats": ...})
        for k in self._features():
            if k in ep_stats:
                for s, v in ep_stats[k].items():
                    row[f"stats/{k}/{s}"] = np.asarray(v).tolist()
                self._stats.setdefault(k, _RunningStats()).add(ep_stats[k])
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
        self._ep_rows.append(row)
        if len(self._ep_rows) >= _EPISODE_ROWS_PER_WRITE:
            self._flush_episode_rows()
        self._n_eps += 1
        self._n_frames += n

    def _write_data(self, cols: Mapping[str, np.ndarray]) -> dict[str, int]:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self._schema is None:
            self._schema = self._data_schema()
        schema = self._schema
        arrays = []
        for fld in schema:
            v = cols[fld.name]
            if pa.types.is_fixed_size_list(fld.type):
                flat = pa.array(np.ascontiguousarray(v).ravel(), type=fld.type.value_type)
                arrays.append(pa.FixedSizeListArray.from_arrays(flat, fld.type.list_size))
            else:
                arrays.append(pa.array(v, type=fld.type))
        table = pa.Table.from_arrays(arrays, schema=schema)
        if self._data_writer is not None and self._data_bytes >= self.data_files_size_in_mb * 1024**2:
            self._data_writer.close()
            self._data_writer = None
            self._data_loc = _update_chunk_file(*self._data_loc, self.chunks_size)
            self._data_bytes = 0
        if self._data_writer is None:
            c, f = self._data_loc
            path = self._tmp / DEFAULT_DATA_PATH.format(chunk_index=c, file_index=f)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=True)
        # one row group per episode, as lerobot's recording writer
        self._data_writer.write_table(table, row_group_size=max(len(table), 1))
        self._data_bytes += table.nbytes  # uncompressed estimate of the file size
        return {"data/chunk_index": self._data_loc[0], "data/file_index": self._data_loc[1]}

    def _open_video(self, v: _VideoFile) -> None:
        import av

        v.path = self._tmp / DEFAULT_VIDEO_PATH.format(video_key=v.key, chunk_index=v.chunk, file_index=v.file)
        v.path.parent.mkdir(parents=True, exist_ok=True)
        opts = {"crf": str(self.crf)}
        if self.gop is not None:
            opts["g"] = str(self.gop)
        opts.update(self.encoder_options)
        v.container = av.open(str(v.path), mode="w")
        h, w = self.image_shape
        v.stream = v.container.add_stream(self.encoder, rate=self.fps, options=opts)
        v.stream.width, v.stream.height, v.stream.pix_fmt = w, h, self.pix_fmt
        v.frames = 0

    def _close_video(self, v: _VideoFile) -> None:
        if v.container is None:
            return
        try:
            for pkt in v.stream.encode(None):  # flush the encoder
                v.container.mux(pkt)
        finally:
            v.container.close()
            v.container = v.stream = None

    def _write_video(self, key: str, frames: np.ndarray) -> dict[str, Any]:
        import av

        v = self._videos[key]
        # (the muxer creates the file only with its first packet, which an encoder may delay)
        size = v.path.stat().st_size if v.container is not None and v.path.exists() else 0
        if v.frames > 0 and size >= self.video_files_size_in_mb * 1024**2:
            self._close_video(v)
            v.chunk, v.file = _update_chunk_file(v.chunk, v.file, self.chunks_size)
        if v.container is None:
            self._open_video(v)
        first = v.frames
        for i in range(len(frames)):
            fr = av.VideoFrame.from_ndarray(frames[i], format="rgb24")
            fr.pts = first + i  # codec time base is 1/fps: one tick per frame
            for pkt in v.stream.encode(fr):
                v.container.mux(pkt)
        v.frames += len(frames)
        return {
            f"videos/{key}/chunk_index": v.chunk,
            f"videos/{key}/file_index": v.file,
            f"videos/{key}/from_timestamp": first / self.fps,
            f"videos/{key}/to_timestamp": v.frames / self.fps,
        }

    def _flush_episode_rows(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        if not self._ep_rows:
            return
        if self._ep_schema is None:
            self._ep_schema = self._episode_schema(self._ep_rows[0])
            path = self._tmp / DEFAULT_EPISODES_PATH.format(chunk_index=0, file_index=0)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._ep_writer = pq.ParquetWriter(path, self._ep_schema, compression="snappy", use_dictionary=True)
        table = pa.Table.from_pylist(self._ep_rows, schema=self._ep_schema)
        self._ep_writer.write_table(table)
        self._ep_rows = []

    @staticmethod
    def _episode_schema(row: Mapping[str, Any]):
        import pyarrow as pa

        def typ(k, v):
            if k == "tasks":
                return pa.list_(pa.string())
            if k.startswith("stats/"):
                base = pa.int64() if k.endswith("/count") else pa.float64()
                t = base
                x = v
                while isinstance(x, list):
                    t = pa.list_(t)
                    x = x[0] if x else None
                return t
            if k.endswith("_timestamp"):
                return pa.float64()
            return pa.int64()

        return pa.schema([pa.field(k, typ(k, v)) for k, v in row.items()])

    # finish -------------------------------------------------------------------------------
    def _write_tasks(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        names = list(self._tasks)
        # What pandas' DataFrame({"task_index": ...}, index=pd.Index(tasks, name="task")).to_parquet()
        # stores (lerobot's save_episode_tasks / write_tasks): the named index as a column "task".
        pandas_meta = {
            "index_columns": ["task"],
            "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
            "columns": [
                {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                 "numpy_type": "int64", "metadata": None},
                {"name": "task", "field_name": "task", "pandas_type": "unicode",
                 "numpy_type": "object", "metadata": None},
            ],
            "creator": {"library": "pyarrow", "version": pa.__version__},
            "pandas_version": "2.2.3",
        }
        schema = pa.schema(
            [pa.field("task_index", pa.int64()), pa.field("task", pa.string())],
            metadata={b"pandas": json.dumps(pandas_meta).encode()},
        )
        table = pa.Table.from_arrays(
            [pa.array([self._tasks[t] for t in names], pa.int64()), pa.array(names, pa.string())], schema=schema
        )
        path = self._tmp / DEFAULT_TASKS_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)

    def _encoder_info(self) -> dict[str, Any]:
        """The encoder settings as lerobot's ``VideoEncoderConfig`` fields (``video.<field>``)."""
        opts = {"crf": str(self.crf)}
        if self.gop is not None:
            opts["g"] = str(self.gop)
        opts.update(self.encoder_options)

        def num(v):
            try:
                return int(v)
            except (TypeError, ValueError):
                try:
                    return float(v)
                except (TypeError, ValueError):
                    return v

        extra = {k: v for k, v in opts.items() if k not in ("crf", "g", "preset")}
        return {
            "video.g": None if "g" not in opts else num(opts["g"]),
            "video.crf": num(opts["crf"]),
            "video.preset": None if "preset" not in opts else num(opts["preset"]),
            "video.fast_decode": 0,
            "video.video_backend": "pyav",
            "video.extra_options": extra,
        }

    def _video_info(self, key: str) -> dict[str, Any]:
        import av

        path = self._tmp / DEFAULT_VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        with av.open(str(path), "r") as f:
            s = f.streams.video[0]
            info = {
                "video.height": s.height,
                "video.width": s.width,
                "video.codec": s.codec_context.codec.canonical_name,
                "video.pix_fmt": s.pix_fmt,
                "video.fps": int(s.base_rate),
                "video.channels": 3,
                "has_audio": len(f.streams.audio) > 0,
            }
        # get_video_info(path, video_encoder): encoder fields (vcodec and pix_fmt come from the
        # stream), then is_depth_map (False for an RGBEncoderConfig).
        info.update(self._encoder_info())
        info["is_depth_map"] = False
        return info

    def _fte_meta(self) -> dict[str, Any]:
        return {
            "writer": "fte.io.lerobot.LeRobotWriter",
            "cameras": list(self.cameras),
            "camera_keys": list(self.camera_keys),
            "video_keys": dict(zip(self.cameras, self.video_keys)),
            **convention_attrs(self.action_kind, self.rot6d),
            "state_feature": "observation.state",
            "joint_states": JOINT_FEATURE if self.has_joints else "absent",
            "joint_names": list(self.joint_names or ()) if self.has_joints else [],
            "object_states": OBJECTS_FEATURE if self.object_names else "absent",
            "object_names": list(self.object_names or ()),
            "channel_order": "rgb",
            **self._extra_meta,
        }

    def _finish(self) -> None:
        # Finish every file and write meta/ into the temporary.
        if self._n_eps == 0:
            raise FteError(f"{self.root}: no episodes were added; nothing written")
        for v in self._videos.values():
            self._close_video(v)
        self._data_writer.close()
        self._data_writer = None
        self._flush_episode_rows()
        self._ep_writer.close()
        self._ep_writer = None
        self._write_tasks()
        features = self._features()
        for k in self.video_keys:
            features[k]["info"] = self._video_info(k)
        # Field order of lerobot's DatasetInfo.to_dict() (``tools`` is dropped when unset).
        info = {
            "codebase_version": CODEBASE_VERSION,
            "fps": self.fps,
            "features": features,
            "total_episodes": self._n_eps,
            "total_frames": self._n_frames,
            "total_tasks": len(self._tasks),
            "chunks_size": self.chunks_size,
            "data_files_size_in_mb": self.data_files_size_in_mb,
            "video_files_size_in_mb": self.video_files_size_in_mb,
            "data_path": DEFAULT_DATA_PATH,
            "video_path": DEFAULT_VIDEO_PATH if self.video_keys else None,
            "robot_type": self.robot_type,
            "splits": {"train": f"0:{self._n_eps}"},
        }
        _write_json(info, self._tmp / "meta" / "info.json")
        _write_json(self._fte_meta(), self._tmp / FTE_META_PATH)
        stats = {k: _tolist(r.result()) for k, r in self._stats.items()}
        _write_json(stats, self._tmp / "meta" / "stats.json")

    def _release(self) -> None:
        for v in self._videos.values():
            if v.container is not None:
                try:
                    v.container.close()
                except Exception:  # already failing; the directory goes anyway
                    pass
                v.container = v.stream = None
        for w in (self._data_writer, self._ep_writer):
            if w is not None:
                try:
                    w.close()
                except Exception:
                    pass
        self._data_writer = self._ep_writer = None


def _write_json(data: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f, indent=4, ensure_ascii=False)


def write_lerobot(root: str | os.PathLike, episodes, **kwargs) -> int:
    """Write episodes to a LeRobot v3.0 dataset in one call; returns the number of frames.

    ``kwargs`` go to :class:`LeRobotWriter`; ``cameras`` defaults to the first episode's.
    """
    it = iter(episodes)
    try:
        first = next(it)
    except StopIteration:
        raise input_error(root, "episodes", "no episodes given") from None
    kwargs.setdefault("cameras", list(first.images))
    with LeRobotWriter(root, **kwargs) as w:
        w.add_episode(first)
        for ep in it:
            w.add_episode(ep)
        return w.n_frames
