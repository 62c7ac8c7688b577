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
from fte.robot.surface import INSET_RATIO, _distinct_meshes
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


def zbuffer_faces(tris, cam):
    """(H, W) index of the nearest triangle whose projection holds the pixel centre, -1 for none."""
    pc = tris @ cam.viewmat[:3, :3].T + cam.viewmat[:3, 3]
    z = pc[..., 2]
    keep = np.flatnonzero((z > 0.01).all(axis=1))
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
    pix, tri, depth = (py * W + px)[inside], tri[inside], depth[inside]
    order = np.lexsort((depth, pix))  # per pixel, nearest first
    first = np.r_[True, pix[order][1:] != pix[order][:-1]]
    out = np.full(H * W, -1)
    out[pix[order][first]] = keep[tri[order][first]]
    return out.reshape(H, W)


def zbuffer_silhouette(tris, cam):
    """Pixels whose centre lies inside a projected triangle in front of the camera."""
    return zbuffer_faces(tris, cam) >= 0


def _iou(g, cam, ref):
    sil = render_scene(g, cam).alpha > 0.5
    return (sil & ref).sum() / (sil | ref).sum()


@pytest.mark.slow  # an image check of the surface; in CI's slow pass (the default suite's time)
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
    # the discs cover the visible area: less the inner layers under the outer shells (8.5 % of
    # the meshes' area, dropped as hidden; fte.robot.covered, tested below)
    assert 0.88 < s.n / (area / 0.004 ** 2) < 0.94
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


@pytest.mark.slow  # an image check of the surface; in CI's slow pass (the default suite's time)
def test_discs_sit_inset_under_the_surface_and_short_of_the_wall_behind():
    sp = 0.008
    r = load_robot(spot_arm_options())
    s = robot_surface(r, sp)
    on = robot_surface(r, sp, inset_ratio=0.0)  # the same discs on the surface
    np.testing.assert_array_equal(s.joint, on.joint)
    off = s.means - on.means
    depth = np.linalg.norm(off, axis=1)
    assert depth.max() <= INSET_RATIO * sp * (1 + 1e-9)
    assert np.mean(depth > 0.99 * INSET_RATIO * sp) > 0.5  # most at the full depth, less in thin walls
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


def test_covered_mask_finds_the_inner_of_nested_boxes_and_matches_brute_force():
    from fte.robot.covered import covered_mask
    from fte.robot.meshes import _box

    def box(half, c=(0, 0, 0)):
        v, f = _box(np.asarray(half, float))
        return (v + c)[f]

    # closed form: a box 2 mm inside another (both wound outwards) and one beside them
    outer, inner, beside = box([0.05, 0.03, 0.02]), box([0.048, 0.028, 0.018]), box([0.01] * 3, (0.1, 0, 0))
    T = np.concatenate([outer, inner, beside])
    rng = np.random.default_rng(1)

    def on(tris, n):
        k = rng.integers(0, len(tris), n)
        a, b = rng.random((2, n))
        flip = a + b > 1
        a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
        t = tris[k]
        cr = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0]), \
            cr / np.linalg.norm(cr, axis=1, keepdims=True)

    for tris, want in ((outer, False), (inner, True), (beside, False)):
        p, n = on(tris, 300)
        got = covered_mask(p, n, np.zeros(300, np.int64), T, np.zeros(len(T), np.int64), max_d=0.01)
        assert (got == want).all()
    # the inner box on another link (group) is not covered by this one's outer box
    p, n = on(inner, 100)
    assert not covered_mask(p, n, np.ones(100, np.int64), T, np.r_[np.zeros(12), np.ones(24)].astype(np.int64),
                            max_d=0.01).any()
    # a soup of triangles against a plain-numpy first hit along the ray (Moller-Trumbore)
    c = rng.uniform(0, 0.05, (400, 1, 3))
    S = c + rng.normal(0, 0.006, (400, 3, 3))
    p, d = rng.uniform(0, 0.05, (500, 3)), rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    got = covered_mask(p, d, np.zeros(500, np.int64), S, np.zeros(400, np.int64), max_d=0.01)
    e1, e2 = S[:, 1] - S[:, 0], S[:, 2] - S[:, 0]
    fn = np.cross(e1, e2)
    want = np.zeros(500, bool)
    for i in range(500):
        pv = np.cross(d[i], e2)
        det = (e1 * pv).sum(1)
        tv = p[i] - S[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (tv * pv).sum(1) / det
            qv = np.cross(tv, e1)
            v = (qv * d[i]).sum(1) / det
            t = (e2 * qv).sum(1) / det
        hit = (np.abs(det) > 1e-18) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6) & (t < 0.01)
        if hit.any():
            want[i] = fn[np.flatnonzero(hit)[np.argmin(t[hit])]] @ d[i] > 0
    assert 0.05 < want.mean() < 0.6
    np.testing.assert_array_equal(got, want)


def _close_up(r, q, grip, links, view, dist):
    from fte.robot.kinematics import link_poses

    M = link_poses(r, r.full_q(np.asarray(q, float), grip))
    pts = np.concatenate([m.triangles().reshape(-1, 3) @ M[m.joint, :3, :3].T + M[m.joint, :3, 3]
                          for m in load_meshes(r) if m.link in links])
    target = pts.mean(0)
    d = np.asarray(view, float) - target
    return Camera.look_at(target + dist * d / np.linalg.norm(d), target, width=W, height=H, fov_y=np.deg2rad(50))


