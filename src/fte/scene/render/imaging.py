"""What a camera does to a rendered image before it is stored: greyscale and area downsizing.

Spot's SDK and the paper authors' recorder and rollout (``AssistiveRoboticsUNH/spot-meta-teleop``,
``MnAkash/diffusion_policy`` ``rollout/spot_rollout.py``) take a sensor image, turn a one-channel
(greyscale) image into three equal channels (``cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)``) and shrink
it with ``cv2.resize(..., interpolation=cv2.INTER_AREA)`` (640x480 to 320x240). These functions do
the same in numpy, to the same values (``tests/test_fisheye.py`` compares them with OpenCV):

* :func:`gray_replicated`: OpenCV's ``COLOR_RGB2GRAY`` luma (BT.601, ``0.299 R + 0.587 G + 0.114 B``
  in OpenCV's 15-bit fixed point for 8-bit images, rounded) in all three channels.
* :func:`area_resize`: each output pixel is the mean of the input pixels its footprint covers, a
  partly covered input pixel weighted by the covered fraction (OpenCV's ``INTER_AREA`` for
  shrinking). For integer factors that is the exact box mean, rounded half up as OpenCV does.
"""

from __future__ import annotations

import numpy as np

from ...errors import input_error

__all__ = ["luma", "gray_replicated", "area_resize", "area_weights"]

# OpenCV's fixed-point RGB -> grey coefficients of its 8-bit path (imgproc color_rgb: RY15, GY15,
# BY15, 15 fractional bits, 9798 + 19235 + 3735 = 2^15): 0.299, 0.587, 0.114.
_R2Y, _G2Y, _B2Y, _SHIFT = 9798, 19235, 3735, 15


def luma(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (...) uint8 luma, OpenCV's ``COLOR_RGB2GRAY`` (see :func:`gray_replicated`)."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.shape[-1] != 3:
        raise input_error("luma", "rgb", f"expected (..., 3) uint8, got {a.shape} {a.dtype}")
    y = a[..., 0] * np.uint32(_R2Y)  # uint32 from here on (the sum stays below 2^23)
    y += a[..., 1] * np.uint32(_G2Y)
    y += a[..., 2] * np.uint32(_B2Y)
    y += np.uint32(1 << (_SHIFT - 1))
    y >>= np.uint32(_SHIFT)
    return y.astype(np.uint8)


def gray_replicated(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 RGB -> (..., 3) uint8 with the luma in every channel.

    The luma is ``(9798 R + 19235 G + 3735 B + 2^14) >> 15``, OpenCV's ``COLOR_RGB2GRAY`` for 8-bit
    images; replicating it is ``COLOR_GRAY2BGR`` (so the channel order does not matter after).
    """
    y = luma(rgb)
    return np.repeat(y[..., None], 3, axis=-1)


def area_weights(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) float64: the share of input pixel ``j`` in output pixel ``i`` along one axis.

    Output pixel ``i`` covers ``[i s, (i + 1) s)`` of the input axis, ``s = n_in / n_out``; its
    weights are the overlaps of that interval with each input pixel ``[j, j + 1)``, divided by ``s``
    (each row sums to 1).
    """
    if not (0 < n_out <= n_in):
        raise input_error("area_resize", "size", f"expected 0 < output <= input, got {n_out} from {n_in}")
    s = n_in / n_out
    lo = np.arange(n_out)[:, None] * s
    hi = lo + s
    j = np.arange(n_in)[None, :]
    return np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None) / s


def area_resize(image: np.ndarray, width: int, height: int) -> np.ndarray:
    """Shrink an image (H, W) or (H, W, C) to ``height x width`` by area averaging (``INTER_AREA``).

    Parameters
    ----------
    image : (H, W[, C]) uint8 or float array, H >= height, W >= width
    width, height : int
        Output size, pixels.

    Returns
    -------
    (height, width[, C]) array of the input's dtype (uint8 rounded half up, as OpenCV).
    """
    a = np.asarray(image)
    if a.ndim not in (2, 3):
        raise input_error("area_resize", "image", f"expected (H, W) or (H, W, C), got {a.shape}")
    h, w = a.shape[:2]
    width, height = int(width), int(height)
    if (h, w) == (height, width):
        return a.copy()
    if h % height == 0 and w % width == 0 and a.dtype == np.uint8:  # integer factors: exact box sums
        fy, fx = h // height, w // width
        acc = np.zeros((height, width) + a.shape[2:], np.uint32)
        for i in range(fy):  # strided slices: a few passes over the image, no float temporaries
            for j in range(fx):
                acc += a[i::fy, j::fx]
        n = fy * fx
        if n == 4 and fy == 2:  # OpenCV's 2x2 path: (sum + 2) >> 2, ties up
            return ((acc + 2) >> 2).astype(np.uint8)
        return np.rint(acc / n).astype(np.uint8)  # its other paths: ties to even
    x = a.astype(np.float64)
    half_up = False
    if h % height == 0 and w % width == 0:  # integer factors: the exact box mean
        fy, fx = h // height, w // width
        out = x.reshape((height, fy, width, fx) + a.shape[2:]).mean(axis=(1, 3))
    else:
        wy, wx = area_weights(h, height), area_weights(w, width)
        out = np.tensordot(wy, x, axes=(1, 0))  # rows, then columns
        out = np.moveaxis(np.tensordot(wx, out, axes=(1, 1)), 0, 1)
    if a.dtype == np.uint8:
        r = np.floor(out + 0.5) if half_up else np.rint(out)
        return np.clip(r, 0, 255).astype(np.uint8)
    return out.astype(a.dtype)
