"""The lifecycle every output writer shares: stage in a temporary, then finish and publish, or abort.

A writer streams into a temporary file or folder next to its target (``.NAME.*.tmp``, so nothing
half-written ever sits where a finished output is expected). :meth:`StagedWriter.finish`
completes the temporary (flushes, writes metadata, closes handles), :meth:`StagedWriter.publish`
renames it onto the target; :meth:`StagedWriter.close` does both. Splitting the two lets a caller
finish every output of a run first and publish them together only when all of them completed.
:meth:`StagedWriter.abort` (also on any exception inside ``with``) releases the handles and removes
the temporary. Subclasses implement :meth:`_finish` and :meth:`_release`, and may override
:meth:`_publish`.
"""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

from ..errors import FteError
from .atomic import move_into_place

__all__ = ["StagedWriter", "ensure_space"]

#: Room kept free beyond a write's own size (metadata, caches), bytes.
SPACE_MARGIN = 1 << 20


def ensure_space(path: Path, nbytes: int) -> None:
    """Raise ``OSError(ENOSPC)`` unless the file system of ``path`` has ``nbytes`` (+ a margin) free.

    HDF5 buffers writes and reports a full disk only when it flushes, from destructors that
    cannot raise (a flood of ignored errors, then a crash); checking before each write turns a
    full disk into one ordinary exception while nothing is corrupt yet.
    """
    st = os.statvfs(path)
    free = st.f_bavail * st.f_frsize
    if free < int(nbytes) + SPACE_MARGIN:
        raise OSError(errno.ENOSPC, f"No space left on device ({free} bytes free, {int(nbytes)} needed)", str(path))


class StagedWriter:
    """Base of :class:`~fte.io.teleop_h5.TeleopH5Writer`, :class:`~fte.io.zarr_dp.DPZarrWriter` and
    :class:`~fte.io.lerobot.LeRobotWriter`.

    Attributes set by subclasses: ``path`` (the target) and ``_tmp`` (the temporary, created in
    the target's folder before any data is written).
    """

    path: Path
    _tmp: Path
    _state: str = "open"  # open -> finished -> published; or aborted

    # context manager ----------------------------------------------------------------------
    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def closed(self) -> bool:
        """No more data can be added (finished, published or aborted)."""
        return self._state != "open"

    def _check_open(self) -> None:
        if self._state != "open":
            raise FteError(f"{self.path}: writer is already closed")

    # lifecycle ----------------------------------------------------------------------------
    def finish(self) -> None:
        """Complete the temporary (it is not yet at ``path``); on failure everything is discarded."""
        if self._state != "open":
            return
        try:
            self._finish()
        except BaseException:
            self.abort()
            raise
        self._state = "finished"

    def publish(self) -> None:
        """Rename the finished temporary onto ``path`` (replacing an older output there)."""
        self.finish()
        if self._state != "finished":
            return
        try:
            self._publish()
        except BaseException:
            self.abort()
            raise
        self._state = "published"

    def close(self) -> None:
        """Finish and publish."""
        self.publish()

    def abort(self) -> None:
        """Discard everything written; nothing is left at ``path`` (if not yet published) or at the
        temporary name."""
        if self._state in ("aborted", "published"):
            return
        self._state = "aborted"
        try:
            self._release()
        finally:
            tmp = getattr(self, "_tmp", None)
            if tmp is not None:
                if tmp.is_dir():
                    shutil.rmtree(tmp, ignore_errors=True)
                else:
                    tmp.unlink(missing_ok=True)

    # for subclasses -----------------------------------------------------------------------
    def _finish(self) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        """Close open handles (after a failure: must not raise)."""

    def _publish(self) -> None:
        move_into_place(self._tmp, self.path)