@pytest.mark.slow  # an image check of the surface; in CI's slow pass (the default suite's time)
@pytest.mark.parametrize("view", [(0.9, -1.1, 0.7), (0.2, 1.2, 0.9)])
def test_the_spot_arms_colours_have_no_speckle(view):
    """The forearm and wrist 0.45 m away, unshaded: no pixel stands out from its 5x5 neighbourhood
    (salt-and-pepper freckles of the other colour: 0.27 % and 0.94 % of the arm's pixels before the
    hidden inner layers were dropped and the discs widened, 0.01 % and 0.04 % after)."""
    from scipy.ndimage import binary_erosion, median_filter

    r = load_robot(spot_arm_options())
    q = (0.0, -1.2, 1.9, 0.0, 0.9, 1.5708)
    cam = _close_up(r, q, 0.0, ("arm_link_el1", "arm_link_wr0", "arm_link_wr1"), view, 0.45)
    res = render_scene(posed_robot_gaussians(r, np.array(q), 0.0, shading=0.0), cam, background=np.ones(3))
    lum = np.asarray(res.rgb, dtype=float).mean(-1)
    lum = lum / 255 if res.rgb.dtype == np.uint8 else lum
    arm = binary_erosion(res.alpha > 0.5, iterations=3)
    assert arm.sum() > 10000
    assert np.mean(np.abs(lum - median_filter(lum, size=5))[arm] > 0.15) < 1e-3


def test_dae_meshes_read_as_pycollada_reads_them():
    # The Panda's visual meshes (COLLADA): every triangle where pycollada puts it (its node
    # transforms applied), in the diffuse colour of the effect its material binds.
    collada = pytest.importorskip("collada")
    from fte.robot.meshes import read_dae

    try:
        from fte.robot import panda_options

        r = load_robot(panda_options())
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"example-robot-data's Panda not available: {e}")
    paths = sorted({str(o.meshPath) for o in pin.buildGeomFromUrdf(
        r.model, str(r.urdf), pin.GeometryType.VISUAL, package_dirs=list(r.package_dirs)).geometryObjects})
    assert len(paths) == 10 and all(p.endswith(".dae") for p in paths)
    colours = set()
    for path in paths:
        d = collada.Collada(path)
        T, C = [], []
        for bp in (p for g in d.scene.objects("geometry") for p in g.primitives()
                   if isinstance(p, collada.triangleset.BoundTriangleSet)):
            T.append(bp.vertex[bp.vertex_index])
            C.append(np.repeat(np.asarray(bp.material.effect.diffuse[:3])[None], len(T[-1]), 0))
        T, C = np.concatenate(T), np.concatenate(C)
        v, f, rgb = read_dae(path)
        assert len(f) == len(T), path
        dist, idx = cKDTree(v[f].mean(1)).query(T.mean(1))
        assert dist.max() < 1e-7, path
        np.testing.assert_allclose(rgb[idx], C, atol=1e-6, err_msg=path)
        colours |= {tuple(np.round(c, 2)) for c in C}
    assert {(1.0, 1.0, 1.0), (0.25, 0.25, 0.25), (1.0, 0.0, 0.0)} <= colours  # white, dark grey, a red mark


@pytest.mark.slow  # an image check of the surface; in CI's slow pass (the default suite's time)
def test_the_panda_renders_in_its_mesh_colours():
    """Rendered unshaded, the Panda's pixels have the colour of the mesh face a z-buffer sees there
    (white body, dark grey joints and hand; it rendered in the URDF's white everywhere before)."""
    from scipy.ndimage import binary_dilation, binary_erosion

    from fte.robot.kinematics import link_poses

    try:
        from fte.robot import panda_options

        r = load_robot(panda_options())
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"example-robot-data's Panda not available: {e}")
    q = np.asarray(r.options.rest_q)
    meshes = load_meshes(r)
    M = link_poses(r, r.full_q(q, 0.0))
    tris = np.concatenate([m.triangles() @ M[m.joint, :3, :3].T[None] + M[m.joint, :3, 3] for m in meshes])
    cols = np.concatenate([m.face_rgb for m in meshes])
    target = tris.reshape(-1, 3).mean(0)
    cam = Camera.look_at(target + [0.6, -0.4, 0.2], target, width=W, height=H, fov_y=np.deg2rad(60))
    face = zbuffer_faces(tris, cam)
    ref = np.where(face[..., None] >= 0, cols[face], 1.0)
    edge = np.zeros((H, W), bool)
    jump = np.abs(np.diff(ref, axis=0)).max(-1) > 0.05
    edge[1:] |= jump
    edge[:-1] |= jump
    jump = np.abs(np.diff(ref, axis=1)).max(-1) > 0.05
    edge[:, 1:] |= jump
    edge[:, :-1] |= jump
    zone = binary_erosion(face >= 0, iterations=2) & ~binary_dilation(edge, iterations=2)
    dark = zone & (ref.max(-1) < 0.5)
    assert zone.sum() > 4000 and dark.sum() > 0.03 * zone.sum(), (zone.sum(), dark.sum())
    surf = robot_surface(r, 0.006)  # 1.6 px at this camera
    res = render_scene(posed_robot_gaussians(r, q, 0.0, surface=surf, shading=0.0), cam,
                       background=np.array([0.6, 0.8, 1.0]))
    img = np.asarray(res.rgb, dtype=float)
    img = img / 255 if res.rgb.dtype == np.uint8 else img
    err = np.abs(img - ref).max(-1)
    assert np.mean(err[zone] < 0.1) > 0.95, np.mean(err[zone] < 0.1)
    assert np.mean(err[dark] < 0.1) > 0.9, np.mean(err[dark] < 0.1)
