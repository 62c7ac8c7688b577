"""The policy-worker wire format: messages of named numpy arrays, one ``.npz`` archive each, framed
by an 8-byte little-endian length, on a pipe.

This file imports only the standard library and numpy (any version from 1.20): it runs inside the
worker's interpreter (a virtual environment with torch, lerobot or the Diffusion Policy code,
which cannot import fte), found there by path. ``.npz`` with ``allow_pickle=False`` reads the same
in numpy 1.x and 2.x, which pickles do not.
"""

from __future__ import annotations

import io
import struct

import numpy as np

__all__ = ["write_message", "read_message", "text", "MAX_MESSAGE_BYTES"]

#: A frame longer than this is a corrupt stream (a stray ``print`` on the protocol pipe), not an observation.
MAX_MESSAGE_BYTES = 1 << 31


def write_message(stream, arrays: dict) -> None:
    """Write one message: ``arrays`` maps names to arrays (or to str / numbers, stored 0-d)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    data = buf.getvalue()
    stream.write(struct.pack("<Q", len(data)))
    stream.write(data)
    stream.flush()


def _read_exact(stream, n: int) -> bytes:
    chunks, got = [], 0
    while got < n:
        b = stream.read(n - got)
        if not b:
            raise EOFError(f"the pipe closed after {got} of {n} bytes")
        chunks.append(b)
        got += len(b)
    return b"".join(chunks)


def read_message(stream) -> dict:
    """Read one message written by :func:`write_message`.

    Raises
    ------
    EOFError
        The other side closed the pipe.
    ValueError
        The stream does not hold a message (a corrupt length).
    """
    (n,) = struct.unpack("<Q", _read_exact(stream, 8))
    if n > MAX_MESSAGE_BYTES:
        raise ValueError(f"a {n}-byte message: the stream is not the policy protocol (something printed to it?)")
    with np.load(io.BytesIO(_read_exact(stream, n)), allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def text(a) -> str:
    """The str a message field holds."""
    return str(np.asarray(a)[()])
