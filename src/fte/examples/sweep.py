"""``sweep``: grasp a sponge and wipe a spill next to a cup, then put the sponge back.

Marks at the grasp, at touching down on the spill, at the end of the wipe and at the release
give five segments: reach the sponge, carry it onto the spill, wipe (three zig-zags), bring it
back, and retreat. The sponge and the spill are moved independently; the wipe moves with the
spill, the reach and the put-back with the sponge.
"""

from __future__ import annotations

from scipy.spatial.transform import Rotation

from ._cameras import cameras
from ._human import DOWN_XYZW, Waypoint, human_demo

NAME = "sweep"
DESCRIPTION = "Grasp a sponge and wipe a spill next to a cup"

SPONGE = (0.45, 0.22, 0.015)  # centre, m
SPILL = (0.60, -0.08, 0.0)
CUP = (0.70, 0.04, 0.05)


def expert(seed: int = 0):
    """The expert demo (30 Hz, about 17 s)."""
    down = Rotation.from_quat(DOWN_XYZW)

    def yaw(deg):
        return Rotation.from_euler("z", deg, degrees=True) * down

    sx, sy, _ = SPONGE
    px, py, _ = SPILL
    # The jaw closes on the sponge's sides 12 mm deep (its tips 18 mm above the table, the sponge
    # 3 cm thick); held so, the sponge's bottom touches the table when the tool is at the grasp
    # height again: the wipe runs there. (A physics replay showed the earlier 2 mm grip at the
    # sponge's top edge and a wipe 2 mm higher than the grasp: the sponge never touched the spill.)
    zg = 0.018  # grasp height
    zw = zg     # sponge bottom on the table while wiping
    wps = [
        Waypoint((0.35, 0.0, 0.28), yaw(0)),
        Waypoint((sx, sy, 0.12), yaw(10), move_s=2.0),
        Waypoint((sx, sy, zg), yaw(10), move_s=1.0, pause_s=0.6, gripper=1.0, mark=True),
        Waypoint((sx, sy, 0.13), yaw(8), move_s=1.0, gripper=1.0),
        Waypoint((px - 0.05, py + 0.03, 0.10), yaw(0), move_s=1.8, gripper=1.0),
        Waypoint((px - 0.05, py + 0.03, zw), yaw(0), move_s=0.8, pause_s=0.2, gripper=1.0, mark=True),
    ]
    # Three zig-zags across the spill, advancing along -y.
    for i in range(3):
        y = py + 0.03 - 0.02 * (i + 1)
        wps.append(Waypoint((px + 0.05, y + 0.01, zw), yaw(-3), move_s=0.7, gripper=1.0, contact=True))
        wps.append(Waypoint((px - 0.05, y, zw), yaw(3), move_s=0.7, gripper=1.0, contact=True,
                            mark=(i == 2)))
    wps += [
        Waypoint((px - 0.05, py - 0.03, 0.12), yaw(0), move_s=0.8, gripper=1.0),
        Waypoint((sx, sy, 0.09), yaw(10), move_s=1.8, gripper=1.0),
        Waypoint((sx, sy, zg), yaw(10), move_s=0.8, pause_s=0.5, gripper=0.0, mark=True),
        Waypoint((0.35, 0.0, 0.28), yaw(0), move_s=2.0),
    ]
    return human_demo(wps, seed=seed, source=f"example:{NAME}")


def config() -> dict:
    """The task config (YAML mapping), expert file ``expert.h5`` beside it."""
    return {
        "name": NAME,
        "description": DESCRIPTION,
        "expert": "expert.h5",
        "segments": [
            {"label": "reach sponge", "object": "sponge"},
            {"label": "carry to spill", "object": "spill"},
            # Wiping is contact with the table: the coupling would lift or shift the sponge off the spill.
            {"label": "wipe", "object": "spill", "avoid": {"enabled": False}},
            {"label": "put back", "object": "sponge"},
            {"label": "retreat"},
        ],
        # The task done: the sponge wipes over the spill, and is back on the table where it was.
        "success": [
            {"kind": "over", "object": "sponge", "target": "spill", "when": "all", "segment": "wipe"},
            {"kind": "on", "object": "sponge", "target": "table"},
            {"kind": "returned", "object": "sponge", "tol_m": 0.03},
        ],
        "objects": {
            "table": {"pose": {"pos": [0.55, 0.0, -0.02]}, "shape": "box", "size_m": [0.8, 1.0, 0.04],
                      "color": [0.55, 0.42, 0.3], "role": "fixture"},
            "sponge": {"pose": {"pos": list(SPONGE), "quat_xyzw": list(Rotation.from_euler("z", 10, degrees=True).as_quat())},
                       "shape": "box", "size_m": [0.09, 0.06, 0.03], "color": [0.95, 0.8, 0.15], "role": "manipulated"},
            "spill": {"pose": {"pos": list(SPILL)}, "shape": "plane", "size_m": [0.12, 0.1, 0.001],
                      "color": [0.35, 0.2, 0.1], "role": "target"},
            "cup": {"pose": {"pos": list(CUP)}, "shape": "cylinder", "size_m": [0.08, 0.08, 0.10],
                    "color": [0.2, 0.4, 0.8], "role": "obstacle"},
            # The real houseplant capture beside the carries between the sponge and the spill.
            "plant": {"pose": {"pos": [0.64, 0.16, 0.0]}, "size_m": [0.0, 0.0, 0.3], "role": "obstacle"},
        },
        "scene": {"source": "procedural"},
        "perturb": {
            "objects": {
                "sponge": {"trans_sigma_m": [0.03, 0.03, 0.0], "trans_bound_m": [0.06, 0.06, 0.0],
                           "rot_sigma_deg": [0.0, 0.0, 10.0], "rot_bound_deg": [0.0, 0.0, 20.0]},
                "spill": {"trans_sigma_m": [0.03, 0.03, 0.0], "trans_bound_m": [0.06, 0.06, 0.0]},
            },
            "time_scale": {"sigma": 0.08, "bound": 0.15},
        },
        # From the front right: from straight ahead (eye (1.15, 0.05, 0.5)) the plant hid the
        # sponge at its start and end spot in every camera, so an image policy could not see it.
        "cameras": cameras((1.1, -0.3, 0.55), (0.55, 0.02, 0.03)),
        "render": {"enabled": False},
        "output": {"channel_order": "bgr"},  # the Spot's image order when images are rendered
        "synth": {"num_demos": 256, "seed": 0},
        # The packaged Spot Arm, its base where every sample of the task is in reach (README "Robot").
        # Open = a 8 cm gap at the jaw tips (the rendered gripper's opening), not the 90 deg joint limit.
        "robot": {"preset": "spot_arm", "base": {"pos": [-0.25, 0.0, 0.05]}, "gripper_map": [-0.8, 0.0],
                  "reject_arm_collisions": True},
    }
