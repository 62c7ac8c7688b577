"""Incremental demo rendering (fte.scene.render.incremental) equals the full render.

The reference is the CPU renderer itself run on the concatenated scene of every frame (the path
every demo took before); the incremental renderer must give the same images. It is checked on
random scenes built to hit the corner cases (parts that stop, move, leave the view, ties in depth
with static Gaussians, long Gaussians outside the view reaching in, which the block culling must
keep) and on whole demos of the built-in examples.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.gaussians import GaussianScene
from fte.scene.cameras import Camera
from fte.scene.render.cpu import render
from fte.scene.render.incremental import IncrementalRenderer, Part
from fte.scene.transform import Sim3, transform_scene


def _random(rng, n, centre, spread, scale=(0.005, 0.05), degree=1):
    q = rng.normal(size=(n, 4))
    sh = rng.normal(0, 0.5, (n, (degree + 1) ** 2, 3))
    return GaussianScene(
        means=(np.asarray(centre) + rng.uniform(-spread, spread, (n, 3))).astype(np.float32),
        quats_wxyz=(q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32),
        scales=np.exp(rng.uniform(np.log(scale[0]), np.log(scale[1]), (n, 3))).astype(np.float32),
        opacities=rng.uniform(0.05, 1.0, n).astype(np.float32), sh=sh.astype(np.float32))


def _scenes(seed=0):
    rng = np.random.default_rng(seed)
    static = [_random(rng, 3000, (0, 0, 0), 0.5)]
    # long thin Gaussians centred outside the view, reaching into it (culling must keep them)
    far = _random(rng, 60, (0, 0, 0), 0.2)
    ang = rng.uniform(0, 2 * np.pi, 60)
    far = GaussianScene(means=(np.c_[1.6 * np.cos(ang), 1.6 * np.sin(ang), rng.uniform(-0.3, 0.3, 60)]).astype(np.float32),
                        quats_wxyz=far.quats_wxyz, scales=np.c_[np.full(60, 0.6), np.full((60, 2), 0.01)].astype(np.float32),
                        opacities=far.opacities, sh=far.sh)
    static.append(far)
    static = GaussianScene.concat(static)
    box = _random(rng, 300, (0, 0, 0), 0.06, degree=2)
    grip = _random(rng, 200, (0, 0, 0), 0.04, degree=0)
    # a part Gaussian at exactly the depth of a static one, over it: ties must keep scene order
    return static, box, grip


def _frames(n=8):
    out = []
    for k in range(n):
        box_pose = np.eye(4)
        if 2 <= k <= 5:  # still, then pushed, then still again
            box_pose[:3, :3] = Rotation.from_euler("z", 20 * (k - 1), degrees=True).as_matrix()
            box_pose[:3, 3] = (0.05 * (k - 1), 0.02, 0.1)
        elif k > 5:
            box_pose[:3, 3] = (0.2, 0.02, 0.1)
        g = np.eye(4)
        g[:3, :3] = Rotation.from_euler("xyz", [10 * k, 5, -7 * k], degrees=True).as_matrix()
        g[:3, 3] = (-0.3 + 0.12 * k, 0.1 * np.sin(k), 0.25) if k < 7 else (3.0, 0.0, 0.25)  # last: out of view
        out.append((box_pose, g))
    return out


def _full(static, parts, cam, deg, bg, **kw):
    sc = GaussianScene.concat([static] + parts)
    return render(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, cam.viewmat, cam.K, cam.width, cam.height,
                  background=bg, sh_degree=deg, **kw)


@pytest.mark.parametrize("antialiased", [False, True])
def test_incremental_equals_full_render_static_and_moving_cameras(antialiased):
    static, box, grip = _scenes()
    bg = (0.1, 0.2, 0.3)
    inc = IncrementalRenderer(static, sh_degree=2, background=bg, antialiased=antialiased)
    front = Camera.look_at((1.2, -0.8, 0.9), (0, 0, 0), up=(0, 0, 1), width=72, height=56, fov_y=np.deg2rad(55))
    for k, (box_pose, g) in enumerate(_frames()):
        placed_box = transform_scene(box, Sim3(1.0, box_pose[:3, :3], box_pose[:3, 3]))
        placed_grip = transform_scene(grip, Sim3(1.0, g[:3, :3], g[:3, 3]))
        if k == 3:  # a part Gaussian at exactly a static one's place, in front of nothing else
            m = placed_box.means.copy()
            m[0] = static.means[5]
            placed_box = GaussianScene(m, placed_box.quats_wxyz, placed_box.scales, placed_box.opacities, placed_box.sh)
        parts = [Part(("box", box_pose.tobytes(), k == 3), placed_box), Part(("grip", g.tobytes()), placed_grip)]
        # a moving camera looking down from the gripper
        wrist = Camera(K=front.K, viewmat=np.linalg.inv(g @ np.array([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.6],
                                                                        [0, 0, 0, 1.0]])), height=56, width=72)
        for name, cam, reuse in (("front", front, True), ("wrist", wrist, False)):
            ours = inc.render(name, cam.viewmat, cam.K, cam.width, cam.height, parts, reuse=reuse)
            ref = _full(static, [placed_box, placed_grip], cam, 2, bg, antialiased=antialiased)
            for a, b in ((ours.rgb, ref.rgb), (ours.alpha, ref.alpha), (ours.depth, ref.depth)):
                np.testing.assert_array_equal(a, b, err_msg=f"frame {k} {name}")
        if k in (1, 4):  # only the tiles the parts touch were composited again
            assert 0 < inc.last_dirty < 1
        assert ref.alpha.max() > 0.5


def test_dirty_tiles_resume_from_checkpoints_and_equal_the_full_render():
    """A part moving behind, through and in front of a dense static layer: a dirty tile resumes
    from its checkpoint (the state after the static Gaussians in front of every part) when the
    part stays behind it, and starts over when the part comes in front of it; every frame is the
    full render's, bit for bit."""
    rng = np.random.default_rng(5)
    # a dense layer facing the camera (hundreds of entries per tile), and a few Gaussians behind it
    layer = _random(rng, 4000, (0, 0, 0), 0.5, scale=(0.01, 0.04))
    layer = GaussianScene(np.c_[layer.means[:, :2], rng.uniform(-0.05, 0.05, 4000)].astype(np.float32),
                          layer.quats_wxyz, layer.scales, rng.uniform(0.02, 0.15, 4000).astype(np.float32), layer.sh)
    back = _random(rng, 200, (0, 0, -0.4), 0.4)
    static = GaussianScene.concat([layer, back])
    blob = _random(rng, 150, (0, 0, 0), 0.05, scale=(0.01, 0.03), degree=0)
    cam = Camera.look_at((0.0, 0.0, 2.0), (0, 0, 0), up=(0, 1, 0), width=64, height=48, fov_y=np.deg2rad(40))
    inc = IncrementalRenderer(static, sh_degree=1, background=(0.3, 0.3, 0.3))
    resumed, starts = [], []
    # the blob behind the layer, moving sideways; then through it and in front; then behind again
    zs = [-0.3, -0.3, -0.3, -0.3, -0.1, 0.0, 0.2, 0.3, -0.3, -0.3]
    for k, z in enumerate(zs):
        pose = np.eye(4)
        pose[:3, 3] = (-0.2 + 0.04 * k, 0.05 * np.sin(k), z)
        placed = transform_scene(blob, Sim3(1.0, pose[:3, :3], pose[:3, 3]))
        ours = inc.render("c", cam.viewmat, cam.K, cam.width, cam.height, [Part(("blob", pose.tobytes()), placed)])
        ref = _full(static, [placed], cam, 1, (0.3, 0.3, 0.3))
        for a, b in ((ours.rgb, ref.rgb), (ours.alpha, ref.alpha), (ours.depth, ref.depth)):
            np.testing.assert_array_equal(a, b, err_msg=f"frame {k}")
        resumed.append(inc.last_resumed)
        view = inc._views["c"]
        starts.append(int((view.ck_pos >= 0).sum()))
    assert resumed[0] == 0 and starts[0] > 0  # the first frame composites everything and takes checkpoints
    assert min(resumed[1:4]) > 0.3  # behind the layer: most of each dirty tile's list is skipped
    assert resumed[7] < 0.1  # in front of the layer: nothing to resume from
    assert resumed[9] > 0.3  # behind again: checkpoints (re)taken on the way are used


