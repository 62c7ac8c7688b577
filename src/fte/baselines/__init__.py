"""Baselines FTE is compared against, with FTE's output schema (:class:`fte.motion.skill.SynthBatch`).

- :mod:`~fte.baselines.planner`: RoboSplat-style keyframe stitching with OMPL RRT-Connect.
- :mod:`~fte.baselines.mplib`: the paper's MPLib baseline: keyframes solved to joints, joint-space
  RRT-Connect with the robot's collision meshes (pinocchio + coal), TOPP-RA.
- :mod:`~fte.baselines.trajopt`: 1001 DEMOS-style demo-anchored trajectory optimisation.
"""

from .mplib import MplibOptions, synthesize_mplib
from .planner import PlannerOptions, synthesize_planner
from .trajopt import TrajOptOptions, synthesize_trajopt

__all__ = ["MplibOptions", "synthesize_mplib", "PlannerOptions", "synthesize_planner", "TrajOptOptions", "synthesize_trajopt"]

# For a task config (same perturbations and goals as FTE): fte.methods.synthesize_method("planner", ...).
