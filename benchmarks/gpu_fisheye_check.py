"""GPU check: the fisheye test pattern rendered by gsplat lands where the fisheye model puts it.

The same scene as ``tests/test_fisheye.py``: small Gaussians at known angles (0..60 deg off-axis,
five azimuths) 1 m in front of a Spot-like body fisheye (320x240 output intrinsics). For the
equidistant model (k1..k4 = 0, gsplat's classic EWA fisheye path) and for a distorted one (gsplat's
unscented-transform path, ``radial_coeffs``, ``with_ut=True``), it reports the intensity centroids'
distance to the model's projections (``fte.scene.cameras.fisheye_project``; OpenCV's
``cv2.fisheye.projectPoints`` too when cv2 imports), and the CPU renderer's image against gsplat's
(max / mean absolute alpha difference). Exit status 1 if a centroid is off by more than ``--tol``
pixels, 2 when gsplat cannot run here (the reason is printed).

    python benchmarks/gpu_fisheye_check.py [--tol 0.1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from fte.gaussians import SH_C0, GaussianScene  # noqa: E402
from fte.scene.cameras import fisheye_project  # noqa: E402
from fte.scene.render.cpu import render as render_cpu  # noqa: E402
from fte.scene.render.gsplat_backend import is_available  # noqa: E402

K_FE = np.array([[164.7, 0.0, 158.5], [0.0, 164.2, 121.2], [0.0, 0.0, 1.0]])
CASES = {"equidistant": (0.0, 0.0, 0.0, 0.0), "distorted": (-0.035, 0.012, -0.004, 0.0006)}


def pattern(sigma_m: float = 0.004, opacity: float = 0.6):
    th, ph = np.meshgrid(np.radians([0, 15, 30, 45, 60]), np.radians([0, 50, 130, 200, 290]), indexing="ij")
    th, ph = th.ravel(), ph.ravel()
    d = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=1)
    n = len(d)
    sc = GaussianScene(means=d.astype(np.float32), quats_wxyz=np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32),
                       scales=np.full((n, 3), sigma_m, np.float32), opacities=np.full(n, opacity, np.float32),
                       sh=np.full((n, 1, 3), 0.5 / SH_C0, np.float32))
    return sc, d


def centroids(alpha: np.ndarray, uv: np.ndarray, half: int = 6) -> np.ndarray:
    out = []
    for u, v in uv:
        j0, i0 = int(np.floor(u)) - half, int(np.floor(v)) - half
        win = alpha[i0:i0 + 2 * half + 1, j0:j0 + 2 * half + 1].astype(np.float64)
        ii, jj = np.mgrid[i0:i0 + win.shape[0], j0:j0 + win.shape[1]]
        w = max(win.sum(), 1e-12)
        out.append(((win * (jj + 0.5)).sum() / w, (win * (ii + 0.5)).sum() / w))
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tol", type=float, default=0.1, help="max centroid error, px")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    ok, why = is_available()
    if not ok:
        print(f"gsplat unavailable: {why}")
        return 2
    import gsplat
    import torch

    from fte.scene.render.gsplat_backend import render as render_gs

    sc, d = pattern()
    res = {"gsplat": getattr(gsplat, "__version__", "?"), "torch": torch.__version__,
           "device": torch.cuda.get_device_name(0), "cases": {}}
    fail = False
    for name, dist in CASES.items():
        uv = fisheye_project(d, K_FE, dist)
        inside = (uv[:, 0] > 8) & (uv[:, 0] < 312) & (uv[:, 1] > 8) & (uv[:, 1] < 232)
        args_ = (sc.means, sc.quats_wxyz, sc.scales, sc.opacities, sc.sh, np.eye(4), K_FE, 320, 240)
        kw = dict(camera_model="fisheye", distortion=dist)
        t0 = time.perf_counter()
        g = render_gs(*args_, **kw)
        torch.cuda.synchronize()
        t_gs = time.perf_counter() - t0
        c = render_cpu(*args_, **kw)
        err_gs = np.linalg.norm(centroids(g.alpha, uv[inside]) - uv[inside], axis=1)
        err_cpu = np.linalg.norm(centroids(c.alpha, uv[inside]) - uv[inside], axis=1)
        row = {"distortion": list(dist), "n_inside": int(inside.sum()),
               "gsplat_centroid_err_px_max": float(err_gs.max()), "gsplat_centroid_err_px_mean": float(err_gs.mean()),
               "cpu_centroid_err_px_max": float(err_cpu.max()),
               "alpha_abs_diff_max": float(np.abs(g.alpha - c.alpha).max()),
               "alpha_abs_diff_mean": float(np.abs(g.alpha - c.alpha).mean()),
               "gsplat_first_call_s": t_gs}
        try:
            import cv2

            ref, _ = cv2.fisheye.projectPoints(d[:, None, :].astype(np.float64), np.zeros(3), np.zeros(3), K_FE,
                                               np.array(dist))
            row["model_vs_opencv_px_max"] = float(np.abs(ref[:, 0] - uv).max())
        except ImportError:
            pass
        res["cases"][name] = row
        fail |= not (err_gs.max() <= args.tol)
        print(f"{name:12s} gsplat centroid error max {err_gs.max():.4f} px (mean {err_gs.mean():.4f}), "
              f"cpu {err_cpu.max():.4f} px, |alpha gsplat - cpu| max {row['alpha_abs_diff_max']:.4f}")
    res["pass"] = not fail
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=2))
    print(json.dumps(res, indent=2))
    return 1 if fail else 0


if __name__ == "__main__":
    sys.exit(main())
