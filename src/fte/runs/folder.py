"""The output folder of a run: a lock held for the run, stale temporaries, what fte wrote there,
and publishing every output of the run together.

A run into ``--out DIR``:

1. takes an advisory lock on ``DIR/.fte.lock`` (``fcntl.flock``, held until the run ends; a
   second run into the same folder fails at once, naming the holder's pid);
2. removes stale temporaries of fte's own kinds (``.demos.h5.*.tmp``, ``.dataset.zarr.*.tmp/``,
   ``.lerobot.*.tmp/``, ``.metrics.json.tmp-*``, ``.plots.*.tmp/``...), which only a killed run
   leaves: nobody else can be writing them while the lock is held;
3. refuses a folder holding entries fte did not write (not listed in ``DIR/.fte-manifest.json``,
   or changed since: file count, bytes, newest mtime differ) unless ``overwrite``;
4. stages every output (writers finished, not yet published; plots and metrics.json written
   under temporary names), verifies each, then renames all of them into place, removes fte's
   own outputs of an earlier run that this run did not write (e.g. ``plots/letters.png`` of
   another task goes with the old ``plots/``) and records the new manifest.

``example/`` is never treated as a stale or foreign output: the command writes it only when
absent and refuses to replace an edited one (:func:`write_example_checked`).

Out of space anywhere (h5py, zarr, pyarrow, PyAV, plain writes) becomes one
:class:`~fte.errors.FteError` ``<DIR>: no space left on device`` after every temporary is
removed (:func:`no_space_error`).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import shutil
from pathlib import Path

from ..errors import FteError

__all__ = ["OutputFolder", "Staging", "no_space_error", "is_no_space", "write_example_checked",
           "LOCK_NAME", "MANIFEST_NAME", "SHARDS_DIR"]

LOCK_NAME = ".fte.lock"
MANIFEST_NAME = ".fte-manifest.json"
#: Shard folders of a sharded run (kept for ``--resume`` until the run is published).
SHARDS_DIR = ".fte-shards"
_INTERNAL = {LOCK_NAME, MANIFEST_NAME, SHARDS_DIR, "example"}
# Temporaries fte's writers and atomic_path create (mkstemp/mkdtemp ".NAME.*.tmp", ".NAME.tmp-PID").
_OUTPUT_NAMES = r"(demos\.h5|dataset\.zarr(\.zip)?|lerobot|metrics\.json|plots|report\.html|example|bench\.json|bench\.md)"
_STALE = (re.compile(r"^\." + _OUTPUT_NAMES + r"\..+\.tmp$"), re.compile(r"^\." + _OUTPUT_NAMES + r"\.tmp-\d+$"))

# Locks this process holds (flock is per open file description: a nested run in the same process
# into the same folder re-enters instead of blocking itself).
_HELD: dict[str, list] = {}


def is_no_space(exc: BaseException | None) -> bool:
    """Whether an exception (or one it was raised from) is "no space left on device".

    h5py, zarr (through asyncio), pyarrow and PyAV each wrap the OS error differently: some keep
    ``errno``, some only its text.
    """
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
            return True
        text = str(exc)
        if "No space left on device" in text or "errno = 28" in text or "[Errno 28]" in text:
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def no_space_error(path) -> FteError:
    return FteError(f"{path}: no space left on device")


def _signature(p: Path) -> list[int]:
    """(files, bytes, newest mtime in ns) of a file or a folder tree: what fte left there."""
    if p.is_file() or p.is_symlink():
        st = p.lstat()
        return [1, st.st_size, st.st_mtime_ns]
    n = size = newest = 0
    for root, _, files in os.walk(p):
        for f in files:
            st = os.lstat(os.path.join(root, f))
            n, size, newest = n + 1, size + st.st_size, max(newest, st.st_mtime_ns)
    return [n, size, newest]


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


class OutputFolder:
    """The lock, the cleanup and the manifest of one run's output folder (a context manager).

    Parameters
    ----------
    path : path-like
        The output folder (created).
    overwrite : bool
        Accept a folder that holds entries fte did not write (same-named ones are replaced).
    """

    def __init__(self, path, overwrite: bool = False):
        self.path = Path(path)
        self.overwrite = bool(overwrite)
        self._fd = None
        self._key = None

    # lock -----------------------------------------------------------------------------------
    def __enter__(self) -> "OutputFolder":
        p = self.path
        if str(p) == "":
            raise FteError("out: empty path; name an output folder")
        if p.exists() and not p.is_dir():
            raise FteError(f"{p}: exists and is not a folder; name an output folder")
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            if is_no_space(e):
                raise no_space_error(p) from None
            raise FteError(f"{p}: cannot create the output folder ({e.strerror or e})") from None
        self._key = os.path.realpath(p)
        held = _HELD.get(self._key)
        if held is not None:  # re-entered by the same process (the command, then run_synth)
            held[1] += 1
            self._fd = held[0]
            return self
        lock = p / LOCK_NAME
        try:
            fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise FteError(f"{p}: cannot write into the output folder ({e.strerror or e})") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise FteError(f"{p}: another fte run (pid {other}) is writing into this folder; wait for it to "
                           "finish or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._fd = fd
        _HELD[self._key] = [fd, 1]
        try:
            self.remove_stale_temporaries()
        except BaseException:
            self._release()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self._release()

    def _release(self) -> None:
        held = _HELD.get(self._key)
        if held is None:
            return
        held[1] -= 1
        if held[1] == 0:
            del _HELD[self._key]
            try:
                fcntl.flock(held[0], fcntl.LOCK_UN)
            finally:
                os.close(held[0])

    # what is there ---------------------------------------------------------------------------
    def remove_stale_temporaries(self) -> list[str]:
        """Remove temporaries of fte's own kinds a killed run left (the lock is held: nobody
        else is writing them). Returns the names removed."""
        gone = []
        for name in sorted(os.listdir(self.path)):
            if any(r.match(name) for r in _STALE):
                _remove(self.path / name)
                gone.append(name)
        ex = self.path / "example"
        if ex.is_dir():
            for name in os.listdir(ex):
                if any(r.match(name) for r in _STALE):
                    _remove(ex / name)
                    gone.append(f"example/{name}")
        return gone

    def manifest(self) -> dict:
        """What the last run recorded (empty without a manifest or with an unreadable one)."""
        try:
            m = json.loads((self.path / MANIFEST_NAME).read_text())
            return m if isinstance(m, dict) and isinstance(m.get("written"), dict) else {}
        except (OSError, ValueError):
            return {}

    def foreign(self) -> list[str]:
        """Entries fte did not write here (or that changed since it did), sorted."""
        written = self.manifest().get("written", {})
        out = []
        for name in sorted(os.listdir(self.path)):
            if name in _INTERNAL:
                continue
            if name not in written or list(written[name]) != _signature(self.path / name):
                out.append(name)
        return out

    def check_foreign(self) -> None:
        """Refuse a folder holding entries fte did not write unless ``overwrite``."""
        bad = self.foreign()
        if bad and not self.overwrite:
            more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
            raise FteError(f"{self.path}: holds files fte did not write for this run ({', '.join(bad[:5])}{more}); "
                           "choose an empty output folder or pass --overwrite (overwrite=True) to replace them")

    def add_written(self, name: str) -> None:
        """Add one entry written after the run's outputs were published (report.html) to the manifest."""
        m = self.manifest()
        written = dict(m.get("written", {}))
        written[name] = _signature(self.path / name)
        from ..io.atomic import atomic_path

        with atomic_path(self.path / MANIFEST_NAME) as tmp:
            Path(tmp).write_text(json.dumps({"task": m.get("task", ""), "written": written}, indent=1))

    def record(self, task: str, names) -> None:
        """Write the manifest: the entries this run published (and ``example/`` when present)."""
        written = {n: _signature(self.path / n) for n in names if (self.path / n).exists()}
        if (self.path / "example").exists():
            written["example"] = _signature(self.path / "example")
        from ..io.atomic import atomic_path

        with atomic_path(self.path / MANIFEST_NAME) as tmp:
            Path(tmp).write_text(json.dumps({"task": task, "written": written}, indent=1))


