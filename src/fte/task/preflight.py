"""Checks a run makes before any work and before any file is written.

``fte synth`` (and :func:`fte.pipeline.run_synth`) validate every argument, the config, the
expert and the scene file's header here first, so a bad input costs no synthesis and leaves no
file behind: the output folder (writable, not a file, not under a file), the expert's workspace
(positions near the robot base frame, see :data:`WORKSPACE_LIMIT_M`), the memory the batch
needs (estimated from the expert's length), and a captured scene that holds Gaussians.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ..config import TaskConfig
from ..demo import Demo
from ..errors import FteError

__all__ = ["WORKSPACE_LIMIT_M", "BYTES_PER_SAMPLE", "check_out_dir", "check_workspace", "estimate_synth_bytes",
           "check_memory", "check_scene_file", "check_robot", "check_synth", "check_packages", "synth_features",
           "check_ray", "estimate_run", "describe_estimate", "check_disk", "MAX_WORKERS"]

#: Largest |coordinate| (m) of an expert position. demos.h5, the zarr and LeRobot store poses as
#: float32 (the teleop schema and what the trainers read), whose spacing at 100 m is 7.6 um: within
#: this range the stored values are the ones the metrics were computed on to under 4 um (far below
#: the DMPs' ~1 mm fit); beyond it float32 would collapse the motion (5e6 m: 0.5 m spacing).
WORKSPACE_LIMIT_M = 100.0

#: Bytes held per synthesized sample (the batch's t, pos, quat, gripper, extras, metrics'
#: resampling and the per-batch work arrays); measured about 190 B on push-pick-place, with margin.
BYTES_PER_SAMPLE = 256


def check_out_dir(path: str | os.PathLike | None, what: str = "output folder") -> Path:
    """The output folder as a Path, or :class:`FteError` when it cannot be one.

    Refuses an empty path, an existing file, a path under a file, and a location where no file
    can be created (read-only, or a pseudo file system); nothing is created by the check (a
    probe file in the nearest existing folder is removed at once).
    """
    if path is None or str(path).strip() == "":
        raise FteError(f"{what}: an empty path; give a folder name (it is created)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise FteError(f"{p}: {what} is an existing file, expected a folder (or a name not yet used)")
    anc = p
    while not anc.exists():
        if anc.parent == anc:
            break
        anc = anc.parent
    if anc.exists() and not anc.is_dir():
        raise FteError(f"{p}: {what} is under {anc}, which is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=anc, prefix=".fte-probe-"):
            pass
    except OSError as e:
        raise FteError(f"{p}: {what} cannot be written ({anc}: {e.strerror or e}); "
                       "choose a writable location") from None
    return p


#: Smallest time step (s) of an expert: 1 MHz, far above any teleoperation rate.
MIN_DT_S = 1e-6


def check_timestamps(demo: Demo, min_dt_s: float = MIN_DT_S) -> None:
    """Refuse an expert whose samples are closer in time than ``min_dt_s`` (a clock in the wrong
    unit: ns or us read as s)."""
    if demo.n < 2:
        return
    dt = float(np.min(np.diff(demo.t)))
    if not dt >= min_dt_s:
        raise FteError(f"{demo.source}: timestamps only {dt:.3g} s apart (samples {demo.n}, {demo.duration:.3g} s in "
                       f"all); expected seconds, at least {min_dt_s:g} s apart (is the clock in ns or us?)")


def check_workspace(demo: Demo, limit_m: float = WORKSPACE_LIMIT_M) -> None:
    """Refuse an expert whose positions lie farther than ``limit_m`` from the base frame's origin."""
    far = float(np.max(np.abs(demo.pos))) if demo.n else 0.0
    if not far <= limit_m:
        raise FteError(
            f"{demo.source}: eef_pos reaches {far:.6g} m from the robot base frame's origin; positions must lie "
            f"within {limit_m:g} m (outputs store float32, which at {far:.3g} m resolves only "
            f"{float(np.spacing(np.float32(min(far, 3e38)))):.3g} m); express the demo in the robot base frame "
            "(subtract the offset)")


