"""Robot surface Gaussians rendered by the CPU splat renderer against a plain-numpy z-buffer
rasterisation of the same URDF visual meshes, loaded and posed by pinocchio (coal meshes,
``updateGeometryPlacements``); the blue-noise disc selection against a brute-force check."""

import functools
import tempfile

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fte.robot import load_robot, posed_robot_gaussians, robot_surface, spot_arm_options
from fte.robot.meshes import LinkMesh, load_meshes
from fte.robot.poisson import poisson_disk_count, poisson_disk_mask
from fte.robot.surface import _distinct_meshes
from fte.scene.cameras import Camera
from fte.scene.render.cpu import render_scene

pin = pytest.importorskip("pinocchio")

H, W = 240, 320


@functools.lru_cache(maxsize=4)
def _geometry(model, urdf, package_dirs):
    return pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.VISUAL, package_dirs=list(package_dirs))


def pinocchio_triangles(robot, q, gripper):
    """(F, 3, 3) task-frame triangles of the visual geometry, loaded and posed by pinocchio."""
    gm = _geometry(robot.model, str(robot.urdf), tuple(robot.package_dirs))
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


def _iou(g, cam, ref):
    sil = render_scene(g, cam).alpha > 0.5
    return (sil & ref).sum() / (sil | ref).sum()


# Cameras 0.6-0.7 m from the arm (the arm 25-40 px thick), the default 4 mm discs (1.6 px there).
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
    assert ref.sum() > 3000  # the arm fills a good part of the image
    assert _iou(g, cam, ref) >= 0.9


@pytest.mark.parametrize("example", ["push-pick-place", "sweep"])
def test_silhouette_in_the_examples_scene_camera(example):
    """The arm as the examples render it (their robot, ROBOT_SPACING_M, camera 0 at 240x320, about
    1.3 m away, the arm 10-20 px thick) in five configurations of the expert's own path solved by IK."""
    from fte.config import load_config
    from fte.examples import write_example
    from fte.io.loaders import load_demo
    from fte.joint_space import check_expert, start_configuration
    from fte.task.render import ROBOT_SPACING_M, camera_rig
    from fte.task.robot import task_robot

    cfg = load_config(write_example(example, tempfile.mkdtemp(), scene_assets=False))
    robot = task_robot(cfg)
    expert = load_demo(cfg.expert_path, demo_key=cfg.demo_key)
    q = check_expert(robot, expert, start_configuration(robot, expert)[0]).q[0]
    cam = camera_rig(cfg).cameras[0]
    assert (cam.height, cam.width) == (H, W)
    surf = robot_surface(robot, ROBOT_SPACING_M)
    ious = []
    for k in np.linspace(0, expert.n - 1, 6).round().astype(int)[:5]:  # the last: back at the start
        grip = float(expert.gripper[k])
        ref = zbuffer_silhouette(pinocchio_triangles(robot, q[k], grip), cam)
        assert ref.sum() > 1000  # the arm is in view
        ious.append(_iou(posed_robot_gaussians(robot, q[k], grip, surface=surf), cam, ref))
    assert min(ious) >= 0.9, np.round(ious, 3)


def test_surface_colours_come_from_mtl_and_urdf():
    r = load_robot(spot_arm_options())
    s = robot_surface(r)
    cols = np.unique(np.round(s.rgb, 3), axis=0)
    assert any(np.allclose(c, [0.878, 0.667, 0.227], atol=2e-3) for c in cols)  # spot.mtl "wrap"
    assert any(np.allclose(c, [0.1, 0.1, 0.1]) for c in cols)  # spot.mtl "BlackAbs"
    meshes = {m.link: m for m in load_meshes(r)}
    np.testing.assert_allclose(meshes["arm_link_hr0"].face_rgb, 0.2)  # URDF colour (arm_link_hr0 has no mtl)
    # ... but arm_link_hr0 repeats arm_link_sh1 (same triangles, same joint) and is sampled once,
    # with sh1's MTL colours: no grey disc on that joint, and the discs cover the other meshes' area
    j = meshes["arm_link_hr0"].joint
    assert meshes["arm_link_sh1"].joint == j
    assert not np.isclose(s.rgb[s.joint == j], 0.2).all(axis=1).any()
    area = sum(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum()
               for t in (m.triangles() for m in meshes.values() if m.link != "arm_link_hr0"))
    assert area == pytest.approx(0.626, abs=1e-3)
    assert s.n == pytest.approx(area / 0.004 ** 2, rel=0.005)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-9)