class Staging:
    """The outputs of one run, completed under temporary names and published together.

    ``add_writer`` takes a finished :class:`~fte.io.writer.StagedWriter`; ``temp_path`` gives a
    temporary file or folder name for an output written by other code (metrics.json, plots/).
    :meth:`publish` verifies every output, renames all of them into place, removes fte's own
    stale outputs and records the manifest; :meth:`abort` removes every temporary.
    """

    def __init__(self, folder: OutputFolder):
        self.folder = folder
        self.writers: list = []
        self.paths: dict[str, Path] = {}  # target name -> temporary

    def add_writer(self, w) -> None:
        self.writers.append(w)

    def temp_path(self, name: str) -> Path:
        tmp = self.folder.path / f".{name}.{os.getpid()}.tmp"
        _remove(tmp)
        self.paths[name] = tmp
        return tmp

    def names(self) -> list[str]:
        return [w.path.name for w in self.writers] + list(self.paths)

    def verify(self) -> None:
        """Check that every finished output reads back (fails before anything is published)."""
        from .verify import verify_output

        for w in self.writers:
            if w._state != "finished":
                raise FteError(f"{w.path}: not finished; nothing published")
            verify_output(w.path.name, Path(w._tmp))
        for name, tmp in self.paths.items():
            if not tmp.exists():
                raise FteError(f"{self.folder.path / name}: was not written; nothing published")

    def publish(self, task: str) -> None:
        from ..io.atomic import move_into_place

        self.verify()
        old = self.folder.manifest().get("written", {})
        mine = set(self.names())
        for w in self.writers:
            w.publish()
        for name, tmp in self.paths.items():
            move_into_place(tmp, self.folder.path / name)
        self.paths = {}
        for name in old:  # fte's outputs of an earlier run this run did not write
            if name not in mine and name not in _INTERNAL:
                _remove(self.folder.path / name)
        self.folder.record(task, mine)

    def abort(self) -> None:
        for w in self.writers:
            try:
                w.abort()
            except Exception:  # already failing; the rest must still go
                pass
        for tmp in self.paths.values():
            _remove(tmp)
        self.paths = {}


