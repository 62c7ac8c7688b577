"""Shared fixtures: smooth synthetic demos whose exact derivatives are known."""

from __future__ import annotations

import os

# As the fte command does for its process (see README): numba's parallel launches are slow on
# small shared machines with libgomp's default wait policy. Set before numba loads.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from fte.demo import make_demo  # noqa: E402


def smooth_demo(n: int = 600, rate: float = 100.0, marks=(200, 400), gripper_switch: float | None = None):
    """A smooth pose trajectory (sinusoids) with operator marks."""
    t = np.arange(n) / rate
    pos = np.stack([0.4 + 0.15 * np.sin(0.7 * t), 0.1 * np.cos(0.9 * t) - 0.1, 0.2 + 0.05 * np.sin(1.3 * t + 0.3)], 1)
    rv = np.stack([np.pi - 0.3 * np.sin(0.5 * t), 0.2 * np.sin(0.8 * t), 0.4 * np.cos(0.6 * t)], 1)
    quat = Rotation.from_rotvec(rv).as_quat()
    grip = np.zeros(n) if gripper_switch is None else (t > gripper_switch).astype(float)
    return make_demo(t, pos, quat, grip, marks=list(marks), source="smooth")


@pytest.fixture
def demo():
    return smooth_demo()


def small_cameras(cfg: dict, width: int, height: int, *, on_links: bool = True) -> None:
    """Shrink a task dict's cameras to ``width x height`` for a fast test, in place. A camera with a
    sensor keeps rendering at twice the output size (its intrinsics scaled), so the area resize is
    still exercised; ``on_links=False`` drops the cameras mounted on robot links (a task without a
    robot, or without joints)."""
    if not on_links:
        cfg["cameras"] = [c for c in cfg["cameras"] if c.get("mount") != "link"]
    for cam in cfg["cameras"]:
        cam["width"], cam["height"] = width, height
        if cam.get("sensor"):
            f = 2 * width / cam["sensor"]["width"]
            if cam.get("intrinsics") is not None:
                cam["intrinsics"] = [v * f for v in cam["intrinsics"]]
            cam["sensor"] = {"width": 2 * width, "height": 2 * height}
