"""The teleop HDF5 format (the paper's Spot/Quest recordings): reader and streaming writer.

Layout (see ``shared/DESIGN.md``)::

    arm_joint_names              (J,) strings (optional)
    data/                        attrs: total (sum of num_samples), env_args (JSON string)
      demo_<i>/                  attrs: num_samples (+ free-form)
        obs/eef_pos              (T, 3) float32, robot base frame, m
        obs/eef_quat             (T, 4) float32, xyzw
        obs/gripper              (T, 1) float32
        obs/t                    (T, 1) float64, s
        obs/arm_q                (T, J) float32, rad (optional)
        obs/images_<k>           (T, H, W, 3) uint8 (optional)
        obs/marks                (T,) uint8 per-step operator flags, or (M,) split indices (optional)
        obs/objects/<name>       (T, 7) float64, [x, y, z, qx, qy, qz, qw] of every task object (optional)
        actions                  (T, 10) float32, see :mod:`fte.io.actions`

Synthesized demos are written in this same schema so the authors' converters take them unchanged.
"""

from __future__ import annotations

import json
import os
import re
import tempfile
import warnings
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

import h5py
import numpy as np

from ..demo import Demo, make_demo, marks_to_indices
from ..errors import FteError, input_error
from .actions import ACTION_DIM, actions_from_poses
from .conventions import Conventions
from .writer import StagedWriter, ensure_space

__all__ = ["list_demo_keys", "read_teleop_h5", "file_conventions", "read_object_poses", "TeleopH5Writer", "write_teleop_h5"]

_DEMO_RE = re.compile(r"^demo_(\d+)$")


# ----------------------------------------------------------------------------------------------
# shared HDF5 helpers (also used by fte.io.robomimic and fte.io.loaders)


@contextmanager
def open_h5(path: str | os.PathLike) -> Iterator[h5py.File]:
    """Open an HDF5 file for reading, turning a missing or unreadable file into :class:`FteError`."""
    p = Path(path)
    if not p.exists():
        raise input_error(p, None, "file not found")
    if not p.is_file():
        raise input_error(p, None, "not a file")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise input_error(p, None, f"not a readable HDF5 file ({e})") from None
    try:
        yield f
    finally:
        f.close()


def _data_group(f: h5py.File, path) -> h5py.Group:
    g = f.get("data")
    if not isinstance(g, h5py.Group):
        raise input_error(path, "data", f"missing group; expected data/demo_<i>/... (top level has {sorted(f.keys())})")
    return g


def _sort_keys(keys) -> list[str]:
    """``demo_<i>`` by the integer i, then any other names alphabetically."""
    def order(k):
        m = _DEMO_RE.match(k)
        return (0, int(m.group(1)), k) if m else (1, 0, k)

    return sorted(keys, key=order)


def demo_keys_of(data: h5py.Group) -> list[str]:
    """Sorted names of the demo groups under ``data`` (groups only; robomimic's ``mask`` etc. excluded)."""
    return _sort_keys(k for k, v in data.items() if isinstance(v, h5py.Group))


def select_demo_key(keys: list[str], demo_key, path) -> str:
    """Resolve ``demo_key`` (name, or integer i meaning ``demo_<i>``) among ``keys``.

    With no key and several demos, the first is taken with a warning listing the others.
    """
    if not keys:
        raise input_error(path, "data", "no demo groups found")
    if demo_key is None:
        if len(keys) > 1:
            rest = keys[1:]
            more = f" ... ({len(rest)} in all)" if len(rest) > 10 else ""
            warnings.warn(
                f"{path}: {len(keys)} demos in the file; using {keys[0]!r} "
                f"(others: {', '.join(rest[:10])}{more}); pass demo_key to choose",
                stacklevel=3,
            )
        return keys[0]
    k = str(demo_key)
    if k in keys:
        return k
    if f"demo_{k}" in keys:
        return f"demo_{k}"
    raise input_error(path, "demo_key", f"no demo {k!r}; available: {', '.join(keys)}")


