"""fte: Follow-The-Expert synthetic demonstrations from one expert demo and a 3DGS scene.

The pipeline in five calls::

    import fte
    demo = fte.load_demo("expert.h5")              # teleop HDF5, robomimic, NPZ or CSV
    segments = fte.segment(demo)                     # operator marks, else gripper events
    model = fte.fit(demo, segments)                  # one pose DMP per segment
    batch = model.rollout(model.expert_goals())      # reproduces the expert
    fte.metrics.dtw_position(demo.pos, batch.pos[0])

and, from a task config, ``fte.run_synth("task.yaml", "out/")`` writes demos.h5, metrics.json
and plots (what ``fte synth`` does).

Names are imported on first use, so ``import fte`` (and ``fte --help``) loads neither numba nor
scipy nor h5py. The layers, bottom to top, are described in docs/DESIGN.md.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

# public name -> module that defines it
_EXPORTS = {
    "Demo": "fte.demo", "Segment": "fte.demo", "make_demo": "fte.demo",
    "FteError": "fte.errors",
    "load_demo": "fte.io.loaders",
    "DMP": "fte.motion.dmp", "fit_dmp": "fte.motion.dmp", "forcing_transform": "fte.motion.dmp",
    "rollout": "fte.motion.dmp",
    "sample_perturbations": "fte.motion.perturb", "goals_from_perturbations": "fte.motion.perturb",
    "segment": "fte.motion.segment", "SegmentOptions": "fte.motion.segment",
    "DMPOptions": "fte.motion.skill", "Goals": "fte.motion.skill", "SkillModel": "fte.motion.skill",
    "SynthBatch": "fte.motion.skill", "fit": "fte.motion.skill",
    "AvoidOptions": "fte.motion.avoid",
    "TaskPlan": "fte.plan",
    "SynthResult": "fte.methods", "synthesize": "fte.methods", "synthesize_method": "fte.methods",
    "TaskConfig": "fte.config", "load_config": "fte.config",
    "plan_task": "fte.task", "build_task_scene": "fte.task",
    "run_synth": "fte.pipeline", "run_eval": "fte.pipeline",
}
# subpackages reachable as attributes after ``import fte`` (fte.scene.render, fte.task, ...)
_SUBMODULES = {"baselines", "bench", "cli", "config", "demo", "errors", "evaluate", "examples", "io", "methods",
               "metrics", "motion", "options", "pipeline", "plan", "plots", "progress", "rotations", "scene",
               "task", "gaussians", "sh", "report", "jitcache", "joint_space", "robot", "runs", "extras", "sim",
               "outcomes", "env"}

__all__ = sorted(_EXPORTS) + ["metrics", "__version__"]


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(_EXPORTS[name]), name)
    elif name in _SUBMODULES:
        value = importlib.import_module(f"fte.{name}")
    else:
        raise AttributeError(f"module 'fte' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS) | _SUBMODULES)
