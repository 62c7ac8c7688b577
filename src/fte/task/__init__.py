"""The task layer: everything that reads a :class:`~fte.config.TaskConfig`.

It turns the config into what the layers below take: the typed :class:`~fte.plan.TaskPlan`
(:func:`plan_task`), the task scene and its density layers (:func:`build_task_scene`), the
procedural scenes of the built-in examples, the render plan and the output writing. Nothing
below this package imports the config.
"""

from .plan import perturb_spec, plan_task
from .scene import build_task_scene

__all__ = ["plan_task", "perturb_spec", "build_task_scene"]