def write_example_checked(name: str, out: Path) -> Path:
    """Write built-in example ``name`` into ``out/example`` unless it is there already.

    An existing ``example/`` identical to what would be written is reused; one that differs (the
    user edited it, or it is another example) is never overwritten: :class:`FteError`.
    Returns the path of its ``task.yaml``.
    """
    from ..examples import write_example

    target = out / "example"
    tmp = out / f".example.{os.getpid()}.tmp"
    _remove(tmp)
    try:
        path = write_example(name, tmp, scene_assets=False)
        if not target.exists():
            os.replace(tmp, target)
            return target / path.name
        diff = _tree_diff(tmp, target)
    finally:
        _remove(tmp)
    if diff:
        raise FteError(f"{target}: differs from the built-in example {name!r} ({', '.join(diff[:3])}); fte does not "
                       f"overwrite it: run `fte synth {target / path.name} --out {out}` to use it, or choose another "
                       "--out")
    return target / path.name


def _tree_diff(a: Path, b: Path) -> list[str]:
    """Relative paths whose content differs between two trees (HDF5 files by their datasets)."""
    fa = {str(p.relative_to(a)) for p in a.rglob("*") if p.is_file()}
    fb = {str(p.relative_to(b)) for p in b.rglob("*") if p.is_file()}
    out = sorted(fa ^ fb)
    for rel in sorted(fa & fb):
        x, y = a / rel, b / rel
        if x.read_bytes() != y.read_bytes() and not (rel.endswith(".h5") and _same_h5(x, y)):
            out.append(rel)
    return out


def _same_h5(x: Path, y: Path) -> bool:
    # HDF5 bytes can differ by object-header timestamps; compare what is stored.
    import h5py
    import numpy as np

    def items(f):
        d = {}
        f.visititems(lambda k, o: d.__setitem__(k, o[()] if isinstance(o, h5py.Dataset) else None))
        d.update({f"{k}@": dict(o.attrs) for k, o in [("", f)]})
        return d

    try:
        with h5py.File(x, "r") as fx, h5py.File(y, "r") as fy:
            a, b = items(fx), items(fy)
            return a.keys() == b.keys() and all(
                np.array_equal(a[k], b[k]) if isinstance(a[k], np.ndarray) else str(a[k]) == str(b[k]) for k in a)
    except OSError:
        return False
