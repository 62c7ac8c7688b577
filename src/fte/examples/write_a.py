"""``write-a``: write the letter "A" with a marker on a whiteboard lying on the table.

Three strokes with pen lifts: apex to bottom-left, apex to bottom-right, then the crossbar.
The letter's "up" is world +y, so a top view shows it upright. Marks at every pen-down and
pen-up event give seven segments: approach, stroke 1, transfer, stroke 2, transfer, stroke 3,
retreat. The board (and the letter with it) is moved and turned on the table; each stroke's
end gets a few millimetres of in-plane noise, as a human's letters differ.
"""

from __future__ import annotations

from scipy.spatial.transform import Rotation

from ._cameras import cameras
from ._human import DOWN_XYZW, Waypoint, human_demo

NAME = "write-a"
DESCRIPTION = 'Write the letter "A" with a marker on a whiteboard (three strokes with pen lifts)'

BOARD_Z = 0.006  # board top surface, m
CENTER = (0.60, 0.0)
HEIGHT = 0.12
WIDTH = 0.09


def _letter():
    cx, cy = CENTER
    apex = (cx, cy + HEIGHT / 2)
    bl = (cx - WIDTH / 2, cy - HEIGHT / 2)
    br = (cx + WIDTH / 2, cy - HEIGHT / 2)
    f = 0.38  # crossbar height as a fraction of the letter
    cl = (bl[0] + (apex[0] - bl[0]) * f * 1.0 + 0.004, bl[1] + HEIGHT * f)
    cr = (br[0] + (apex[0] - br[0]) * f * 1.0 - 0.004, br[1] + HEIGHT * f)
    return apex, bl, br, cl, cr


def expert(seed: int = 0):
    """The expert demo (30 Hz, about 14 s)."""
    apex, bl, br, cl, cr = _letter()
    down = Rotation.from_quat(DOWN_XYZW)

    def tilt(deg_x, deg_y):
        # The operator holds the marker slightly tilted, and the tilt changes between strokes.
        return Rotation.from_euler("xy", [deg_x, deg_y], degrees=True) * down

    z, lift = BOARD_Z, BOARD_Z + 0.025
    g = 1.0  # the marker stays gripped
    wps = [
        Waypoint((0.35, 0.0, 0.25), tilt(0, 0), gripper=g),
        Waypoint((apex[0], apex[1], 0.06), tilt(3, -2), move_s=2.2, gripper=g),
        Waypoint((apex[0], apex[1], z), tilt(4, -2), move_s=0.9, pause_s=0.15, gripper=g, mark=True),
        Waypoint((bl[0], bl[1], z), tilt(6, 2), move_s=1.3, gripper=g, mark=True, contact=True),
        Waypoint((bl[0], bl[1], lift), tilt(5, 1), move_s=0.45, gripper=g),
        Waypoint((apex[0], apex[1], lift), tilt(3, -1), move_s=0.9, gripper=g),
        Waypoint((apex[0], apex[1], z), tilt(3, -2), move_s=0.45, pause_s=0.1, gripper=g, mark=True),
        Waypoint((br[0], br[1], z), tilt(1, -5), move_s=1.3, gripper=g, mark=True, contact=True),
        Waypoint((br[0], br[1], lift), tilt(1, -4), move_s=0.45, gripper=g),
        Waypoint((cl[0], cl[1], lift), tilt(2, 0), move_s=0.8, gripper=g),
        Waypoint((cl[0], cl[1], z), tilt(2, 0), move_s=0.45, pause_s=0.1, gripper=g, mark=True),
        Waypoint((cr[0], cr[1], z), tilt(1, -2), move_s=0.9, gripper=g, mark=True, contact=True),
        Waypoint((cr[0], cr[1], lift), tilt(1, -1), move_s=0.45, gripper=g),
        Waypoint((0.35, 0.0, 0.25), tilt(0, 0), move_s=2.0, gripper=g),
    ]
    return human_demo(wps, seed=seed, source=f"example:{NAME}")


def config() -> dict:
    """The task config (YAML mapping), expert file ``expert.h5`` beside it."""
    # Human letters differ by a fraction of the marker's stroke width from one to the next.
    stroke_noise = {"trans_sigma_m": [0.0005, 0.0005, 0.0], "trans_bound_m": [0.001, 0.001, 0.0], "frame": "local"}
    return {
        "name": NAME,
        "description": DESCRIPTION,
        "expert": "expert.h5",
        "segments": [
            {"label": "approach", "object": "board"},
            {"label": "stroke 1", "object": "board", "goal_noise": stroke_noise},
            {"label": "transfer 1", "object": "board", "goal_noise": stroke_noise},
            {"label": "stroke 2", "object": "board", "goal_noise": stroke_noise},
            {"label": "transfer 2", "object": "board", "goal_noise": stroke_noise},
            {"label": "stroke 3", "object": "board", "goal_noise": stroke_noise},
            {"label": "retreat"},
        ],
        # The task done: the letter written (the writing error against the expert's strokes).
        "success": [{"kind": "writing_error", "max": 0.15}],
        "objects": {
            "table": {"pose": {"pos": [0.55, 0.0, -0.02]}, "shape": "box", "size_m": [0.8, 1.0, 0.04],
                      "color": [0.55, 0.42, 0.3], "role": "fixture"},
            "board": {"pose": {"pos": [CENTER[0], CENTER[1], BOARD_Z - 0.003]}, "shape": "box", "size_m": [0.3, 0.3, 0.006],
                      "color": [0.95, 0.95, 0.95], "role": "target"},
        },
        "perturb": {
            "objects": {"board": {"trans_sigma_m": [0.04, 0.04, 0.0], "trans_bound_m": [0.08, 0.08, 0.0],
                                  "rot_sigma_deg": [0.0, 0.0, 12.0], "rot_bound_deg": [0.0, 0.0, 25.0]}},
            "start": {"trans_sigma_m": [0.03, 0.03, 0.02], "trans_bound_m": [0.06, 0.06, 0.04]},
            "time_scale": {"sigma": 0.1, "bound": 0.2},
        },
        "scene": {"source": "procedural"},
        "writing": {"plane_origin": [CENTER[0], CENTER[1], BOARD_Z], "plane_normal": [0.0, 0.0, 1.0],
                    "contact_tol_m": 0.003, "object": "board"},
        "cameras": cameras((1.05, 0.0, 0.55), (0.6, 0.0, 0.0)),
        "render": {"enabled": False},
        "output": {"channel_order": "bgr"},  # the Spot's image order when images are rendered
        "synth": {"num_demos": 256, "seed": 0},
        # The packaged Spot Arm, its base where every sample of the task is in reach (README "Robot").
        # Open = a 8 cm gap at the jaw tips (the rendered gripper's opening), not the 90 deg joint limit.
        "robot": {"preset": "spot_arm", "base": {"pos": [-0.25, 0.0, 0.05]}, "gripper_map": [-0.8, 0.0]},
    }