def _gaussians(scene):
    return scene.means, scene.quats_wxyz, scene.scales, scene.opacities, scene.sh


def test_lane_compositor_equals_scalar_compositor():
    """The incremental renderer's vectorised tile compositor gives the scalar one's pixels bit for
    bit where its special cases are: pixels that stop (T < 1e-4) part-way, long tilted needles whose
    box corners underflow exp (the per-pixel exp path), boxes one pixel wide or high, and tiles cut
    by the image edge. The reference is ``render()``, whose compositor is the scalar loop."""
    rng = np.random.default_rng(11)
    cam = Camera.look_at((0.3, -0.2, -2.5), (0, 0, 0), up=(0, -1, 0), width=56, height=40, fov_y=np.deg2rad(40))
    # dense opaque layers: most pixels stop
    dense = _random(rng, 300, (0, 0, 0), 0.8, scale=(0.05, 0.4))
    dense = GaussianScene(dense.means, dense.quats_wxyz, dense.scales, rng.uniform(0.9, 1.0, 300).astype(np.float32),
                          dense.sh)
    # needles, 6-sigma length 70-220 px in the 160 x 112 image and sub-pixel thick, at many angles (their
    # box corners are far below exp's range)
    n = 40
    ang = rng.uniform(0, np.pi, n)
    q = np.c_[np.cos(ang / 2), np.zeros(n), np.zeros(n), np.sin(ang / 2)]  # about the view axis (z)
    needles = GaussianScene(means=np.c_[rng.uniform(-0.6, 0.6, (n, 2)), np.full(n, 0.0)].astype(np.float32),
                            quats_wxyz=q.astype(np.float32),
                            scales=np.c_[rng.uniform(0.2, 0.6, n), np.full((n, 2), 1e-5)].astype(np.float32),
                            opacities=rng.uniform(0.5, 1.0, n).astype(np.float32),
                            sh=rng.normal(0, 0.5, (n, 1, 3)).astype(np.float32))
    # tiny Gaussians: boxes of one or two pixels
    tiny = _random(rng, 400, (0, 0, 0), 0.7, scale=(1e-4, 2e-3), degree=0)
    for scene, sizes in ((dense, [(56, 40), (17, 33)]), (needles, [(56, 40), (160, 112)]),
                         (tiny, [(56, 40), (1, 1), (31, 16)])):
        inc = IncrementalRenderer(scene, background=(0.2, 0.3, 0.4))
        for w, h in sizes:
            k = cam.K.copy()
            k[0, 2], k[1, 2] = w / 2 + 0.37, h / 2 - 0.21
            ours = inc.render("c", cam.viewmat, k, w, h, reuse=False)
            ref = render(*_gaussians(scene), cam.viewmat, k, w, h, background=(0.2, 0.3, 0.4))
            for a, b in ((ours.rgb, ref.rgb), (ours.alpha, ref.alpha), (ours.depth, ref.depth)):
                np.testing.assert_array_equal(a, b, err_msg=f"{w}x{h}")
            assert ref.alpha.max() > 0.1
    assert (ref.alpha > 0).mean() > 0.01  # the tiny Gaussians are drawn
    dense_ref = render(*_gaussians(dense), cam.viewmat, cam.K, 56, 40)
    assert (dense_ref.alpha > 0.9998).mean() > 0.3  # many pixels stopped


