"""The robot: URDF kinematics (pinocchio), IK along demos, feasibility, arm collisions, the arm's
surface as Gaussians (for rendering) and as points (an ICP target).

Typical use (all arrays batched over N demos of T samples, task frame)::

    robot = load_robot(spot_arm_options())                      # or RobotOptions(...), base_dir
    ik = solve_ik(robot, batch.pos, batch.quat_xyzw, q0_from_demo(robot, expert), batch.gripper)
    feas = check_feasibility(robot, ik, batch.t)                  # per-demo reasons
    cp = collision_points(robot)                                  # once
    arm = arm_collisions(robot, cp, ik.q, batch.gripper, avoid, batch.bounds)
    g = posed_robot_gaussians(robot, ik.q[i, k], batch.gripper[i, k])   # one frame
"""

from .align_target import robot_surface_points
from .body import RobotBody
from .collision import (
                        ArmCollisions,
                        CollisionPoints,
                        arm_collisions,
                        arm_collisions_from_density,
                        collision_points,
                        posed_collision_points,
)
from .control import Reached, action_target, execute_actions, reach
from .conventions import robot_conventions, stored_ee_states
from .feasibility import REASONS, Feasibility, check_feasibility, joint_speeds
from .hand import hand_body, hand_joints
from .ik import IKResult, arm_q_of_demo, ik_first_pose, q0_from_demo, solve_ik
from .kinematics import link_poses, tool_jacobians, tool_poses
from .meshes import LinkMesh, load_meshes
from .model import (
                        PRESETS,
                        PoseOptions,
                        Robot,
                        RobotOptions,
                        load_robot,
                        panda_options,
                        panda_urdf,
                        robot_preset,
                        spot_arm_options,
                        spot_arm_urdf,
)
from .surface import RobotSurface, posed_robot_gaussians, robot_surface

__all__ = [
    "ArmCollisions", "CollisionPoints", "Feasibility", "IKResult", "LinkMesh", "PRESETS", "PoseOptions", "REASONS",
    "Robot", "RobotBody", "RobotOptions", "RobotSurface", "arm_collisions", "arm_collisions_from_density", "arm_q_of_demo",
    "check_feasibility", "collision_points", "hand_body", "hand_joints", "ik_first_pose", "joint_speeds", "link_poses", "load_meshes",
    "load_robot", "panda_options", "panda_urdf", "posed_collision_points", "posed_robot_gaussians",
    "q0_from_demo", "robot_preset", "robot_surface", "robot_surface_points", "solve_ik", "spot_arm_options", "spot_arm_urdf",
    "tool_jacobians", "tool_poses", "robot_conventions", "stored_ee_states", "Reached", "action_target",
    "execute_actions", "reach",
]
