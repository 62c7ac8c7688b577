"""The gsplat (CUDA) renderer against the CPU renderer, as one short script for a GPU machine.

Prepared for a machine with a GPU (``pip install 'follow-the-expert[gpu]'``: torch + gsplat). It

1. renders the example scenes (write-a, push-pick-place, sweep; the plant capture included), the plant
   alone and a random 1M-Gaussian scene from each example's cameras (240x320) with both backends and
   prints PSNR of gsplat against the CPU renderer and median ms per frame (fps);
2. times batched cameras: one ``gsplat.rasterization`` call with C = 1, 4, 16 stacked viewmats;
3. runs a sharded rendered run, ``fte synth --example push-pick-place --renderer gsplat --shard-size 4``
   (``--demos``, default 8), and prints its wall time per demo.

Without CUDA it says what is missing after checking everything up to that point, and exits 0.

Run: ``python benchmarks/bench_gsplat.py [--repeats 20] [--demos 8]``
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--demos", type=int, default=8, help="demos of the sharded rendered run")
    a = ap.parse_args(argv)
    from fte.config import config_from_dict
    from fte.examples import get_example
    from fte.scene.plant import load_plant
    from fte.scene.render import cpu, gsplat_backend
    from fte.task import build_task_scene
    from fte.task.render import camera_rig as build_cameras

    # Everything that needs no GPU first: the scenes and cameras are built and the arguments converted.
    cfgs = {nm: config_from_dict(get_example(nm).config()) for nm in ("write-a", "push-pick-place", "sweep")}
    scenes = {nm: (build_task_scene(c).composed(), build_cameras(c)) for nm, c in cfgs.items()}
    scenes["plant"] = (load_plant(), scenes["push-pick-place"][1])
    from bench_render import make_scene  # noqa: E402

    scenes["random 1M SH3"] = (make_scene(1_000_000, 3), scenes["push-pick-place"][1])
    for nm, (sc, rig) in scenes.items():
        cam = rig.cameras[0]
        gsplat_backend.to_gsplat_args(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, cam.viewmat, cam.K,
                                      cam.width, cam.height)
    print(f"prepared {len(scenes)} scenes: {', '.join(f'{k} ({v[0].n} Gaussians)' for k, v in scenes.items())}")
    ok, why = gsplat_backend.is_available()
    if not ok:
        print(f"gsplat backend unavailable ({why}): needs a CUDA device with torch and gsplat; stopping here")
        return 0
    import torch

    for name, (sc, rig) in scenes.items():
        for cam in rig.cameras:
            vm = cam.viewmat if not rig.wrist[rig.cameras.index(cam)] else rig.cameras[0].viewmat
            args = (sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, vm, cam.K, cam.width, cam.height)
            ref = cpu.render(*args)
            out = gsplat_backend.render(*args)
            mse = float(np.mean((np.asarray(ref.rgb, np.float64) - np.asarray(out.rgb, np.float64)) ** 2))
            psnr = 10 * np.log10(1.0 / max(mse, 1e-20))

            def t_med(fn):
                fn()
                ts = []
                for _ in range(a.repeats):
                    torch.cuda.synchronize()
                    t0 = time.perf_counter()
                    fn()
                    torch.cuda.synchronize()
                    ts.append(time.perf_counter() - t0)
                return float(np.median(ts))

            tc = t_med(lambda: cpu.render(*args))
            tg = t_med(lambda: gsplat_backend.render(*args))
            print(f"{name:18s} {cam.name:6s} {cam.height}x{cam.width}: PSNR gsplat vs cpu {psnr:.1f} dB, "
                  f"cpu {tc * 1e3:.1f} ms, gsplat {tg * 1e3:.2f} ms ({1 / tg:.0f} fps), ratio {tc / tg:.1f}x")
    _batched(scenes["push-pick-place"], a.repeats, torch)
    _sharded_run(a.demos)
    return 0


def _batched(scene_rig, repeats: int, torch) -> None:
    """fps of one rasterization call over C cameras (the scene camera, slightly moved)."""
    from gsplat import rasterization

    from fte.scene.cameras import perturb_viewmats
    from fte.scene.render import gsplat_backend

    sc, rig = scene_rig
    cam = rig.cameras[0]
    for c in (1, 4, 16):
        vms = np.stack([perturb_viewmats(cam.viewmat, np.array([0.01 * i, 0, 0]), np.zeros(3)) for i in range(c)])
        kw = gsplat_backend.to_gsplat_args(sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, vms[0], cam.K,
                                           cam.width, cam.height, torch_module=torch)
        kw["viewmats"] = torch.as_tensor(vms, dtype=torch.float32, device="cuda")
        kw["Ks"] = kw["Ks"].expand(c, 3, 3).contiguous()
        if kw.get("backgrounds") is not None:
            kw["backgrounds"] = kw["backgrounds"].expand(c, -1).contiguous()
        ts = []
        with torch.no_grad():
            for _ in range(repeats + 1):
                torch.cuda.synchronize()
                t0 = time.perf_counter()
                rasterization(**kw)
                torch.cuda.synchronize()
                ts.append(time.perf_counter() - t0)
        t = float(np.median(ts[1:]))
        print(f"batched {c:2d} cameras {cam.height}x{cam.width}: {t * 1e3:.2f} ms per call, {c / t:.0f} frames/s")


def _sharded_run(n: int) -> None:
    import shutil
    import subprocess
    import tempfile

    out = tempfile.mkdtemp(prefix="fte-gsplat-run-")
    cmd = [sys.executable, "-m", "fte.cli", "synth", "--example", "push-pick-place", "--renderer", "gsplat",
           "--num-demos", str(n), "--shard-size", "4", "--out", out, "--quiet", "--no-plots"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True)
    wall = time.perf_counter() - t0
    print(f"sharded rendered run with gsplat: {n} demos in {wall:.1f} s ({wall / n:.2f} s per demo)")
    shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