def test_bin_tiles16_equals_cpu_binning():
    """The incremental renderer's binning gives cpu._bin_tiles' per-tile lists (same order)."""
    from fte.scene.render.cpu import _bin_tiles
    from fte.scene.render.incremental import _bin_tiles16

    rng = np.random.default_rng(3)
    for w, h, m in ((320, 240, 5000), (17, 33, 300), (1, 1, 5), (100, 60, 0)):
        x0, y0 = rng.integers(0, w, m), rng.integers(0, h, m)
        x1 = np.minimum(x0 + rng.geometric(0.1, m) - 1, w - 1)
        y1 = np.minimum(y0 + rng.geometric(0.1, m) - 1, h - 1)
        boxes = np.c_[x0 | (x1 << 16), y0 | (y1 << 16)].astype(np.int32)
        tx, n_tiles = (w + 15) // 16, ((w + 15) // 16) * ((h + 15) // 16)
        ref = _bin_tiles(boxes, tx, n_tiles, 16, 2, np.zeros(2, np.int64))
        ours = _bin_tiles16(boxes, tx, n_tiles)
        np.testing.assert_array_equal(ours[0], ref[0])
        np.testing.assert_array_equal(ours[1], ref[1])
        assert w == 1 or m == 0 or ref[0][-1] > m  # boxes spanning several tiles


