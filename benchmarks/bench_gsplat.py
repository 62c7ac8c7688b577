"""The gsplat (CUDA) renderer against the CPU renderer: same scene, same cameras, PSNR and ms per frame.

Prepared for a machine with a GPU (``pip install 'follow-the-expert[gpu]'``: torch + gsplat). Renders the
push-pick-place example scene (the plant capture included) and a random 1M-Gaussian scene from the example's
cameras with both backends, prints PSNR of gsplat against ours and median times. Without CUDA it says so and
exits 0.

Run: ``python benchmarks/bench_gsplat.py [--repeats 20]``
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
    a = ap.parse_args(argv)
    from fte.scene.render import cpu, gsplat_backend

    ok, why = gsplat_backend.is_available()
    if not ok:
        print(f"gsplat backend unavailable ({why}): nothing to compare here")
        return 0
    import torch

    from fte.config import config_from_dict
    from fte.examples import get_example
    from fte.task import build_task_scene
    from fte.task.render import camera_rig as build_cameras

    cfg = config_from_dict(get_example("push-pick-place").config())
    scene = build_task_scene(cfg).composed()
    rig = build_cameras(cfg)
    from bench_render import make_scene  # noqa: E402

    scenes = {"push-pick-place": scene, "random 1M SH3": make_scene(1_000_000, 3)}
    for name, sc in scenes.items():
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
                  f"cpu {tc * 1e3:.1f} ms, gsplat {tg * 1e3:.2f} ms, ratio {tc / tg:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