def _point_triangle_distance(q, T):
    """(F,) distance from the point q (3,) to triangles T (F, 3, 3): to the plane where the foot is
    inside the triangle, else to the nearest edge (plain numpy)."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = ((q - a) * n).sum(1)
    f = q - h[:, None] * n
    inside = np.all([((np.cross(v1 - v0, f - v0)) * n).sum(1) >= 0 for v0, v1 in ((a, b), (b, c), (c, a))], axis=0)

    def seg(p0, p1):
        e = p1 - p0
        t = np.clip(((q - p0) * e).sum(1) / (e * e).sum(1), 0, 1)
        return np.linalg.norm(q - (p0 + t[:, None] * e), axis=1)

    return np.where(inside, np.abs(h), np.minimum(np.minimum(seg(a, b), seg(b, c)), seg(c, a)))


def test_discs_sit_inset_under_the_surface_and_short_of_the_wall_behind():
    sp = 0.008
    r = load_robot(spot_arm_options())
    s = robot_surface(r, sp)
    on = robot_surface(r, sp, inset_ratio=0.0)  # the same discs on the surface
    np.testing.assert_array_equal(s.joint, on.joint)
    off = s.means - on.means
    depth = np.linalg.norm(off, axis=1)
    assert depth.max() <= 0.4 * sp * (1 + 1e-9)
    assert np.mean(depth > 0.99 * 0.4 * sp) > 0.6  # most at the full 3.2 mm, less in thin walls
    moved = depth > 1e-9  # (a disc whose smooth normal turns against its face, at a fold, stays on it)
    inward = -off[moved] / depth[moved, None]
    assert ((inward * s.normals[moved]).sum(1) > 0).all()  # under the face, not over it
    meshes = _distinct_meshes(load_meshes(r))
    rng = np.random.default_rng(0)
    for j in np.unique(s.joint):
        T = np.concatenate([m.triangles() for m in meshes if m.joint == j])
        fn = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
        ok = np.linalg.norm(fn, axis=1) > 0
        T, fn = T[ok], fn[ok]
        for i in rng.choice(np.flatnonzero((s.joint == j) & moved), 150, replace=False):
            across = fn @ off[i] > 0  # faces turned against the disc's outward direction -off
            # the centre is no nearer to the surface across the material than to its own face
            assert _point_triangle_distance(s.means[i], T[across]).min() >= depth[i] * (1 - 1e-6), (j, i)


def _mesh(tris, joint=1):
    t = np.asarray(tris, dtype=np.float64)
    return LinkMesh(name="m", link="l", joint=joint, joint_from_mesh=np.eye(4), vertices=t.reshape(-1, 3),
                    faces=np.arange(t.size // 3).reshape(-1, 3), face_rgb=np.full((len(t), 3), 0.5))


def test_repeated_meshes_are_sampled_once():
    a = [[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[1, 0, 0], [1, 1, 0], [0, 1, 0]]]
    same = [a[1][1:] + a[1][:1], a[0]]  # other triangle order, corners rotated
    moved = np.asarray(a) + [0, 0, 1e-3]
    out = _distinct_meshes([_mesh(a), _mesh(same), _mesh(moved), _mesh(a, joint=2)])
    assert [(m.joint, float(m.vertices[:, 2].max())) for m in out] == [(1, 0.0), (1, 1e-3), (2, 0.0)]


def test_poisson_disk_selection_is_a_maximal_spread_subset():
    rng = np.random.default_rng(3)
    # two faces of a 1 mm plate (opposite normals) and a second link overlapping the first
    m = 6000
    p = np.c_[rng.random((m, 2)), rng.choice([0.0, 1e-3], m)]
    n = np.zeros((m, 3))
    n[:, 2] = np.where(p[:, 2] > 0, 1.0, -1.0)
    grp = rng.choice([1, 2], m)
    r = 0.05
    keep = poisson_disk_mask(p, n, grp, r)
    tree = cKDTree(p)
    for i in range(m):  # brute force: kept points have no earlier kept neighbour, others have one
        near = [j for j in tree.query_ball_point(p[i], r * (1 - 1e-9)) if j < i and keep[j]
                and grp[j] == grp[i] and n[j] @ n[i] > 0]
        assert keep[i] == (not near), i
    # each (face, link) pair is covered on its own: about the same number of points in each
    counts = [(keep & (grp == g) & (n[:, 2] == s)).sum() for g in (1, 2) for s in (-1, 1)]
    assert min(counts) > 0.8 * max(counts)
    k = poisson_disk_count(p, n, grp, 600, radius0=0.2)  # four unit squares: 150 each
    assert abs(int(k.sum()) - 600) <= 3


def test_facing_away_distance_matches_brute_force():
    from fte.robot.nearest import facing_away_distance

    rng = np.random.default_rng(7)
    c = rng.uniform(0, 0.05, (300, 1, 3))
    T = c + rng.normal(0, 0.004, (300, 3, 3))  # a soup of small and a few large triangles
    T[:5] = c[:5] + rng.normal(0, 0.03, (5, 3, 3))
    tg = rng.integers(0, 2, 300)
    p = rng.uniform(0, 0.05, (400, 3))
    d = rng.normal(size=(400, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    g = rng.integers(0, 2, 400)
    got = facing_away_distance(p, d, g, T, tg, max_d=0.006)
    fn = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    for i in range(len(p)):
        sel = (tg == g[i]) & (fn @ d[i] < 0)
        ref = _point_triangle_distance(p[i], T[sel]).min()
        if ref <= 0.006:
            assert got[i] == pytest.approx(ref, abs=1e-12), i
        else:
            assert got[i] == np.inf, i
    assert 0.3 < np.isfinite(got).mean() < 0.95  # a real mix of hits and misses