def test_argsort_u32_equals_cpu_radix_sort():
    """The one-thread sort gives cpu._radix_argsort_u32's (stable) permutation: ties, a constant
    digit (skipped pass), the depths of a frame, empty."""
    from fte.scene.render.cpu import _radix_argsort_u32
    from fte.scene.render.incremental import _argsort_u32

    rng = np.random.default_rng(4)
    depths = rng.uniform(0.05, 8.0, 30000).astype(np.float32)
    depths[::7] = depths[3]  # many ties
    for keys in (depths.view(np.uint32), rng.integers(0, 2 ** 32, 5000, dtype=np.uint64).astype(np.uint32),
                 (rng.integers(0, 50, 4000) << 11).astype(np.uint32), np.zeros(0, np.uint32)):
        ref = _radix_argsort_u32(keys, 2, np.zeros(8, np.int64))
        np.testing.assert_array_equal(_argsort_u32(keys), ref)
        np.testing.assert_array_equal(ref, np.argsort(keys, kind="stable"))


def test_block_culling_is_conservative():
    """Blocks the culling drops hold no Gaussian the projection would keep."""
    from fte.scene.render.cpu import _NREC, EPS2D, _preprocess
    from fte.scene.render.incremental import CULL_GRAIN, _Blocks, _morton_order

    static, _, _ = _scenes(1)
    order = _morton_order(static.means)
    m, q, s, o, sh = (np.ascontiguousarray(a[order]) for a in (static.means, static.quats_wxyz, static.scales,
                                                                 static.opacities, static.sh))
    blocks = _Blocks.of(m, s, o, CULL_GRAIN)
    rng = np.random.default_rng(2)
    dropped_some = False
    for _ in range(12):
        eye = rng.uniform(-0.4, 0.4, 3)  # inside the cloud, looking at a part of it
        d = rng.normal(size=3)
        cam = Camera.look_at(eye, eye + 0.3 * d / np.linalg.norm(d), up=(0.01, 0.02, 1), width=40, height=30,
                             fov_y=np.deg2rad(rng.uniform(15, 60)))
        keep = blocks.keep(cam.viewmat, cam.K, 40, 30, 0.01, 1e10, EPS2D)
        n = len(m)
        rec = np.empty((n, _NREC), np.float32)
        valid = np.zeros(n, np.bool_)
        _preprocess(m, q, s, o, sh, 1, cam.viewmat, cam.K, 40, 30, 0.01, 1e10, EPS2D, False, rec, rec.view(np.int32),
                    np.empty(n, np.float32), valid, 1, np.zeros(1, np.int64), np.zeros(0, np.int32),
                    np.zeros(0, np.bool_), CULL_GRAIN, False, np.zeros(4))
        vis_blocks = np.unique(np.flatnonzero(valid) // CULL_GRAIN)
        assert keep[vis_blocks].all()
        dropped_some |= not keep.all()
        assert valid.any()
    assert dropped_some


def _episode(example: str, index: int = 0):
    """The inputs ``fte synth`` gives DemoRenderer.render_episode for demo ``index`` (as in fte.task.outputs)."""
    import tempfile

    from fte.config import load_config
    from fte.examples import write_example
    from fte.io.episode import resample_episode
    from fte.methods import synthesize_method
    from fte.outcomes import object_motion_of
    from fte.pipeline import prepare
    from fte.task import build_task_scene, plan_task
    from fte.task.outputs import _nearest
    from fte.task.render import camera_rig

    cfg = load_config(write_example(example, tempfile.mkdtemp(), scene_assets=False))
    _, model = prepare(cfg)
    scene = build_task_scene(cfg)
    plan = plan_task(cfg)
    res = synthesize_method("fte", model, plan, index + 1, cfg.synth.seed, scene=scene)
    b = res.batch
    t, p, q, g = b.t[index], b.pos[index], b.quat_xyzw[index], b.gripper[index]
    tr, pr, qr, gr, _ = resample_episode(t, p, q, g, float(cfg.render.rate_hz))
    movable = [o.name for o in scene.objects.objects if o.movable]
    m = object_motion_of(plan, model, b.pos, b.quat_xyzw, b.gripper, b.t, b.bounds, res.object_poses)
    traj = {nm: m.poses[nm][index] for nm in movable if nm in m.poses}
    near = _nearest(t, tr)
    idx = int(res.perturbations.index[index])
    from fte.scene.render.demos import camera_perturbations

    kw = dict(perturbation=camera_perturbations(camera_rig(cfg), res.perturbations.seed, idx),
              jitter_seed=[res.perturbations.seed, idx, 0x1D])
    if any(c.mount == "link" for c in cfg.cameras):  # cameras on the robot's links: posed by its joints
        from fte.robot.ik import solve_ik
        from fte.task.robot import task_robot

        kw["joints"] = solve_ik(task_robot(cfg), pr, qr).q[0]
    return cfg, scene, (pr, qr, gr, {nm: v[near] for nm, v in traj.items()}), kw


def _compare_demo(example, frames=None):
    from fte.task.render import demo_renderer

    cfg, scene, (pr, qr, gr, traj), kw = _episode(example)
    if frames is not None:
        pr, qr, gr, traj = pr[frames], qr[frames], gr[frames], {k: v[frames] for k, v in traj.items()}
        if "joints" in kw:
            kw["joints"] = kw["joints"][frames]
    a = demo_renderer(cfg, scene, "cpu").render_episode(pr, qr, gr, traj, **kw)
    b = demo_renderer(cfg, scene, "cpu", incremental=False).render_episode(pr, qr, gr, traj, **kw)
    assert set(a) == set(b) and len(a) == len(cfg.cameras) == 3
    for c in a:
        d = np.abs(a[c].astype(np.int16) - b[c].astype(np.int16))
        assert d.max() <= 1, (example, c, int(d.max()))
        assert a[c].std() > 5  # a real image
    return a, b


def test_incremental_demo_frames_equal_full_render():
    """A few frames of a push-pick-place demo, every camera (box at rest, pushed, carried)."""
    a, b = _compare_demo("push-pick-place", frames=np.r_[0:3, 45:48, 90:92])
    for c in a:
        assert np.array_equal(a[c], b[c])


@pytest.mark.slow
@pytest.mark.parametrize("example", ["push-pick-place", "sweep", "write-a"])
def test_incremental_whole_demos_equal_full_render(example):
    _compare_demo(example)


def test_robot_demo_frames_equal_full_render():
    """With the arm rendered (its links' poses and quaternions computed for the whole episode in
    batched calls, the scene camera's tiles resumed from checkpoints), frames equal the full
    render of each frame's concatenated scene, which places every link frame by frame."""
    from fte.robot.ik import solve_ik
    from fte.task.render import demo_renderer
    from fte.task.robot import task_robot

    cfg, scene, (pr, qr, gr, traj), kw = _episode("push-pick-place")
    kw.pop("joints", None)
    robot = task_robot(cfg)
    fr = slice(40, 48)
    pr, qr, gr, traj = pr[fr], qr[fr], gr[fr], {k: v[fr] for k, v in traj.items()}
    joints = solve_ik(robot, pr, qr).q[0]
    assert np.ptp(joints, axis=0).max() > 0.01  # the arm moves
    inc = demo_renderer(cfg, scene, "cpu", robot=robot)
    full = demo_renderer(cfg, scene, "cpu", robot=robot, incremental=False)
    a = inc.render_episode(pr, qr, gr, traj, joints=joints, **kw)
    b = full.render_episode(pr, qr, gr, traj, joints=joints, **kw)
    for c in a:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)
    # the batched link poses and quaternions are the frame-by-frame ones
    body = inc.robot
    poses, quats = inc._episode_links(joints, gr)
    for k in range(len(joints)):
        np.testing.assert_array_equal(poses[k], body.poses(joints[k], float(gr[k])))
        for link in range(body.n_links):
            g1, g2 = body.gaussians(link, poses[k, link]), body.gaussians(link, poses[k, link], quats[k, link])
            np.testing.assert_array_equal(g1.quats_wxyz, g2.quats_wxyz)
