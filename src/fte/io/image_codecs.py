"""Image compressors for the Diffusion Policy zarr: lossless Blosc or lossy JPEG XL.

``blosc`` is :func:`fte.io.zarr_dp.default_compressor` (lossless; rendered images barely
compress, about 31 MB per push-pick-place demo with two 240x320 cameras at 10 Hz).

``jpegxl`` is the numcodecs codec of the ``imagecodecs`` package (codec id
``imagecodecs_jpegxl``), as Diffusion Policy registers it for its real-robot datasets:
``diffusion_policy/codecs/imagecodecs_numcodecs.py`` holds a copy of ``imagecodecs.numcodecs``
whose ``register_codecs()`` registers every codec (``JpegXl`` among them) with numcodecs, and its
``get_default_image_compressor`` picks ``JpegXl(effort=3, distance=0.3, decodingspeed=1)`` when
JPEG XL is available; the UMI conversion scripts built on it store camera images with
``JpegXl(level=..., numthreads=1)``, one frame per chunk, as here. A zarr written here opens wherever a
``imagecodecs_jpegxl`` codec is registered with numcodecs: Diffusion Policy after its
``register_codecs()``, or any process after :func:`register_codecs` here (or
``imagecodecs.numcodecs.register_codecs()``). The stored codec configuration holds only the
parameters Diffusion Policy's ``JpegXl.__init__`` accepts (newer imagecodecs add ``bitspersample``
and ``squeeze``, which its older copy would refuse in ``from_config``).

``imagecodecs`` is an optional dependency: ``pip install 'follow-the-expert[datasets]'``.

Quality is the JPEG-style 1..100 scale of libjxl's ``JxlEncoderDistanceFromQuality`` (as
``cjxl -q``), stored as the butteraugli ``distance`` it maps to (90 -> 1.0, 100 -> lossless), so
the file does not depend on how an imagecodecs version interprets ``level``. Effort 3 (as
Diffusion Policy's ``get_default_image_compressor``) keeps encoding at about 6 ms per 240x320
frame. Measured on a rendered push-pick-place demo (``benchmarks/bench_storage.py``): quality 92
stores 2.7 MB per demo at 40.9 dB PSNR.
"""

from __future__ import annotations

import functools
from typing import Any

from ..errors import FteError

__all__ = [
    "IMAGE_CODECS",
    "DEFAULT_JPEGXL_QUALITY",
    "JPEGXL_EFFORT",
    "jpegxl_distance",
    "image_compressor",
    "register_codecs",
]

#: Values of ``output.image_codec``.
IMAGE_CODECS = ("blosc", "jpegxl")
#: Quality used when ``output.image_quality`` is not set (about 2.7 MB / 41 dB per demo).
DEFAULT_JPEGXL_QUALITY = 92
#: libjxl encoder effort (1 fastest .. 9 slowest).
JPEGXL_EFFORT = 3
# The parameters of Diffusion Policy's JpegXl.__init__ (its imagecodecs_numcodecs.py).
_DP_JPEGXL_KEYS = ("level", "effort", "distance", "lossless", "decodingspeed", "photometric", "planar",
                   "usecontainer", "index", "keeporientation", "numthreads")
_EXTRA_HINT = "install the optional extra: pip install 'follow-the-expert[datasets]' (imagecodecs)"


def jpegxl_distance(quality: float) -> float:
    """Butteraugli distance for a JPEG-style quality, libjxl's ``JxlEncoderDistanceFromQuality``.

    ``q >= 100`` -> 0 (lossless); ``30 <= q < 100`` -> ``0.1 + (100 - q) * 0.09``;
    below 30 -> ``53/3000 q^2 - 23/20 q + 25``.
    """
    q = float(quality)
    if q >= 100:
        return 0.0
    if q >= 30:
        return 0.1 + (100.0 - q) * 0.09
    return 53.0 / 3000.0 * q * q - 23.0 / 20.0 * q + 25.0


def _imagecodecs(what: str):
    try:
        import imagecodecs
        import imagecodecs.numcodecs as icn
    except ImportError:
        raise FteError(f"{what}: the jpegxl image codec needs the imagecodecs package; {_EXTRA_HINT}") from None
    avail = getattr(imagecodecs.JPEGXL, "available", bool(imagecodecs.JPEGXL))
    if not avail:
        raise FteError(f"{what}: this imagecodecs build has no JPEG XL support; {_EXTRA_HINT}")
    return imagecodecs, icn


@functools.cache
def _jpegxl_class(what: str = "output.image_codec"):
    _, icn = _imagecodecs(what)
    base = getattr(icn, "Jpegxl", None) or icn.JpegXl  # renamed from JpegXl in newer imagecodecs

    class JpegXl(base):
        """imagecodecs' JPEG XL numcodecs codec whose stored configuration Diffusion Policy's copy reads."""

        codec_id = "imagecodecs_jpegxl"

        def get_config(self) -> dict[str, Any]:
            cfg = super().get_config()
            return {"id": self.codec_id, **{k: cfg[k] for k in _DP_JPEGXL_KEYS if k in cfg}}

    JpegXl.__module__ = __name__
    return JpegXl


def register_codecs() -> None:
    """Register the ``imagecodecs_jpegxl`` codec with numcodecs (to read a jpegxl zarr here).

    Raises :class:`fte.FteError` naming the ``datasets`` extra when imagecodecs is missing.
    """
    import numcodecs

    numcodecs.register_codec(_jpegxl_class("register_codecs"))


def image_compressor(codec: str = "blosc", quality: int | None = None, *, what: str = "output.image_codec"):
    """The numcodecs compressor for zarr image arrays.

    Parameters
    ----------
    codec : {"blosc", "jpegxl"}
    quality : int, optional
        JPEG-style 1..100 for ``jpegxl`` (default :data:`DEFAULT_JPEGXL_QUALITY`; 100 is
        lossless); must be None for ``blosc``.
    what : str
        Where the request came from, for error messages.

    Returns
    -------
    numcodecs codec (``Blosc`` or a JPEG XL codec registered with numcodecs).
    """
    if codec not in IMAGE_CODECS:
        raise FteError(f"{what}: expected one of {list(IMAGE_CODECS)}, got {codec!r}")
    if codec == "blosc":
        if quality is not None:
            raise FteError(f"{what}: image_quality applies to the jpegxl codec, not blosc (got {quality!r})")
        from .zarr_dp import default_compressor

        return default_compressor()
    q = DEFAULT_JPEGXL_QUALITY if quality is None else quality
    if isinstance(q, bool) or not 1 <= float(q) <= 100:
        raise FteError(f"{what}: image_quality must be within 1..100, got {quality!r}")
    cls = _jpegxl_class(what)
    register_codecs()
    d = jpegxl_distance(q)
    if d == 0.0:
        return cls(lossless=True, effort=JPEGXL_EFFORT, numthreads=1)
    return cls(distance=round(d, 6), lossless=False, effort=JPEGXL_EFFORT, numthreads=1)