def list_demo_keys(path: str | os.PathLike) -> list[str]:
    """Names of the demos in a teleop or robomimic HDF5 file.

    Parameters
    ----------
    path : str or path-like

    Returns
    -------
    list of str, ``demo_<i>`` sorted by the integer ``i`` (other group names after them).
    """
    with open_h5(path) as f:
        return demo_keys_of(_data_group(f, path))


def decode_strings(x) -> tuple[str, ...]:
    """Strings from an HDF5 string dataset or attribute (bytes or str, scalar or 1-D)."""
    a = np.asarray(x)
    if a.ndim == 0:
        a = a.reshape(1)
    return tuple(v.decode("utf-8") if isinstance(v, (bytes, np.bytes_)) else str(v) for v in a.tolist())


def read_dataset(grp: h5py.Group, name: str, source: str, path_in_file: str) -> np.ndarray:
    """``grp[name]`` as an array, or :class:`FteError` naming the file and the dataset path."""
    link = grp.get(name, getlink=True)
    if isinstance(link, (h5py.ExternalLink, h5py.SoftLink)):
        try:
            d = grp[name]
        except (KeyError, OSError):
            target = (f"{link.filename}:{link.path}" if isinstance(link, h5py.ExternalLink) else link.path)
            kind = "an HDF5 external link" if isinstance(link, h5py.ExternalLink) else "an HDF5 soft link"
            raise input_error(source, path_in_file, f"{kind} to {target} whose target is missing; "
                                                    "copy the data into the file or restore the linked file") from None
    else:
        d = grp.get(name)
    if not isinstance(d, h5py.Dataset):
        have = sorted(grp.keys())
        raise input_error(source, path_in_file, f"missing dataset (found: {', '.join(have) or 'nothing'})")
    return d[()]


def marks_from_value(value, n: int, form: str | None = None, source: str = "marks",
                     hint: str = "set the attribute form='indices' (or 'flags') to say which"):
    """Operator marks from a stored dataset or attribute, before :func:`fte.demo.marks_to_indices`.

    ``form`` says what the array is: ``"flags"`` (length ``T``, non-zero = pressed) or
    ``"indices"`` (split indices); fte's writer records it as the ``form`` attribute of
    ``obs/marks``. Without it an array of length ``T`` is per-step flags and a shorter one split
    indices, except that an array of 0/1 values of another length (flags of the wrong length)
    is refused, and any other guess warns. A string is parsed as JSON (our writer stores list
    attributes that way).
    """
    if isinstance(value, (bytes, np.bytes_)):
        value = value.decode("utf-8")
    if isinstance(value, str):
        try:
            value = json.loads(value)
        except json.JSONDecodeError:
            raise FteError(f"marks: not a JSON list of indices: {value[:60]!r}") from None
    if isinstance(form, (bytes, np.bytes_)):
        form = form.decode("utf-8")
    if form not in (None, "flags", "indices"):
        raise input_error(source, "form", f"{form!r}, expected 'flags' or 'indices'")
    m = np.asarray(value)
    if m.ndim == 0:
        m = m.reshape(1)
    if m.ndim == 2 and m.shape[1] == 1:
        m = m[:, 0]
    if form == "flags":
        if m.ndim != 1 or len(m) != n:
            raise input_error(source, None, f"per-step flags of length {len(m)}, expected one per sample ({n})")
        return m != 0
    if form == "indices":
        return m
    if m.ndim == 1 and len(m) == n and m.dtype.kind in "biuf":
        return m != 0
    if m.ndim == 1 and len(m) > 1 and m.dtype.kind in "biuf" and (
            m.dtype == bool or (set(np.unique(m).tolist()) <= {0, 1} and np.any(m == 0))):
        raise input_error(source, None, f"looks like per-step flags (0/1 values) but has {len(m)} entries for a "
                                        f"demo of {n} samples; store one flag per sample, or split indices with the "
                                        "attribute form='indices'")
    if m.ndim == 1 and len(m) > 0:
        warnings.warn(f"{source}: {len(m)} values for a demo of {n} samples, read as split indices; {hint}",
                      stacklevel=2)
    return m