def estimate_synth_bytes(num_demos: int, num_samples: int) -> int:
    """Memory (bytes) a batch of ``num_demos`` demos of ``num_samples`` samples holds at once."""
    return int(num_demos) * int(num_samples) * BYTES_PER_SAMPLE


def _available_bytes() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(num_demos: int, num_samples: int, source: str = "num_demos") -> None:
    """Refuse a run whose demos cannot fit in the memory available now (estimated)."""
    need = estimate_synth_bytes(num_demos, num_samples)
    have = _available_bytes()
    if have is not None and need > have:
        most = max(1, have // max(num_samples * BYTES_PER_SAMPLE, 1))
        raise FteError(
            f"{source}: {num_demos} demos of {num_samples} samples need about {need / 2**30:.3g} GiB in memory "
            f"({BYTES_PER_SAMPLE} B a sample), more than the {have / 2**30:.3g} GiB available; ask for at most "
            f"about {most} demos per run")


def check_scene_file(cfg: TaskConfig) -> None:
    """A captured scene (``scene.source`` a file) must exist and hold Gaussians; reads its header only."""
    sc = cfg.scene
    if sc is None or sc.source == "procedural":
        return
    from ..io.splat import splat_count

    path = cfg.resolve(sc.source)
    if not path.is_file():
        raise FteError(f"scene.source: no such file {path}")
    if splat_count(path) == 0:
        raise FteError(f"scene.source: {path} holds no Gaussians; rendering and obstacle avoidance need a scene "
                       "(give a splat with Gaussians, or remove the 'scene' section)")


def check_synth(cfg: TaskConfig, num_demos: int, out_dir: str | os.PathLike | None = None, *,
                expert: Demo | None = None, request=None, bench_methods=(), reporter=None) -> Demo:
    """Every check of a synth run that needs no synthesis; returns the (loaded) expert.

    With ``request`` (a :class:`~fte.pipeline.SynthRequest`) also the optional packages its outputs
    and options need (:func:`check_packages`), Ray's options (:func:`check_ray`) and the disk
    space against the run's estimated size (:func:`check_disk`); with ``reporter`` the estimate is
    printed before a long run.

    Parameters
    ----------
    cfg : TaskConfig
    num_demos : int
        Demos the run asks for (after overrides).
    out_dir : path, optional
        The output folder (checked by :func:`check_out_dir`).
    expert : Demo, optional
        The expert when it is not in a file yet (a built-in example); else loaded from the config.
    """
    if out_dir is not None:
        check_out_dir(out_dir)
    if request is not None or bench_methods:
        check_packages(synth_features(cfg, request, bench_methods))
    if request is not None:
        check_ray(request.workers, request.ray_address)
    check_robot_numbers(cfg)
    if expert is None:
        from .robot import load_expert

        try:
            expert = load_expert(cfg)
        except FteError:
            raise
        except (OSError, KeyError, ValueError, RuntimeError, TypeError) as e:  # h5py on a damaged file
            raise FteError(f"{cfg.expert_path}: cannot be read ({type(e).__name__}: {e}); the file is damaged or not "
                           "a demo file fte reads") from None
    check_workspace(expert)
    check_timestamps(expert)
    check_cameras(cfg)
    check_memory(num_demos, expert.n, source=f"num_demos ({cfg.name})")
    check_scene_file(cfg)
    check_robot(cfg, expert)
    if request is not None:
        e = estimate_run(cfg, num_demos, expert, request)
        if out_dir is not None:
            check_disk(out_dir, e, bool(request.shard_size or request.workers or request.ray_address or request.resume))
        if reporter is not None and e["seconds"] > LONG_RUN_S:
            reporter.info(describe_estimate(e))
    return expert


#: demos.h5 ``obs/`` names of the state (a camera key may not take one).
STATE_KEYS = ("eef_pos", "eef_quat", "gripper", "t", "arm_q", "marks")


def check_cameras(cfg: TaskConfig) -> None:
    """Every camera's dataset key is a plain name of its own: not ``.``/``..`` or hidden, not a
    state key of demos.h5, not another camera's key (or its default ``images_<i>``)."""
    keys = cfg.camera_keys
    for i, k in enumerate(keys):
        if k.startswith(".") or k in ("", ".."):
            raise FteError(f"cameras[{i}].key {k!r}: expected a plain name (letters, digits, _ and -, not "
                           "starting with '.')")
        if k in STATE_KEYS:
            raise FteError(f"cameras[{i}].key {k!r}: is a state key of demos.h5 (obs/{k}); choose another name")
        if k in keys[:i]:
            j = keys.index(k)
            raise FteError(f"cameras[{i}].key {k!r}: is also the key of cameras[{j}] (default keys are images_<i>); "
                           "give each camera its own key")


def check_robot_numbers(cfg: TaskConfig) -> None:
    """The robot's per-joint numbers are finite (before the robot's conventions read the expert)."""
    ro = cfg.robot
    if ro is None:
        return
    for name in ("gripper_map", "rest_q", "velocity_limits", "acceleration_limits"):
        v = getattr(ro, name, None)
        if v is not None and not np.all(np.isfinite(np.asarray(v, dtype=np.float64))):
            raise FteError(f"robot.{name}: {list(v)} holds a value that is not a finite number")


def check_robot(cfg: TaskConfig, expert: Demo) -> None:
    """With a ``robot``: the URDF, its meshes, frames and joints load, and the arm can follow the
    expert's own path from its start configuration (else the base pose is wrong), and an expert
    ``arm_q`` has the arm's width. Raises :class:`FteError` naming the file and the item."""
    if cfg.robot is None:
        return
    from ..joint_space import check_expert, start_configuration
    from .robot import task_robot

    check_robot_numbers(cfg)
    robot = task_robot(cfg)
    # The model reads an inverted (or infinite) pair as "no limit"; an inverted pair is a mistake.
    lo = np.asarray(robot.model.lowerPositionLimit, dtype=np.float64)[robot.arm_qidx]
    hi = np.asarray(robot.model.upperPositionLimit, dtype=np.float64)[robot.arm_qidx]
    bad = np.flatnonzero(np.isfinite(lo) & np.isfinite(hi) & (lo > hi))
    if bad.size:
        j = int(bad[0])
        raise FteError(f"{robot.urdf}: joint {robot.arm_joints[j]!r} has its limits inverted (lower "
                       f"{lo[j]:.6g} > upper {hi[j]:.6g}); fix the URDF's <limit>")
    q0, _ = start_configuration(robot, expert)
    check_expert(robot, expert, q0)


# optional packages ------------------------------------------------------------------------------
#: (module, the extra that installs it) of each optional capability.
_NEEDS = {
    "dp-zarr": (("zarr", "datasets"), ("numcodecs", "datasets")),
    "lerobot": (("pyarrow", "datasets"), ("av", "datasets")),
    "jpegxl": (("imagecodecs", "datasets"),),
    "gsplat": (("torch", "gpu"), ("gsplat", "gpu")),
    "ray": (("ray", "ray"),),
    "planner": (("ompl", "planner"),),
    "sim": (("mujoco", "sim"),),  # the physics twin's extra
}


def _installed(module: str) -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def missing_packages(needs: dict[str, tuple]) -> list[tuple[str, str, str]]:
    """``(what, module, extra)`` of every module the requested features need and that is missing."""
    out = []
    for what, mods in needs.items():
        out += [(what, m, extra) for m, extra in mods if not _installed(m)]
    return out


def check_packages(features: dict[str, str]) -> None:
    """Refuse a run whose requested outputs or options need packages that are not installed.

    Parameters
    ----------
    features : dict
        ``{capability: what asked for it}``, capabilities as in :data:`_NEEDS` (``"dp-zarr"``,
        ``"lerobot"``, ``"jpegxl"``, ``"gsplat"``, ``"ray"``, ``"planner"``, ``"sim"``).

    Raises
    ------
    FteError
        One line: what needs which modules, and the one ``pip install`` line that brings them all.
    """
    miss = missing_packages({k: _NEEDS[k] for k in features})
    if features.get("gsplat") and not miss:
        import torch

        if not torch.cuda.is_available():
            raise FteError(f"{features['gsplat']}: the gsplat renderer needs a CUDA GPU, and torch sees none; use "
                           "--renderer cpu (or auto)")
    if not miss:
        return
    extras = sorted({e for _, _, e in miss})
    parts = {}
    for what, m, _ in miss:
        parts.setdefault(features[what], []).append(m)
    said = "; ".join(f"{w} needs {', '.join(ms)}" for w, ms in parts.items())
    raise FteError(f"{said}, not installed: pip install 'follow-the-expert[{','.join(extras)}]'")


def synth_features(cfg: TaskConfig, request, bench_methods=()) -> dict[str, str]:
    """The optional capabilities a synth run of ``cfg`` with ``request`` uses (a bench run, given
    ``bench_methods``, writes demos.h5 files only: just the planner's)."""
    feats: dict[str, str] = {}
    if bench_methods:
        return {"planner": "fte bench's planner"} if {"planner", "mplib"} & set(bench_methods) else {}
    fmts = list(cfg.output.formats) + list(getattr(request, "formats", ()) or ())
    for f in fmts:
        if f in ("dp-zarr", "lerobot"):
            src = "--format " + f if f in (getattr(request, "formats", ()) or ()) else f"output.formats [{f}]"
            feats[f] = src
    if "dp-zarr" in fmts and cfg.output.image_codec == "jpegxl":
        feats["jpegxl"] = "output.image_codec jpegxl"
    render = cfg.render.enabled if getattr(request, "render", None) is None else request.render
    renderer = getattr(request, "renderer", None) or cfg.render.renderer
    if render and renderer == "gsplat":
        feats["gsplat"] = "--renderer gsplat" if getattr(request, "renderer", None) else "render.renderer gsplat"
    if getattr(request, "workers", None) or getattr(request, "ray_address", None):
        feats["ray"] = "--workers" if getattr(request, "workers", None) else "--ray-address"
    if getattr(request, "method", None) in ("planner", "mplib"):
        feats["planner"] = f"the {request.method} baseline (--method {request.method})"
    if cfg.task_check.enabled and cfg.task_check.twin == "on":  # auto runs without it and says so
        feats["sim"] = "task_check.twin: on (the physics twin)"
    return feats


# Ray ------------------------------------------------------------------------------------------
#: Most local Ray workers a run asks for (a local instance with more CPUs than this is a mistake).
MAX_WORKERS = 4096


def check_ray(workers: int | None, address: str | None, timeout_s: float = 3.0) -> None:
    """``--workers`` in range; ``--ray-address`` an address Ray accepts and that answers.

    ``auto`` and ``local`` are Ray's own; ``HOST:PORT`` and ``ray://HOST:PORT`` must accept a TCP
    connection within ``timeout_s`` (an unreachable cluster would otherwise hang the run).
    """
    if workers is not None and not 1 <= int(workers) <= MAX_WORKERS:
        raise FteError(f"--workers {workers}: expected 1 .. {MAX_WORKERS} (CPUs of the local Ray instance)")
    if address is None:
        return
    import re
    import socket

    a = str(address).strip()
    if a in ("auto", "local"):
        return
    m = re.fullmatch(r"(?:ray://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9._-]+):(\d{1,5})", a)
    if m is None or not 0 < int(m.group(2)) < 65536:
        raise FteError(f"--ray-address {address!r}: not a Ray address (expected HOST:PORT, ray://HOST:PORT or auto)")
    host, port = m.group(1).strip("[]"), int(m.group(2))
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise FteError(f"--ray-address {address}: no Ray cluster answers there within {timeout_s:g} s "
                       f"({e.strerror or e}); start it or check the address") from None


# size and time ----------------------------------------------------------------------------------
#: Bytes per stored image pixel, per output that holds images, measured on push-pick-place (two
#: 320x240 cameras, 142 frames a demo): 34.8 MB per demo for dataset.zarr (Blosc) + lerobot/ (H.264),
#: 1.6 B a pixel together; Blosc's share is most of it. JPEG XL and raw HDF5 images are bounds.
IMAGE_BYTES_PER_PIXEL = {"dp-zarr": 1.4, "dp-zarr-jpegxl": 0.4, "lerobot": 0.2, "demos.h5": 3.0}
#: A greyscale camera's bytes against a colour camera's, measured on push-pick-place (4 demos, seed 0):
#: adding the greyscale body fisheye to the two colour cameras took 30.8 to 34.5 MB per demo (+0.24).
GRAY_BYTES_SHARE = 0.25
#: Bytes per written sample per output (poses, actions, joints, float32/64, with metadata).
LOWDIM_BYTES_PER_SAMPLE = 400
#: CPU-seconds of rendering per rendered megapixel, measured: 2.44 s per push-pick-place demo of
#: 142 frames x 2 cameras x 0.0768 MP on a shared 2-core machine (README, "Large runs").
RENDER_S_PER_MEGAPIXEL = 0.112
#: Seconds per demo without images (synthesis, robot stage, writing), measured order of magnitude.
PLAIN_S_PER_DEMO = 0.05
#: Runs estimated to take longer than this print the estimate before they start.
LONG_RUN_S = 30.0


def estimate_run(cfg: TaskConfig, num_demos: int, expert: Demo, request=None) -> dict:
    """What a synth run will write and about how long it takes, from documented rates.

    Returns
    -------
    dict with ``demos``, ``samples`` (written, all demos), ``images`` (all cameras), ``bytes``
    and ``seconds``.
    """
    fmts = set(cfg.output.formats) | set(getattr(request, "formats", ()) or ())
    render = cfg.render.enabled if getattr(request, "render", None) is None else request.render
    render = bool(render) and cfg.scene is not None and bool(cfg.cameras)
    resample = render or bool(fmts)
    from ..motion.retime import retime_hesitations

    duration = retime_hesitations(expert, cfg.retime).duration  # what the demos last (before time scaling)
    per_demo = int(np.ceil(duration * cfg.render.rate_hz)) + 1 if resample else expert.n
    samples = int(num_demos) * per_demo
    images = samples * len(cfg.cameras) if render else 0
    px = float(np.mean([c.width * c.height for c in cfg.cameras])) if render else 0.0
    # a greyscale camera's three equal channels compress to about a quarter of a colour camera's
    # bytes (GRAY_BYTES_SHARE)
    store_px = float(np.mean([c.width * c.height * (GRAY_BYTES_SHARE if c.color == "gray" else 1.0)
                              for c in cfg.cameras])) if render else 0.0
    holders = []
    if render:
        if "dp-zarr" in fmts:
            holders.append("dp-zarr-jpegxl" if cfg.output.image_codec == "jpegxl" else "dp-zarr")
        if "lerobot" in fmts:
            holders.append("lerobot")
        if cfg.output.h5_images or not fmts:
            holders.append("demos.h5")
    nbytes = images * store_px * sum(IMAGE_BYTES_PER_PIXEL[h] for h in holders)
    nbytes += samples * LOWDIM_BYTES_PER_SAMPLE * (1 + len(fmts))
    seconds = images * px / 1e6 * RENDER_S_PER_MEGAPIXEL + num_demos * PLAIN_S_PER_DEMO
    return {"demos": int(num_demos), "samples": samples, "images": int(images), "bytes": int(nbytes),
            "seconds": float(seconds)}


def describe_estimate(e: dict) -> str:
    t = e["seconds"]
    tt = f"{t:.0f} s" if t < 120 else f"{t / 60:.0f} min" if t < 7200 else f"{t / 3600:.1f} h"
    return (f"this run: {e['demos']} demos, {e['samples']} samples, {e['images']} images, about "
            f"{e['bytes'] / 1e9:.3g} GB on disk, about {tt} on 2 cores")


def check_disk(out_dir, e: dict, sharded: bool = False) -> None:
    """Refuse a run whose estimated size (twice it when sharded: shards and merged outputs) does
    not fit the free space of the output folder's file system."""
    import shutil

    anc = Path(out_dir)
    while not anc.exists() and anc.parent != anc:
        anc = anc.parent
    try:
        free = shutil.disk_usage(anc).free
    except OSError:
        return
    need = e["bytes"] * (2 if sharded else 1)
    if need > free:
        raise FteError(f"{out_dir}: the run needs about {need / 1e9:.3g} GB on disk ({e['demos']} demos, "
                       f"{e['images']} images{', shards and merged outputs' if sharded else ''}), "
                       f"{free / 1e9:.3g} GB are free; free space, choose another --out or ask for fewer demos")
