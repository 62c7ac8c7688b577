"""Robot surface Gaussians rendered by the CPU splat renderer against a plain-numpy z-buffer
rasterisation of the same URDF visual meshes, loaded and posed by pinocchio (coal meshes,
``updateGeometryPlacements``)."""

import numpy as np
import pytest

from fte.robot import load_robot, posed_robot_gaussians, robot_surface, spot_arm_options
from fte.scene.cameras import Camera
from fte.scene.render.cpu import render_scene

pin = pytest.importorskip("pinocchio")

H, W = 240, 320


def pinocchio_triangles(robot, q, gripper):
    """(F, 3, 3) task-frame triangles of the visual geometry, loaded and posed by pinocchio."""
    gm = pin.buildGeomFromUrdf(robot.model, str(robot.urdf), pin.GeometryType.VISUAL,
                               package_dirs=list(robot.package_dirs))
    d, gd = robot.model.createData(), gm.createData()
    pin.forwardKinematics(robot.model, d, robot.full_q(q, gripper))
    pin.updateGeometryPlacements(robot.model, d, gm, gd)
    out = []
    for o, M in zip(gm.geometryObjects, gd.oMg):
        g = o.geometry
        v = np.array(g.vertices())
        f = np.array([[t[0], t[1], t[2]] for t in (g.tri_indices(i) for i in range(g.num_tris))])
        w = v @ M.rotation.T + M.translation
        w = w @ robot.task_from_base[:3, :3].T + robot.task_from_base[:3, 3]
        out.append(w[f])
    return np.concatenate(out)


def zbuffer_silhouette(tris, cam):
    """Pixels whose centre lies inside a projected triangle in front of the camera (nearest depth kept)."""
    pc = tris @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
    z = pc[..., 2]
    keep = (z > 0.01).all(axis=1)
    pc, z = pc[keep], z[keep]
    K = cam.K
    u = K[0, 0] * pc[..., 0] / z + K[0, 2]
    v = K[1, 1] * pc[..., 1] / z + K[1, 2]
    x0 = np.clip(np.floor(u.min(1) - 0.5), 0, W - 1).astype(int)
    x1 = np.clip(np.ceil(u.max(1) - 0.5), 0, W - 1).astype(int)
    y0 = np.clip(np.floor(v.min(1) - 0.5), 0, H - 1).astype(int)
    y1 = np.clip(np.ceil(v.max(1) - 0.5), 0, H - 1).astype(int)
    nx, ny = x1 - x0 + 1, y1 - y0 + 1
    cnt = nx * ny
    tri = np.repeat(np.arange(len(pc)), cnt)
    start = np.repeat(np.cumsum(cnt) - cnt, cnt)
    local = np.arange(cnt.sum()) - start
    px = x0[tri] + local % nx[tri]
    py = y0[tri] + local // nx[tri]
    cx, cy = px + 0.5, py + 0.5
    ax, ay = u[tri, 0], v[tri, 0]
    bx, by = u[tri, 1], v[tri, 1]
    qx, qy = u[tri, 2], v[tri, 2]
    den = (by - qy) * (ax - qx) + (qx - bx) * (ay - qy)
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    l0 = ((by - qy) * (cx - qx) + (qx - bx) * (cy - qy)) / den
    l1 = ((qy - ay) * (cx - qx) + (ax - qx) * (cy - qy)) / den
    l2 = 1 - l0 - l1
    inside = ok & (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
    depth = l0 * z[tri, 0] + l1 * z[tri, 1] + l2 * z[tri, 2]
    zbuf = np.full(H * W, np.inf)
    np.minimum.at(zbuf, (py * W + px)[inside], depth[inside])
    return np.isfinite(zbuf).reshape(H, W)


# Cameras 0.6-0.7 m from the arm (the arm 25-40 px thick). The renderer's screen-space dilation
# (0.3 px^2, as in 3DGS) widens any splat silhouette by about one pixel, so a thinner arm in the
# image (a camera further away) scores lower for that reason alone (0.85 at 1.3 m).
@pytest.mark.parametrize("q, grip, view", [
    ((0.0, -1.2, 1.9, 0.0, 0.9, 1.5708), 0.0, (0.9, -1.1, 0.7)),
    ((0.6, -0.7, 1.2, 0.8, -0.5, 0.3), 1.0, (0.2, 1.2, 0.9)),
])
def test_silhouette_matches_a_zbuffer_of_the_meshes(q, grip, view):
    r = load_robot(spot_arm_options())
    q = np.array(q)
    g = posed_robot_gaussians(r, q, grip)
    tris = pinocchio_triangles(r, q, grip)
    target = tris.reshape(-1, 3).mean(0)
    eye = target + 0.55 * (np.array(view) - target)
    cam = Camera.look_at(eye, target, width=W, height=H, fov_y=np.deg2rad(50))
    ref = zbuffer_silhouette(tris, cam)
    img = render_scene(g, cam)
    sil = img.alpha > 0.5
    iou = (sil & ref).sum() / (sil | ref).sum()
    assert ref.sum() > 3000  # the arm fills a good part of the image
    assert iou >= 0.9, iou


def test_surface_colours_come_from_mtl_and_urdf():
    r = load_robot(spot_arm_options())
    s = robot_surface(r)
    cols = np.unique(np.round(s.rgb, 3), axis=0)
    assert any(np.allclose(c, [0.878, 0.667, 0.227], atol=2e-3) for c in cols)  # spot.mtl "wrap"
    assert any(np.allclose(c, [0.1, 0.1, 0.1]) for c in cols)  # spot.mtl "BlackAbs"
    assert any(np.allclose(c, [0.2, 0.2, 0.2]) for c in cols)  # URDF colour (arm_link_hr0 has no mtl)
    assert s.n == pytest.approx(0.732 / 0.004 ** 2, rel=0.01)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-9)