def _rate_hz(*groups) -> float | None:
    for g in groups:
        for name in ("rate_hz", "control_freq", "hz"):
            if name in g.attrs:
                return float(np.asarray(g.attrs[name]).reshape(-1)[0])
    return None


# ----------------------------------------------------------------------------------------------
# reader


def file_conventions(f: h5py.File) -> Conventions | None:
    """The conventions a teleop HDF5 file records (``data`` attribute ``fte_conventions``; files
    written by fte), or None."""
    data = f.get("data")
    if isinstance(data, h5py.Group):
        c = Conventions.from_attrs(data.attrs)
        if c is not None:
            return c
    return Conventions.from_attrs(f.attrs)


def read_teleop_h5(path: str | os.PathLike, demo_key: str | int | None = None, *, load_images: bool = False,
                   conventions: Conventions | None = None) -> Demo:
    """Read one demo of a teleop HDF5 file, in fte's frames (:mod:`fte.io.conventions`).

    Parameters
    ----------
    path : str or path-like
    demo_key : str or int, optional
        ``"demo_3"`` or ``3``. Default: the first demo (with a warning when there are several).
    load_images : bool
        Keep ``obs/images_*`` datasets, (T, H, W, 3) uint8, in ``Demo.extras`` (off by default:
        images are large), in the channel order the file records (``fte_channel_order``).
    conventions : Conventions, optional
        How the file stores poses and the gripper when it records nothing itself (an expert from a
        robot's recorder: the task's robot conventions); a file written by fte is read in the
        conventions it records. None and nothing recorded: fte's own frames.

    Returns
    -------
    Demo
        In fte's frames: task-frame positions of fte's tool frame, gripper 0 open .. 1 closed.
        ``source`` is ``"<path>[<key>]"``. Timestamps come from ``obs/t`` (or ``obs/timestamp``),
        else from a ``rate_hz`` attribute on the demo, ``data`` or root group (``t = i / rate_hz``).
        Marks come from ``obs/marks`` or ``obs/mark`` (per-step flags or indices), else the
        ``segment_marks`` attribute of the demo group. Joints from ``obs/arm_q`` with names
        from the root dataset ``arm_joint_names``.

    Raises
    ------
    FteError
        Missing file, group or dataset (the message names the file and dataset path), unknown
        ``demo_key`` (the message lists the available keys), or any :func:`fte.demo.make_demo` check.
    """
    with open_h5(path) as f:
        data = _data_group(f, path)
        key = select_demo_key(demo_keys_of(data), demo_key, path)
        src = f"{path}[{key}]"
        grp = data[key]
        obs = grp.get("obs")
        if not isinstance(obs, h5py.Group):
            raise input_error(src, f"data/{key}/obs", f"missing group (found: {', '.join(sorted(grp.keys()))})")
        base = f"data/{key}/obs"
        pos = read_dataset(obs, "eef_pos", src, f"{base}/eef_pos")
        quat = read_dataset(obs, "eef_quat", src, f"{base}/eef_quat")
        grip = read_dataset(obs, "gripper", src, f"{base}/gripper")
        n = len(pos)
        if "t" in obs:
            t = read_dataset(obs, "t", src, f"{base}/t")
        elif "timestamp" in obs:
            t = read_dataset(obs, "timestamp", src, f"{base}/timestamp")
        else:
            rate = _rate_hz(grp, data, f)
            if rate is None:
                raise input_error(
                    src, f"{base}/t",
                    "missing dataset (and no obs/timestamp, nor a rate_hz attribute on the demo, data or root group)",
                )
            if not np.isfinite(rate) or rate <= 0:
                raise input_error(src, "rate_hz", f"expected a positive rate, got {rate!r}")
            t = np.arange(n, dtype=np.float64) / rate

        joints, names = None, ()
        if "arm_q" in obs:
            joints = read_dataset(obs, "arm_q", src, f"{base}/arm_q")
            if "arm_joint_names" in f:
                names = decode_strings(f["arm_joint_names"][()])

        marks = None
        for name in ("marks", "mark"):
            if name in obs:
                marks = marks_from_value(read_dataset(obs, name, src, f"{base}/{name}"), n,
                                         form=obs[name].attrs.get("form"), source=f"{src} {base}/{name}")
                break
        else:
            if "segment_marks" in grp.attrs:
                try:
                    marks = marks_from_value(grp.attrs["segment_marks"], n, form="indices")
                except FteError as e:
                    raise input_error(src, f"data/{key}.attrs[segment_marks]", str(e)) from None

        extras = {}
        if load_images:
            for name in sorted(obs.keys()):
                if name.startswith("images_") and isinstance(obs[name], h5py.Dataset):
                    extras[name] = obs[name][()]
        conv = file_conventions(f) or conventions

    if conv is not None and not conv.is_identity:
        pos, quat = conv.poses_from_file(pos, quat)
        grip = conv.gripper_from_file(grip)
    return make_demo(
        t, pos, quat, grip, marks=marks, joints=joints, joint_names=names, source=src, extras=extras,
    )


