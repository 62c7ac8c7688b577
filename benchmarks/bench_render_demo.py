"""CPU-seconds per rendered demo: full render of every frame vs the incremental renderer.

Renders demo 0 of a built-in example (the frames ``fte synth`` renders: every camera of its rig at
the dataset rate, the link-mounted ones posed by the IK of the demo) with ``DemoRenderer(..., incremental=False)`` (every frame is
``render(concat(scene + moved parts))``, as before) and with the default incremental path
(fte.scene.render.incremental), in the same process, alternating, and prints the median
``time.process_time()`` (CPU-seconds of all threads) per demo, the ratio, the per-camera split of
the incremental path (medians), and whether the images are identical.

    python benchmarks/bench_render_demo.py [--example push-pick-place] [--repeats 3] [--robot]
                                           [--anchor OTHER/src]

``--robot`` renders the task's arm as ``fte synth`` does (its joints from IK of the demo);
``--anchor`` also times another checkout's incremental renderer (its ``fte`` package copied and
imported as ``fte_anchor``) on the same demo, alternating with this one, and checks the images
are the same.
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
    ap.add_argument("--robot", action="store_true", help="render the task's arm (as fte synth does)")
    ap.add_argument("--anchor", help="src folder of another checkout whose incremental renderer to time too")
    args = ap.parse_args(argv)
    import numba
    from test_render_incremental import _episode

    from fte.scene.render import incremental
    from fte.task.render import demo_renderer

    cfg, scene, (pr, qr, gr, traj), kw = _episode(args.example)
    robot = None
    if args.robot:
        from fte.robot.ik import solve_ik
        from fte.task.robot import task_robot

        robot = task_robot(cfg)
        kw = {**kw, "joints": kw.get("joints", solve_ik(robot, pr, qr).q[0])}
    full = demo_renderer(cfg, scene, "cpu", incremental=False, robot=robot)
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
    anchor = _anchor_renderer(args.anchor) if args.anchor else None
    warm = slice(0, 2)
    wkw = {**kw, "joints": kw["joints"][warm]} if "joints" in kw else kw
    makers = [lambda: full, lambda: demo_renderer(cfg, scene, "cpu", robot=robot)]
    if anchor is not None:
        makers.append(lambda: anchor(cfg, scene, "cpu", robot=robot))
    for make in makers:  # compile / warm up
        make().render_episode(pr[warm], qr[warm], gr[warm], {k: v[warm] for k, v in traj.items()}, **wkw)
    t_full, t_inc, t_anc, splits, same, same_anc = [], [], [], [], True, True
    for _ in range(args.repeats):
        t0 = time.process_time()
        a = full.render_episode(pr, qr, gr, traj, **kw)
        t_full.append(time.process_time() - t0)
        split.clear()
        inc = demo_renderer(cfg, scene, "cpu", robot=robot)  # a fresh renderer: nothing cached from a previous demo
        t0 = time.process_time()
        b = inc.render_episode(pr, qr, gr, traj, **kw)
        t_inc.append(time.process_time() - t0)
        splits.append([split.get(c, 0.0) for c in range(len(cfg.cameras))] + [t_inc[-1] - sum(split.values())])
        same &= all(np.array_equal(a[c], b[c]) for c in a)
        if anchor is not None:
            t0 = time.process_time()
            c_ = anchor(cfg, scene, "cpu", robot=robot).render_episode(pr, qr, gr, traj, **kw)
            t_anc.append(time.process_time() - t0)
            same_anc &= all(np.array_equal(b[c], c_[c]) for c in b)
    mf, mi = statistics.median(t_full), statistics.median(t_inc)
    print(f"  full render      {mf:7.2f} CPU-s per demo  (runs {', '.join(f'{t:.2f}' for t in t_full)})")
    print(f"  incremental      {mi:7.2f} CPU-s per demo  (runs {', '.join(f'{t:.2f}' for t in t_inc)})")
    print(f"  ratio            {mf / mi:7.2f}x fewer CPU-seconds; images identical: {same}")
    if anchor is not None:
        ma = statistics.median(t_anc)
        print(f"  anchor's incremental ({args.anchor}) {ma:.2f} CPU-s per demo (runs "
              f"{', '.join(f'{t:.2f}' for t in t_anc)}): {ma / mi:.2f}x this one's; images identical: {same_anc}")
        same &= same_anc
    names = [c.name for c in cfg.cameras]
    med = np.median(np.array(splits), axis=0)
    print("  incremental split (medians): " + ", ".join(f"{nm} {t:.2f} CPU-s" for nm, t in zip(names, med))
          + f", rest (parts, uint8, episode) {med[-1]:.2f} CPU-s")
    return 0 if same else 1


def _anchor_renderer(src: str):
    """``demo_renderer`` of another checkout: its ``fte`` package copied as ``fte_anchor`` (every
    import inside the package is relative) into a cache folder, and imported."""
    import hashlib
    import importlib
    import shutil
    import tempfile

    pkg = Path(src).resolve() / "fte"
    digest = hashlib.sha256("".join(f"{p}{p.stat().st_mtime_ns}" for p in sorted(pkg.rglob("*.py"))).encode())
    root = Path(tempfile.gettempdir()) / f"fte-anchor-{digest.hexdigest()[:12]}"
    if not (root / "fte_anchor").is_dir():
        shutil.copytree(pkg, root / "fte_anchor.tmp", ignore=shutil.ignore_patterns("__pycache__"), dirs_exist_ok=True)
        (root / "fte_anchor.tmp").rename(root / "fte_anchor")
    sys.path.insert(0, str(root))
    return importlib.import_module("fte_anchor.task.render").demo_renderer


if __name__ == "__main__":
    sys.exit(main())
