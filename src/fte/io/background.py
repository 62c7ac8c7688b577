"""Run a run's writes in one background thread, in order, while the caller renders the next demo.

Rendering a demo (numba kernels) and writing it (Blosc compression in zarr, H.264 encoding in
PyAV, HDF5) are independent once its images exist; both release the GIL for their heavy parts,
so on a machine with idle cores they overlap. :class:`BackgroundWriter` runs the submitted
calls one after the other in a single thread, in submission order, so every writer sees exactly
the calls (and the order) it would in the caller's thread and writes the same files.

Failure: the first exception of a call stops the thread (later calls are dropped) and is raised
again, the same exception object, in the caller's thread by the next :meth:`~BackgroundWriter.submit`
or by :meth:`~BackgroundWriter.close`; :meth:`~BackgroundWriter.cancel` (the caller failed)
drops what has not started and waits for the call in progress. Either way, once ``close`` or
``cancel`` returns no call is running, so the caller can abort its writers (nothing published).
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Self

__all__ = ["BackgroundWriter"]

_STOP = object()


class BackgroundWriter:
    """One worker thread running ``fn(*args)`` calls in submission order.

    Parameters
    ----------
    depth : int
        Calls that may wait for the thread (besides the one running); :meth:`submit` blocks
        when that many are waiting, so at most ``depth + 1`` demos' images are held for writing.
    name : str
        The thread's name (shown in tracebacks and profilers).
    """

    def __init__(self, depth: int = 1, name: str = "fte-writer"):
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._cancelled = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()
        self._closed = False

    def _run(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is _STOP:
                    return
                if self._error is None and not self._cancelled.is_set():
                    fn, args = item
                    fn(*args)
            except BaseException as e:  # noqa: BLE001 -- raised again in the caller's thread
                self._error = e
            finally:
                self._q.task_done()

    def _raise(self) -> None:
        if self._error is not None:
            raise self._error

    def submit(self, fn: Callable, *args) -> None:
        """Queue ``fn(*args)``; raises the exception of an earlier call, if one failed."""
        if self._closed:
            raise RuntimeError("BackgroundWriter: submit after close")
        self._raise()
        while True:
            try:
                self._q.put((fn, args), timeout=0.1)
                return
            except queue.Full:
                if not self._thread.is_alive():  # cannot happen unless the interpreter is going down
                    raise RuntimeError("BackgroundWriter: the writer thread died") from self._error
                self._raise()

    def close(self) -> None:
        """Wait for every queued call; raise the first exception one of them raised."""
        if not self._closed:
            self._closed = True
            self._q.put(_STOP)
            self._thread.join()
        self._raise()

    def cancel(self) -> None:
        """Drop the calls not started, wait for the one running (its exception is discarded)."""
        self._cancelled.set()
        if not self._closed:
            self._closed = True
            self._q.put(_STOP)
        self._thread.join()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.cancel()
