"""Speed of the closed-loop environments (fte.env): seconds per control step, with and without
rendering, and where they go.

For each example, ``--episodes`` expert-replay episodes (held-out instances 0..) are run in one
environment without rendering and in one rendering the cameras and the Spot Arm: the examples'
three-camera rig (``--rig examples``: the scene camera at 240x320 with the incremental renderer's
static checkpoints, the hand camera rendered at its 480x640 sensor size and shrunk to 240x320,
the body's fisheye likewise, static), or ``--rig two-240x320``, the issue's configuration (the
scene camera and the hand camera, both rendered at 240x320); printed per
configuration: wall and CPU seconds per step (everything but the policy: action decoding, IK,
the physics twin, rendering, observation, success), its parts, and the real-time factor against
the control period (0.1 s at 10 Hz). The first episode of each environment is a warm-up (numba
kernels, caches) and is not counted.

With ``--noise``: the noisy expert replay's success rate on ``--noise-episodes`` held-out
instances of each example per noise level (Gaussian noise per step on the actions' positions,
``fte.env.policies.NoisyReplay``), without rendering.

Run: ``python benchmarks/bench_env.py [--examples push-pick-place sweep write-a] [--episodes 3]
[--noise 0 0.003 0.006 0.012 --noise-episodes 30]``
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import defaultdict

import numpy as np

sys.path.insert(0, __file__.rsplit("/", 1)[0])
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from fte.env import make_env  # noqa: E402
from fte.env.evaluate import evaluate_policy, wilson_interval  # noqa: E402
from fte.env.policies import ExpertReplay, NoisyReplay, rollout  # noqa: E402


def _timed(obj, name: str, acc: dict, key: str):
    fn = getattr(obj, name)

    def wrap(*a, **k):
        t0, c0 = time.perf_counter(), time.process_time()
        try:
            return fn(*a, **k)
        finally:
            acc[key][0] += time.perf_counter() - t0
            acc[key][1] += time.process_time() - c0

    setattr(obj, name, wrap)


def two_camera_task(name: str):
    """The example ``name`` with only the scene and hand cameras, both rendered at 320x240 (the
    hand camera's intrinsics halved, no sensor-size render)."""
    from fte.config import config_from_dict
    from fte.env.instances import load_task

    cfg = load_task(name)
    raw = cfg.model_dump(mode="json", exclude={"base_dir"}, exclude_unset=True)
    cams = []
    for c in raw["cameras"]:
        if c["name"] == "front":
            cams.append(c)
        elif c["name"] == "hand":
            c.pop("sensor", None)
            c["intrinsics"] = [v / 2 for v in c["intrinsics"]]
            cams.append(c)
    raw["cameras"] = cams
    return config_from_dict(raw, base_dir=cfg.base_dir)


def measure(name: str, render: bool, episodes: int, rig: str = "examples") -> dict:
    t0 = time.perf_counter()
    env = make_env(two_camera_task(name) if rig == "two-240x320" else name, render=render)
    build = time.perf_counter() - t0
    pol = ExpertReplay(env)
    env.instances.prefetch(env.instance_seed, range(episodes + 1))
    rollout(env, pol, seed=episodes)  # warm-up, not counted
    acc = defaultdict(lambda: [0.0, 0.0])
    _timed(env, "_apply_ik", acc, "ik")
    if env.twin is not None:
        _timed(env.twin, "step", acc, "physics")
    if env.renderer is not None:
        _timed(env.renderer, "render_frame", acc, "render")
    _timed(env, "_outcome", acc, "success")
    steps, wall, cpu, succ = 0, 0.0, 0.0, 0
    for k in range(episodes):
        w0, c0 = time.perf_counter(), time.process_time()
        r = rollout(env, pol, seed=k)
        wall += r["env_s"]
        cpu += time.process_time() - c0
        steps += r["steps"]
        succ += bool(r["info"]["success"])
    out = {"example": name, "render": render, "steps": steps, "s_per_step": wall / steps,
           "cpu_s_per_step": cpu / steps, "build_s": build, "successes": succ, "episodes": episodes,
           "parts": {k: (v[0] / steps, v[1] / steps) for k, v in acc.items()}}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--examples", nargs="+", default=["push-pick-place", "sweep", "write-a"])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--no-render-only", action="store_true", help="skip the rendered configuration")
    ap.add_argument("--noise", type=float, nargs="+", help="noise levels (m per step) of the noisy replay")
    ap.add_argument("--noise-episodes", type=int, default=30)
    ap.add_argument("--no-speed", action="store_true", help="only the noisy replay")
    ap.add_argument("--rig", choices=["examples", "two-240x320"], default="examples",
                    help="the cameras rendered (see the module docstring)")
    a = ap.parse_args(argv)
    if a.noise:
        for name in a.examples:
            env = make_env(name, render=False)
            cells = []
            for nz in a.noise:
                ev = evaluate_policy(env, NoisyReplay(env, noise_m=nz, seed=1), a.noise_episodes, 0)
                s = ev["summary"]
                lo, hi = wilson_interval(s["successes"], s["episodes"])
                extra = f", writing error {s['writing_error']['mean']:.3f}" if "writing_error" in s else ""
                cells.append(f"{nz * 1e3:g} mm: {s['successes']}/{s['episodes']} ({lo:.0%}-{hi:.0%}{extra})")
            print(f"{name:16s} noisy replay: " + "; ".join(cells), flush=True)
    if a.no_speed:
        return 0
    rows = []
    for name in a.examples:
        for render in ([False] if a.no_render_only else [False, True]):
            r = measure(name, render, a.episodes, a.rig)
            rows.append(r)
            parts = ", ".join(f"{k} {v[0] * 1e3:.1f} ms" for k, v in sorted(r["parts"].items()))
            cams = f" ({a.rig} rig)" if render else ""
            print(f"{name:16s} render={'yes' if render else 'no ':3s}{cams} {r['steps']:4d} steps: "
                  f"{r['s_per_step'] * 1e3:6.1f} ms/step wall, {r['cpu_s_per_step'] * 1e3:6.1f} CPU-ms/step "
                  f"({0.1 / r['s_per_step']:.1f}x real time at 10 Hz); {parts}; "
                  f"expert replay {r['successes']}/{r['episodes']}; env built in {r['build_s']:.1f} s", flush=True)
    print(f"load average {os.getloadavg()[0]:.1f} ({os.cpu_count()} CPUs)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
