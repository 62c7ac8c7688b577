"""What the built-in examples' images show: the table opaque in the scene camera."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.path import Path as MPath
from scipy.ndimage import binary_erosion

from fte.config import config_from_dict
from fte.examples import get_example
from fte.scene.cameras import Camera
from fte.scene.render.cpu import render_scene
from fte.task.example_scene import build_example_scene
from fte.task.render import camera_rig


def _cfg(name):
    return config_from_dict(get_example(name).config())


def _top_polygon_mask(cfg, cam, erode_px=3):
    """Pixels inside the projection of the table's top face (from the config's pose and size)."""
    oc = cfg.objects["table"]
    c, s = np.asarray(oc.pose.pos, dtype=float), np.asarray(oc.size_m, dtype=float)
    corners = np.array([[sx * s[0] / 2, sy * s[1] / 2, s[2] / 2] for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]) + c
    pc = corners @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
    assert (pc[:, 2] > 0).all()
    uv = np.c_[cam.K[0, 0] * pc[:, 0] / pc[:, 2] + cam.K[0, 2], cam.K[1, 1] * pc[:, 1] / pc[:, 2] + cam.K[1, 2]]
    yy, xx = np.mgrid[0:cam.height, 0:cam.width]
    inside = MPath(uv).contains_points(np.c_[xx.ravel() + 0.5, yy.ravel() + 0.5]).reshape(cam.height, cam.width)
    return binary_erosion(inside, iterations=erode_px)


@pytest.mark.parametrize("name", ["push-pick-place", "sweep"])
def test_the_table_is_opaque(name):
    # The table alone (nothing in front of it), in the example's scene camera and from above:
    # inside its top, what is below must not show through (alpha was 0.85-0.95 with one layer).
    cfg = _cfg(name)
    bg = build_example_scene(cfg, plant=False).background
    table = bg.subset(bg.labels == bg.label_names.index("table"))
    front = next(c for c in camera_rig(cfg).cameras if c.name == "front")
    top = Camera.look_at(np.asarray(cfg.objects["table"].pose.pos) + [0.0, -0.1, 0.9],
                         np.asarray(cfg.objects["table"].pose.pos), width=320, height=240, fov_y=np.deg2rad(50))
    for cam in (front, top):
        inside = _top_polygon_mask(cfg, cam)
        assert inside.sum() > 0.3 * cam.width * cam.height  # the table fills much of the view
        a = render_scene(table, cam).alpha[inside]
        assert a.min() >= 0.99, (cam.name, float(a.min()), float(np.median(a)))
