"""``push-pick-place``: push a box out of clutter, grasp it, and place it in a bowl.

The box starts wedged between clutter; the operator pushes it 10 cm towards the robot, regrasps
it from above, lifts it, carries it over to the bowl and releases it. Marks at the contacts, the
push's end, the grasp, the end of the lift and the release give six segments. The box (and with
it the approach, the push, the regrasp and the lift) and the bowl (the carry) are moved.
"""

from __future__ import annotations

from scipy.spatial.transform import Rotation

from ._cameras import cameras
from ._human import DOWN_XYZW, Waypoint, human_demo

NAME = "push-pick-place"
DESCRIPTION = "Push a box out of clutter, grasp it, and place it in a bowl"

BOX = (0.62, 0.06, 0.025)  # centre of a 5 cm cube, m
PUSH = 0.10
BOWL = (0.36, -0.26, 0.03)
CLUTTER = {
    "clutter_a": ((0.78, 0.06, 0.04), "box", (0.06, 0.10, 0.08), (0.8, 0.3, 0.3)),
    "clutter_b": ((0.62, 0.15, 0.035), "cylinder", (0.06, 0.06, 0.07), (0.3, 0.7, 0.4)),
    "clutter_c": ((0.63, -0.03, 0.03), "box", (0.05, 0.05, 0.06), (0.6, 0.4, 0.8)),
}


def expert(seed: int = 0):
    """The expert demo (30 Hz, about 16 s)."""
    down = Rotation.from_quat(DOWN_XYZW)
    bx, by, _ = BOX
    zc = 0.03  # fingertips at box mid-height for the push, and for the grasp
    px = bx - PUSH
    wps = [
        # The operator pushes with the jaw closed (a compact pusher: the open jaw would hit the clutter).
        Waypoint((0.35, 0.0, 0.30), down, gripper=1.0),
        Waypoint((bx + 0.045, by, 0.12), down, move_s=2.2, gripper=1.0),
        Waypoint((bx + 0.045, by, zc), down, move_s=0.9, pause_s=0.2, gripper=1.0, mark=True),
        Waypoint((px + 0.045, by, zc), down, move_s=1.6, gripper=1.0, mark=True, contact=True),
        Waypoint((px + 0.045, by, 0.12), down, move_s=0.7, pause_s=0.4, gripper=0.0),
        Waypoint((px, by, 0.12), down, move_s=0.8),
        Waypoint((px, by, zc), down, move_s=0.9, pause_s=0.6, gripper=1.0, mark=True),
        Waypoint((px, by, 0.16), down, move_s=1.0, gripper=1.0, mark=True),
        Waypoint((BOWL[0], BOWL[1], 0.16), Rotation.from_euler("z", -20, degrees=True) * down, move_s=1.8, gripper=1.0),
        Waypoint((BOWL[0], BOWL[1], 0.085), Rotation.from_euler("z", -20, degrees=True) * down, move_s=0.8,
                 pause_s=0.5, gripper=0.0, mark=True),
        Waypoint((0.35, 0.0, 0.30), down, move_s=1.8),
    ]
    return human_demo(wps, seed=seed, source=f"example:{NAME}")


def config() -> dict:
    """The task config (YAML mapping), expert file ``expert.h5`` beside it."""
    objects = {
        "table": {"pose": {"pos": [0.55, 0.0, -0.02]}, "shape": "box", "size_m": [0.8, 1.0, 0.04],
                  "color": [0.55, 0.42, 0.3], "role": "fixture"},
        "box": {"pose": {"pos": list(BOX)}, "shape": "box", "size_m": [0.05, 0.05, 0.05],
                "color": [0.9, 0.5, 0.1], "role": "manipulated"},
        "bowl": {"pose": {"pos": list(BOWL)}, "shape": "cylinder", "size_m": [0.14, 0.14, 0.06],
                 "color": [0.85, 0.85, 0.9], "role": "target"},
    }
    # The real houseplant capture, a fragile obstacle beside the carry to the bowl: the expert
    # passes it, but a good share of naively retargeted carries would sweep through its leaves.
    objects["plant"] = {"pose": {"pos": [0.55, -0.19, 0.0]}, "size_m": [0.0, 0.0, 0.3], "role": "obstacle"}
    for name, (pos, shape, size, color) in CLUTTER.items():
        # The clutter the box is wedged in moves with it, so a perturbed scene stays consistent.
        objects[name] = {"pose": {"pos": list(pos)}, "shape": shape, "size_m": list(size), "color": list(color),
                         "role": "obstacle", "moves_with": "box"}
    return {
        "name": NAME,
        "description": DESCRIPTION,
        "expert": "expert.h5",
        # The operator hovers above the box before the descent and at it before closing: played
        # faster (the path kept), so a policy trained on the data is not left guessing when the
        # hold ends (fte.motion.retime; benchmarks/bench_policy.py measures it).
        "retime": {"enabled": True},
        "segments": [
            # Reaching into the clutter and pushing are contact segments: no coupling there.
            {"label": "approach", "object": "box", "avoid": {"enabled": False}},
            {"label": "push", "object": "box", "avoid": {"enabled": False}},
            {"label": "regrasp", "object": "box"},
            {"label": "lift", "object": "box"},
            {"label": "carry to bowl", "object": "bowl"},
            {"label": "retreat"},
        ],
        "objects": objects,
        # The task done: the box pushed out of the clutter, lifted, and in the bowl at the end.
        "success": [
            {"kind": "moved", "object": "box", "min_m": 0.06, "segment": "push"},
            {"kind": "lifted", "object": "box", "height_m": 0.08, "when": "any", "segment": "lift"},
            {"kind": "inside", "object": "box", "target": "bowl"},
        ],
        "perturb": {
            "objects": {
                "box": {"trans_sigma_m": [0.025, 0.025, 0.0], "trans_bound_m": [0.05, 0.05, 0.0],
                        "rot_sigma_deg": [0.0, 0.0, 10.0], "rot_bound_deg": [0.0, 0.0, 20.0]},
                "bowl": {"trans_sigma_m": [0.04, 0.04, 0.0], "trans_bound_m": [0.08, 0.08, 0.0]},
            },
            "time_scale": {"sigma": 0.08, "bound": 0.15},
        },
        "scene": {"source": "procedural"},
        "cameras": cameras((1.1, -0.3, 0.55), (0.5, -0.06, 0.05)),
        "render": {"enabled": True},
        # The Spot's image order in the Diffusion Policy zarr (and demos.h5): BGR, as its recorder stores
        # OpenCV frames and the authors' rollout feeds them; LeRobot stays RGB.
        "output": {"formats": ['dp-zarr', 'lerobot'], "channel_order": "bgr"},
        "synth": {"num_demos": 256, "seed": 0},
        # The packaged Spot Arm, its base where every sample of the task is in reach (README "Robot").
        # Open = a 8 cm gap at the jaw tips (the rendered gripper's opening), not the 90 deg joint limit.
        "robot": {"preset": "spot_arm", "base": {"pos": [-0.25, 0.0, 0.05]}, "gripper_map": [-0.8, 0.0],
                  "reject_arm_collisions": True},
    }
