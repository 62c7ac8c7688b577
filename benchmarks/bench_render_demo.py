"""CPU-seconds per rendered demo: full render of every frame vs the incremental renderer.

Renders demo 0 of a built-in example (the frames ``fte synth`` renders: scene camera and wrist
camera at the dataset rate) with ``DemoRenderer(..., incremental=False)`` (every frame is
``render(concat(scene + moved parts))``, as before) and with the default incremental path
(fte.scene.render.incremental), in the same process, alternating, and prints the median
``time.process_time()`` (CPU-seconds of all threads) per demo, the ratio, the per-camera split of
the incremental path (medians), and whether the images are identical.

    python benchmarks/bench_render_demo.py [--example push-pick-place] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--example", default="push-pick-place")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    import numba
    from test_render_incremental import _episode

    from fte.scene.render import incremental
    from fte.task.render import demo_renderer

    cfg, scene, (pr, qr, gr, traj), kw = _episode(args.example)
    full = demo_renderer(cfg, scene, "cpu", incremental=False)
    print(f"{args.example}: {len(pr)} frames x {len(cfg.cameras)} cameras "
          f"({', '.join(c.name for c in cfg.cameras)}), {full.static.n:,d} static Gaussians, "
          f"numba {numba.get_num_threads()} threads")
    # per-camera CPU time of the incremental path
    split: dict = {}
    orig = incremental.IncrementalRenderer.render

    def timed(self, camera, *a, **k):
        t0 = time.process_time()
        out = orig(self, camera, *a, **k)
        split[camera] = split.get(camera, 0.0) + time.process_time() - t0
        return out

    incremental.IncrementalRenderer.render = timed
    warm = slice(0, 2)
    for r in (full, demo_renderer(cfg, scene, "cpu")):  # compile / warm up
        r.render_episode(pr[warm], qr[warm], gr[warm], {k: v[warm] for k, v in traj.items()}, **kw)
    t_full, t_inc, splits, same = [], [], [], True
    for _ in range(args.repeats):
        t0 = time.process_time()
        a = full.render_episode(pr, qr, gr, traj, **kw)
        t_full.append(time.process_time() - t0)
        split.clear()
        inc = demo_renderer(cfg, scene, "cpu")  # a fresh renderer: nothing cached from a previous demo
        t0 = time.process_time()
        b = inc.render_episode(pr, qr, gr, traj, **kw)
        t_inc.append(time.process_time() - t0)
        splits.append([split.get(c, 0.0) for c in range(len(cfg.cameras))] + [t_inc[-1] - sum(split.values())])
        same &= all(np.array_equal(a[c], b[c]) for c in a)
    mf, mi = statistics.median(t_full), statistics.median(t_inc)
    print(f"  full render      {mf:7.2f} CPU-s per demo  (runs {', '.join(f'{t:.2f}' for t in t_full)})")
    print(f"  incremental      {mi:7.2f} CPU-s per demo  (runs {', '.join(f'{t:.2f}' for t in t_inc)})")
    print(f"  ratio            {mf / mi:7.2f}x fewer CPU-seconds; images identical: {same}")
    names = [c.name for c in cfg.cameras]
    med = np.median(np.array(splits), axis=0)
    print("  incremental split (medians): " + ", ".join(f"{nm} {t:.2f} CPU-s" for nm, t in zip(names, med))
          + f", rest (parts, uint8, episode) {med[-1]:.2f} CPU-s")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