# ----------------------------------------------------------------------------------------------
# writer


def read_object_poses(path: str | os.PathLike, demo_key: str | int | None = None) -> dict[str, np.ndarray]:
    """A demo's ``obs/objects/<name>`` poses in the task frame: name -> (T, 7) ``[x, y, z, qx, qy,
    qz, qw]`` (empty when the file stores none; converted from the frame the file records)."""
    with open_h5(path) as f:
        data = _data_group(f, path)
        key = select_demo_key(demo_keys_of(data), demo_key, path)
        grp = data[key]["obs"]
        if "objects" not in grp:
            return {}
        conv = file_conventions(f)
        out = {nm: read_dataset(grp["objects"], nm, str(path), f"data/{key}/obs/objects/{nm}")
               for nm in grp["objects"]}
    if conv is not None and not conv.is_identity:
        out = {nm: conv.objects_from_file(v) for nm, v in out.items()}
    return out


def _attr_value(v: Any):
    """An HDF5-storable attribute: scalars, strings and numeric arrays as they are, anything else
    (dicts, lists) as a JSON string."""
    if isinstance(v, (str, bytes, bool, int, float, np.generic)):
        return v
    if isinstance(v, np.ndarray) and v.dtype.kind in "biuf":
        return v
    return json.dumps(v, default=_json_default)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, os.PathLike):
        return os.fspath(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _set_attrs(obj: h5py.HLObject, attrs: Mapping | None, where: str) -> None:
    for k, v in (attrs or {}).items():
        try:
            obj.attrs[str(k)] = _attr_value(v)
        except TypeError as e:
            raise FteError(f"{where}: attribute {k!r}: {e}") from None


class TeleopH5Writer(StagedWriter):
    """Stream demos into a teleop HDF5 file, atomically.

    Data go to a temporary file in the destination's directory, which is renamed to ``path``
    when the writer is closed without error; if an exception escapes the ``with`` block (or
    :meth:`abort` is called) the temporary file is removed and nothing is left at ``path``.

    Parameters
    ----------
    path : str or path-like
        Destination ``.h5`` / ``.hdf5`` file (replaced if it exists).
    joint_names : sequence of str, optional
        Written as the root dataset ``arm_joint_names``; ``joints`` passed to :meth:`add_demo`
        must then have this many columns.
    compression : str or None
        HDF5 filter for every dataset (``"gzip"``, ``"lzf"`` or None).
    attrs : dict, optional
        Attributes of the ``data`` group (``env_args`` here overrides the default one).

    Examples
    --------
    >>> with TeleopH5Writer("out.h5") as w:                      # doctest: +SKIP
    ...     w.add_demo("demo_0", t, pos, quat_xyzw, gripper)
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        joint_names: Sequence[str] | None = None,
        compression: str | None = "gzip",
        attrs: Mapping | None = None,
    ) -> None:
        self.path = Path(path)
        parent = self.path.parent
        if not parent.is_dir():
            raise input_error(self.path, None, f"output directory {str(parent)!r} does not exist")
        self.joint_names = None if joint_names is None else tuple(str(n) for n in joint_names)
        self.compression = compression
        self._attrs = dict(attrs or {})
        self._keys: list[str] = []
        self._total = 0
        self._rates: list[float] = []
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=parent)
        os.close(fd)
        self._tmp = Path(tmp)
        self._f = None
        try:
            self._f = h5py.File(self._tmp, "w")
            self._data = self._f.create_group("data")
            if self.joint_names is not None:
                self._f.create_dataset(
                    "arm_joint_names", data=np.array(self.joint_names, dtype=object), dtype=h5py.string_dtype("utf-8")
                )
        except BaseException:
            if self._f is not None:
                self._f.close()
            self._tmp.unlink(missing_ok=True)
            raise

    @property
    def keys(self) -> tuple[str, ...]:
        """Demo keys written so far, in order."""
        return tuple(self._keys)

    def add_demo(
        self,
        key: str | int,
        t: np.ndarray,
        pos: np.ndarray,
        quat_xyzw: np.ndarray,
        gripper: np.ndarray,
        *,
        attrs: Mapping | None = None,
        joints: np.ndarray | None = None,
        images: Mapping[str, np.ndarray] | Sequence[np.ndarray] | None = None,
        marks=None,
        actions: np.ndarray | None = None,
        objects: Mapping[str, np.ndarray] | None = None,
    ) -> None:
        """Write one demo group ``data/<key>``.

        Parameters
        ----------
        key : str or int
            Group name; an integer ``i`` means ``demo_<i>``.
        t : (T,) or (T, 1) array, s
        pos : (T, 3) array, robot base frame, m
        quat_xyzw : (T, 4) array, scalar-last
        gripper : (T,) or (T, 1) array
        attrs : dict, optional
            Extra group attributes (non-scalar values are stored as JSON strings).
        joints : (T, J) array, rad, optional
            Written as ``obs/arm_q``.
        images : dict name -> (T, H, W, 3) uint8, or a list of such arrays, optional
            Written as ``obs/<name>`` (a dataset key such as ``images_0``), one chunk per frame;
            a list index or an all-digit name ``k`` is written as ``obs/images_<k>``.
        marks : split indices or (T,) per-step flags, optional
            Written as ``obs/marks``: (T,) uint8 flags, or (M,) int64 split indices when two
            marks are adjacent (flags could not tell them apart).

        actions : (T, 10) array, optional
            Written as ``actions``; default :func:`fte.io.actions.actions_from_poses` (delta,
            rot6d columns) of the (float32-rounded) poses.
        objects : dict name -> (T, 7) array, optional
            Every object's pose at every sample, ``[x, y, z, qx, qy, qz, qw]`` (m, the demo's
            frame), written as ``obs/objects/<name>`` (float64).
        """
        self._check_open()
        key = f"demo_{key}" if isinstance(key, (int, np.integer)) else str(key)
        where = f"{self.path}[{key}]"
        if not key or "/" in key:
            raise input_error(self.path, "key", f"invalid demo key {key!r}")
        if key in self._data:
            raise input_error(self.path, "key", f"demo {key!r} was already written")

        def as2d(x, name, width=None):
            a = np.asarray(x)
            if a.dtype.kind not in "biuf":
                raise input_error(where, name, f"expected numbers, got dtype {a.dtype}")
            if width is None:
                a = a[:, None] if a.ndim == 1 else a
                if a.ndim != 2 or a.shape[1] != 1:
                    raise input_error(where, name, f"expected shape (T,) or (T, 1), got {np.shape(x)}")
            elif a.ndim != 2 or (width > 0 and a.shape[1] != width):
                raise input_error(where, name, f"expected shape (T, {width if width > 0 else 'J'}), got {a.shape}")
            return a

        t2 = as2d(t, "t").astype(np.float64)
        p = as2d(pos, "pos", 3).astype(np.float64)
        q = as2d(quat_xyzw, "quat_xyzw", 4).astype(np.float64)
        g = as2d(gripper, "gripper").astype(np.float64)
        n = len(t2)
        if n == 0:
            raise input_error(where, "t", "empty demo")
        for name, a in (("pos", p), ("quat_xyzw", q), ("gripper", g)):
            if len(a) != n:
                raise input_error(where, name, f"length {len(a)} does not match the {n} timestamps")
        jq = None
        if joints is not None:
            jq = as2d(joints, "joints", 0)
            if len(jq) != n:
                raise input_error(where, "joints", f"length {len(jq)} does not match the {n} timestamps")
            if self.joint_names is not None and jq.shape[1] != len(self.joint_names):
                raise input_error(where, "joints", f"{jq.shape[1]} columns for {len(self.joint_names)} joint names")
        imgs: dict[str, np.ndarray] = {}
        if images is not None:
            items = images.items() if isinstance(images, Mapping) else enumerate(images)
            for k, im in items:
                name = f"images_{k}" if str(k).isdigit() else str(k)
                if not name or "/" in name or name in ("eef_pos", "eef_quat", "gripper", "t", "arm_q", "marks",
                                                         "objects"):
                    raise input_error(where, "images", f"invalid image key {name!r}")
                im = np.asarray(im)
                if im.dtype != np.uint8 or im.ndim != 4 or len(im) != n:
                    raise input_error(where, name, f"expected ({n}, H, W, C) uint8, got {im.shape} {im.dtype}")
                imgs[name] = im
        objs: dict[str, np.ndarray] = {}
        for name, a in (objects or {}).items():
            a = np.asarray(a, dtype=np.float64)
            if not name or "/" in str(name) or a.shape != (n, 7) or not np.all(np.isfinite(a)):
                raise input_error(where, f"objects/{name}", f"expected a finite ({n}, 7) pose array, got {a.shape}")
            objs[str(name)] = a
        act = None
        if actions is not None:
            act = as2d(actions, "actions", ACTION_DIM).astype(np.float32)
            if len(act) != n:
                raise input_error(where, "actions", f"length {len(act)} does not match the {n} timestamps")
        mform = None if marks is None or np.ndim(marks) != 1 or len(marks) == n else "indices"  # the caller's indices
        mk = marks_to_indices(marks_from_value(marks, n, form=mform) if marks is not None else None, n,
                              source=f"{where}: marks")

        # Raw sizes bound what gzip writes (plus HDF5's per-dataset overhead).
        need = sum(a.nbytes for a in (t2, p, q, g)) + sum(im.nbytes for im in imgs.values()) \
            + (0 if jq is None else jq.nbytes) + 40 * n + 64 * 1024
        ensure_space(self._tmp.parent, need)
        comp = {"compression": self.compression} if self.compression else {}
        grp = self._data.create_group(key)
        obs = grp.create_group("obs")
        obs.create_dataset("eef_pos", data=p.astype(np.float32), **comp)
        obs.create_dataset("eef_quat", data=q.astype(np.float32), **comp)
        obs.create_dataset("gripper", data=g.astype(np.float32), **comp)
        obs.create_dataset("t", data=t2, **comp)
        if jq is not None:
            obs.create_dataset("arm_q", data=jq.astype(np.float32), **comp)
        for name, im in imgs.items():
            obs.create_dataset(name, data=im, chunks=(1,) + im.shape[1:], **comp)
        if objs:
            og = obs.create_group("objects")
            og.attrs["layout"] = "x y z qx qy qz qw"
            for name, a in objs.items():
                og.create_dataset(name, data=a, **comp)
        if mk:
            if np.any(np.diff(mk) == 1):
                obs.create_dataset("marks", data=np.asarray(mk, dtype=np.int64)).attrs["form"] = "indices"
            else:
                flags = np.zeros(n, dtype=np.uint8)
                flags[list(mk)] = 1
                obs.create_dataset("marks", data=flags, **comp).attrs["form"] = "flags"
        grp.create_dataset("actions", data=actions_from_poses(p, q, g[:, 0]) if act is None else act, **comp)
        grp.attrs["num_samples"] = n
        _set_attrs(grp, attrs, where)
        self._f.flush()  # a write error surfaces here, as an exception
        self._count(key, n, t2)

    def copy_demo(self, src: h5py.Group, key: str) -> None:
        """Copy a demo group written by another :class:`TeleopH5Writer` as ``data/<key>``.

        HDF5's object copy takes the datasets' chunks as stored (no decompression or
        re-compression) with every attribute, so the copy is the group the other writer wrote;
        the file's ``total`` and rate are kept as :meth:`add_demo` keeps them. The merge of a
        sharded run uses it.
        """
        self._check_open()
        key = str(key)
        if key in self._data:
            raise input_error(self.path, "key", f"demo {key!r} was already written")
        need = 64 * 1024
        sizes = []
        src.visititems(lambda _, o: sizes.append(o.id.get_storage_size()) if isinstance(o, h5py.Dataset) else None)
        ensure_space(self._tmp.parent, need + sum(sizes))
        self._f.copy(src, self._data, name=key)
        self._f.flush()
        self._count(key, int(src.attrs["num_samples"]), src["obs/t"][()])

    def _count(self, key: str, n: int, t2: np.ndarray) -> None:
        # A written demo: its key, its samples in the file's ``total``, its rate for ``env_args``.
        self._keys.append(key)
        self._total += n
        if n > 1:
            dt = np.median(np.diff(t2[:, 0]))
            if np.isfinite(dt) and dt > 0:
                self._rates.append(1.0 / dt)

    def add(self, demo: Demo, key: str | int | None = None, *, attrs: Mapping | None = None,
            actions: np.ndarray | None = None, objects: Mapping[str, np.ndarray] | None = None) -> str:
        """Write a :class:`fte.Demo` (its joints, marks and ``images_*`` extras included); returns the key."""
        key = f"demo_{len(self._keys)}" if key is None else key
        images = {k: v for k, v in demo.extras.items() if k.startswith("images_")}
        self.add_demo(
            key, demo.t, demo.pos, demo.quat_xyzw, demo.gripper,
            attrs=attrs, joints=demo.joints, images=images or None, marks=list(demo.marks) or None, actions=actions,
            objects=objects,
        )
        return self._keys[-1]

    def _finish(self) -> None:
        env_args = {
            "env_name": "fte_teleop",
            "env_version": "fte",
            "env_kwargs": {"control_freq": round(float(np.median(self._rates)), 6) if self._rates else None},
        }
        ensure_space(self._tmp.parent, 64 * 1024)
        self._data.attrs["total"] = int(self._total)
        self._data.attrs["env_args"] = json.dumps(env_args)
        _set_attrs(self._data, self._attrs, str(self.path))
        self._f.close()

    def _release(self) -> None:
        try:
            self._f.close()
        except Exception:  # already failing; the temporary goes anyway
            pass


def write_teleop_h5(
    path: str | os.PathLike,
    demos: Sequence[Demo],
    keys: Sequence[str] | None = None,
    *,
    compression: str | None = "gzip",
    attrs: Mapping | None = None,
) -> list[str]:
    """Write :class:`fte.Demo` objects to a teleop HDF5 file (atomically).

    Parameters
    ----------
    path : str or path-like
    demos : sequence of Demo
        Their joint names must agree (the file has one ``arm_joint_names``).
    keys : sequence of str, optional
        Group names; default ``demo_0``, ``demo_1``, ...
    compression : str or None
    attrs : dict, optional
        Attributes of the ``data`` group.

    Returns
    -------
    list of str, the keys written. Marks go to ``obs/marks`` and ``images_*`` extras to
    ``obs/images_*``, so :func:`read_teleop_h5` gives the demos back (positions and
    quaternions rounded to float32).
    """
    demos = list(demos)
    if keys is not None and len(keys) != len(demos):
        raise input_error(path, "keys", f"{len(keys)} keys for {len(demos)} demos")
    names = {d.joint_names for d in demos if d.joints is not None and d.joint_names}
    if len(names) > 1:
        raise input_error(path, "joint_names", f"demos disagree on joint names: {sorted(names)}")
    with TeleopH5Writer(path, joint_names=next(iter(names)) if names else None, compression=compression, attrs=attrs) as w:
        for i, d in enumerate(demos):
            w.add(d, key=None if keys is None else keys[i])
        return list(w.keys)
