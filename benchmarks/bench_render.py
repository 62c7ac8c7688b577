"""Benchmark the CPU (numba) 3DGS renderer; compare with gausscam where it can run here.

Scenes are random but scan-like: Gaussians scattered over the surfaces of a room (floor, three
walls, a table with boxes and balls on it), about 1 cm in size, mostly opaque, viewed from a
robot-camera pose, so that most pixels are covered and saturate as in a real tabletop scan.
Prints the median wall time per frame (after warm-up) and frames per second.

    python benchmarks/bench_render.py [--quick] [--repeats 15]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from fte.gaussians import GaussianScene
from fte.scene.cameras import Camera
from fte.scene.render.cpu import render


def _uniform_on_box(rng, n, lo, hi):
    """Points on the surface of an axis-aligned box, area-weighted."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    ext = hi - lo
    areas = np.array([ext[1] * ext[2], ext[1] * ext[2], ext[0] * ext[2], ext[0] * ext[2], ext[0] * ext[1], ext[0] * ext[1]])
    face = rng.choice(6, size=n, p=areas / areas.sum())
    p = lo + rng.random((n, 3)) * ext
    axis = face // 2
    side = face % 2
    p[np.arange(n), axis] = np.where(side == 0, lo[axis], hi[axis])
    return p


def make_scene(n: int, sh_degree: int, seed: int = 0) -> GaussianScene:
    """A random scan-like room of ``n`` Gaussians with SH of ``sh_degree``."""
    rng = np.random.default_rng(seed)
    parts = {  # name: (fraction, sampler)
        "floor": (0.25, lambda m: np.c_[rng.uniform(-2, 2, m), rng.uniform(-1, 3, m), np.zeros(m)]),
        "back": (0.15, lambda m: np.c_[rng.uniform(-2, 2, m), np.full(m, 3.0), rng.uniform(0, 2.5, m)]),
        "left": (0.1, lambda m: np.c_[np.full(m, -2.0), rng.uniform(-1, 3, m), rng.uniform(0, 2.5, m)]),
        "right": (0.1, lambda m: np.c_[np.full(m, 2.0), rng.uniform(-1, 3, m), rng.uniform(0, 2.5, m)]),
        "table": (0.15, lambda m: _uniform_on_box(rng, m, (-0.6, 0.2, 0.0), (0.6, 1.0, 0.75))),
        "boxes": (0.1, lambda m: np.concatenate([
            _uniform_on_box(rng, m // 2, (-0.4, 0.4, 0.75), (-0.2, 0.6, 0.95)),
            _uniform_on_box(rng, m - m // 2, (0.1, 0.5, 0.75), (0.25, 0.65, 1.05))])),
    }
    base_rgb = {"floor": (0.55, 0.45, 0.35), "back": (0.8, 0.8, 0.75), "left": (0.6, 0.7, 0.8),
                "right": (0.75, 0.7, 0.6), "table": (0.45, 0.3, 0.2), "boxes": (0.2, 0.4, 0.8)}
    pts, rgbs = [], []
    for name, (frac, fn) in parts.items():
        pts.append(fn(int(round(frac * n))))
        rgbs.append(np.broadcast_to(base_rgb[name], pts[-1].shape))
    m_rest = n - sum(len(p) for p in pts)
    d = rng.normal(size=(m_rest, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centres = np.array([[0.0, 0.3, 0.85], [0.35, 0.8, 0.83]])[rng.integers(0, 2, m_rest)]
    pts.append(centres + 0.08 * d)  # two balls
    rgbs.append(np.broadcast_to((0.85, 0.2, 0.15), pts[-1].shape))
    means = np.concatenate(pts)[:n]
    rgb = np.clip(np.concatenate(rgbs)[:n] + rng.normal(0, 0.08, (n, 3)), 0.02, 0.98)
    means += rng.normal(0, 0.003, means.shape)  # scan noise
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    scales = np.exp(rng.normal(np.log(0.008), 0.5, (n, 3)))
    opac = np.where(rng.random(n) < 0.6, rng.uniform(0.8, 1.0, n), rng.uniform(0.05, 0.8, n))
    k = (sh_degree + 1) ** 2
    sh = np.zeros((n, k, 3))
    sh[:, 0] = (rgb - 0.5) / 0.28209479177387814
    if k > 1:
        sh[:, 1:] = rng.normal(0, 0.08, (n, k - 1, 3))
    return GaussianScene(means=means.astype(np.float32), quats_wxyz=q.astype(np.float32),
                         scales=scales.astype(np.float32), opacities=opac.astype(np.float32),
                         sh=sh.astype(np.float32))


def make_camera(width: int, height: int) -> Camera:
    return Camera.look_at((0.3, -0.9, 1.4), (0.0, 0.7, 0.7), width=width, height=height,
                          fov_y=np.deg2rad(58.0), name="bench")


def time_it(fn, repeats: int, warmup: int = 2) -> float:
    """Median seconds per call after ``warmup`` calls."""
    return time_stats(fn, repeats, warmup)[0]


def time_stats(fn, repeats: int, warmup: int = 2) -> tuple[float, float]:
    """(median, min) seconds per call after ``warmup`` calls (the min is what a quiet machine gives)."""
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts), min(ts)


def ours(scene: GaussianScene, cam: Camera, sh_degree: int | None = None):
    return render(scene.means, scene.quats_wxyz, scene.scales, scene.opacities, scene.sh,
                  cam.viewmat, cam.K, cam.width, cam.height, sh_degree=sh_degree)


def gausscam_renderer(scene: GaussianScene, cam: Camera):
    """A zero-argument render function through gausscam (SH degree 0), or raise with the reason."""
    if not (np.isclose(cam.K[0, 0], cam.K[1, 1]) and np.allclose(cam.K[:2, 2], (cam.width / 2, cam.height / 2))):
        raise RuntimeError("gausscam needs square pixels and a centred principal point")
    os.environ.setdefault("XDG_RUNTIME_DIR", "/tmp")
    import wgpu  # noqa: F401
    from gausscam.backends.webgpu import Pipeline, pick_variant

    r_wc = cam.world_from_cam[:3, :3]
    d = dict(
        xyz=scene.means.astype(np.float32), rot=scene.quats_wxyz.astype(np.float32),
        scale=scene.scales.astype(np.float32), opacity=scene.opacities.astype(np.float32),
        sh=np.ascontiguousarray(scene.sh[:, 0, :], dtype=np.float32),
        slots=np.zeros(0, np.int32),  # static cloud, no robot links
        W=np.int32(cam.width), H=np.int32(cam.height),
        fovy=np.float32(np.rad2deg(cam.fov[1])),
        cam_pos=cam.center[None].astype(np.float32),
        # gausscam takes MuJoCo camera axes (y up, z backward): flip OpenCV's y and z
        cam_xmat=(r_wc * np.array([1.0, -1.0, -1.0]))[None].astype(np.float32),
    )
    pipe = Pipeline(d, "", variant=pick_variant(""))
    pipe.set_links(np.zeros((1, 3), np.float32), np.array([[1.0, 0, 0, 0]], np.float32))
    pipe.set_cam(d["cam_pos"], d["cam_xmat"])

    def fn():
        rgb, depth = pipe.render_frame()
        return pipe.unpack(rgb, depth)

    return fn


def compare_gausscam(scene: GaussianScene, cam: Camera, repeats: int) -> None:
    """Print ours against gausscam on the same SH-0 scene and camera, or why it cannot run."""
    label = f"N={scene.n:,d} SH0 {cam.height}x{cam.width}"
    try:
        import gausscam  # noqa: F401
    except Exception as e:  # noqa: BLE001
        print(f"gausscam unavailable: not importable ({type(e).__name__}: {e}); try `pip install gausscam wgpu`")
        return
    try:
        fn = gausscam_renderer(scene, cam)
        fn()
    except Exception as e:  # noqa: BLE001 - report whatever stops it (no driver, limits, ...)
        msg = " ".join(str(e).split())
        print(f"gausscam unavailable here: {type(e).__name__}: {msg[:400]}")
        try:
            import wgpu
            ads = [a for a in wgpu.gpu.enumerate_adapters_sync() if a.info["backend_type"] == "Vulkan"]
            for a in ads:
                print(f"  Vulkan adapter: {a.info['device']} ({a.info['vendor']}), "
                      f"max storage buffers per stage {a.limits.get('max-storage-buffers-per-shader-stage')}")
            if not ads:
                print("  no Vulkan adapter (software Vulkan: apt-get install mesa-vulkan-drivers)")
        except Exception:  # noqa: BLE001
            pass
        return
    t_g = time_it(fn, repeats)
    t_o = time_it(lambda: ours(scene, cam), repeats)
    print(f"gausscam vs ours, {label}: gausscam {t_g * 1e3:.1f} ms, ours {t_o * 1e3:.1f} ms, "
          f"ours is {t_g / t_o:.1f}x faster")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="300k at 240x320 only")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--save-image", default=None, help="write the 300k SH-3 240x320 frame to this PNG")
    args = ap.parse_args(argv)
    import numba

    print(f"numba {numba.__version__}, {numba.get_num_threads()} threads, layer after first call below; "
          f"cpus={os.cpu_count()}")
    sizes = [(320, 240)] if args.quick else [(320, 240), (640, 480)]
    counts = [300_000] if args.quick else [300_000, 1_000_000]
    rows = []
    if args.save_image:
        import matplotlib.pyplot as plt

        res = ours(make_scene(300_000, 3), make_camera(320, 240))
        plt.imsave(args.save_image, res.rgb_uint8)
        print(f"saved {args.save_image}")
    for n in counts:
        for deg in (0, 3):
            scene = make_scene(n, deg)
            for w, h in sizes:
                cam = make_camera(w, h)
                t, tmin = time_stats(lambda: ours(scene, cam), args.repeats)
                cov = ours(scene, cam).alpha.mean()
                rows.append((n, deg, f"{h}x{w}", t * 1e3, 1.0 / t, tmin * 1e3))
                print(f"  N={n:>9,d} SH{deg} {h}x{w}: {t * 1e3:7.1f} ms/frame  {1 / t:6.1f} fps  "
                      f"(min {tmin * 1e3:.1f} ms; mean alpha {cov:.3f})", flush=True)
    # The built-in example scenes, from their own scene camera.
    from fte.config import config_from_dict
    from fte.examples import list_examples
    from fte.task import build_task_scene
    from fte.task.render import camera_rig as build_cameras

    for ex in list_examples():
        cfg = config_from_dict(ex.config())
        sc = build_task_scene(cfg).composed()
        base = build_cameras(cfg).cameras[0]
        for w, h in sizes:
            cam = base.scaled(w / base.width) if (w, h) != (base.width, base.height) else base
            t, tmin = time_stats(lambda: ours(sc, cam), args.repeats)
            rows.append((sc.n, f"{sc.sh_degree} ({ex.name})", f"{h}x{w}", t * 1e3, 1.0 / t, tmin * 1e3))
            print(f"  {ex.name} ({sc.n:,d} Gaussians) {h}x{w}: {t * 1e3:7.1f} ms/frame  {1 / t:6.1f} fps", flush=True)
    print(f"threading layer: {numba.threading_layer()}")
    compare_gausscam(make_scene(300_000, 0), make_camera(320, 240), max(3, args.repeats // 3))
    print("\n| N | SH | H x W | ms/frame (median) | fps (median) | ms/frame (min) |")
    print("|---|---|---|---|---|---|")
    for n, deg, hw, ms, fps, msmin in rows:
        print(f"| {n:,d} | {deg} | {hw} | {ms:.1f} | {fps:.1f} | {msmin:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
