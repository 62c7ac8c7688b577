"""The physics twin (issue "Every synthesized demo does its task", part 5): a MuJoCo model of a task.

A :class:`TwinScene` (plain data: the task's rigid bodies, static obstacle boxes, a two-finger
gripper) becomes a MuJoCo model (:mod:`fte.sim.mjcf`); :class:`Twin` steps it with a gripper path,
:func:`replay_batch` replays synthesized demos and records where the objects really end up;
:func:`replay_steps` drives it one command per sample, as the closed-loop environment does.
MuJoCo is optional (``pip install 'follow-the-expert[sim]'``): importing this package works
without it, building a :class:`Twin` raises :class:`fte.errors.FteError` with the install line.
"""

from .model import PROCEDURAL_GRIPPER, SHAPES, SPOT_GRIPPER, TwinBody, TwinGripper, TwinPen, TwinScene
from .twin import Twin, TwinReplay, mujoco_available, replay, replay_batch, replay_steps

__all__ = ["SHAPES", "TwinBody", "TwinPen", "TwinGripper", "TwinScene", "PROCEDURAL_GRIPPER", "SPOT_GRIPPER",
           "Twin", "TwinReplay", "replay", "replay_batch", "replay_steps", "mujoco_available"]
