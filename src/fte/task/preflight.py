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
           "check_memory", "check_scene_file", "check_robot", "check_synth"]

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
                expert: Demo | None = None) -> Demo:
    """Every check of a synth run that needs no synthesis; returns the (loaded) expert.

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
    if expert is None:
        from ..io.loaders import load_demo

        expert = load_demo(cfg.expert_path, demo_key=cfg.demo_key)
    check_workspace(expert)
    check_memory(num_demos, expert.n, source=f"num_demos ({cfg.name})")
    check_scene_file(cfg)
    check_robot(cfg, expert)
    return expert


def check_robot(cfg: TaskConfig, expert: Demo) -> None:
    """With a ``robot``: the URDF, its meshes, frames and joints load, and the arm can follow the
    expert's own path from its start configuration (else the base pose is wrong), and an expert
    ``arm_q`` has the arm's width. Raises :class:`FteError` naming the file and the item."""
    if cfg.robot is None:
        return
    from ..joint_space import check_expert, start_configuration
    from .robot import task_robot

    robot = task_robot(cfg)
    q0, _ = start_configuration(robot, expert)
    check_expert(robot, expert, q0)
