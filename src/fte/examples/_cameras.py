"""The camera rig of the built-in examples: the paper's Spot cameras and a scene camera.

* ``images_0`` = ``hand``: Spot's gripper camera (``hand_color_image``), rigid with ``arm_link_wr1``,
  640x480 pinhole rendered and shrunk to 320x240 by area averaging, as the authors' rollout
  (``MnAkash/diffusion_policy`` ``rollout/spot_rollout.py``: ``cv2.resize(..., INTER_AREA)``) does.
* ``images_1`` = ``front``: an external camera across the table, its viewpoint varied per demo.
* ``images_2`` = ``frontleft_fisheye``: Spot's body camera ``frontleft_fisheye_image`` (rigid with the
  URDF root ``body``), a fisheye, greyscale replicated to three channels (what ``get_rgb_image`` and
  ``image_to_cv`` give for a greyscale body camera), 640x480 shrunk to 320x240.

Where the values come from (one real robot, read through the Spot SDK and published as a Drake
scenario: ``RussTedrake/manipulation``, ``manipulation/models/spot/spot_with_arm_and_cameras.scenario.yaml``,
written by ``populate_model_with_camera_intrinsics.py`` from ``get_a_tform_b`` and the image
sources' ``pinhole`` intrinsics; ``rotation: !Rpy deg [r, p, y]`` is Drake's ``R = Rz(y) Ry(p) Rx(r)``):

* hand camera: ``arm_link_wr1 -> hand_color_image_sensor`` = translation (0.13806, 0.020205, 0.02452)
  m, rpy (-81.0, 0, -90.0) deg; fx = fy = 552.029, cx = 320, cy = 240 at 640x480.
* front-left fisheye: ``body -> frontleft`` = (0.416142, 0.038766, 0.024440) m, rpy (-148.60494,
  65.85134, -179.61770) deg, then ``frontleft -> frontleft_fisheye`` = (0.07761, -0.00274, 0.00200) m,
  rpy (-0.78618, 0.25126, -0.34158) deg; fx = 329.440, fy = 328.488, cx = 317.081, cy = 242.355 at
  640x480.
* The fisheye's k1..k4: no public source gives the ``kannala_brandt`` coefficients of a Spot body
  camera (every robot is calibrated on its own; the authors' ``demo_recorder.py`` prints them), so
  the examples use the equidistant model (k = 0) with those focal lengths: a documented choice,
  ``FRONTLEFT_FISHEYE_DISTORTION``; put your robot's values there (or in a task.yaml).

Spot's sensor frames have z out of the lens and x, y along the image's rows and columns (the SDK's
"Geometry and Frames"), the OpenCV axes fte's cameras use, so the poses go in unchanged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["cameras", "HAND_CAMERA_POSE", "FRONTLEFT_FISHEYE_POSE", "FRONTLEFT_FISHEYE_DISTORTION"]


def _rpy(t, rpy_deg) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()  # extrinsic x, y, z = Drake Rpy
    m[:3, 3] = t
    return m


#: ``arm_link_wr1_from_hand_color_image_sensor`` (4, 4).
HAND_CAMERA_POSE = _rpy((0.13806, 0.020205, 0.02452), (-80.9999763610074, 0.0, -90.0))
#: Intrinsics (fx, fy, cx, cy) of ``hand_color_image`` at its 640x480 sensor size.
HAND_CAMERA_INTRINSICS = (552.0291012161067, 552.0291012161067, 320.0, 240.0)
#: ``body_from_frontleft_fisheye`` (4, 4): the housing ``frontleft`` then its image sensor.
FRONTLEFT_FISHEYE_POSE = (_rpy((0.41614198818571146, 0.03876606197968771, 0.024440234358514057),
                               (-148.60493899923674, 65.8513357519968, -179.6177031811891))
                          @ _rpy((0.07761029, -0.002738170000000012, 0.002000709999999961),
                                 (-0.7861847779356491, 0.25125605421606945, -0.34157619181559185)))
#: Intrinsics (fx, fy, cx, cy) of ``frontleft_fisheye_image`` at 640x480.
FRONTLEFT_FISHEYE_INTRINSICS = (329.4396667480469, 328.4884338378906, 317.08135986328125, 242.35467529296875)
#: k1..k4 of the front-left fisheye: the equidistant model (no public calibration; see above).
FRONTLEFT_FISHEYE_DISTORTION = (0.0, 0.0, 0.0, 0.0)

_SENSOR = {"width": 640, "height": 480}


def _pose(m: np.ndarray) -> dict:
    return {"pos": [float(x) for x in m[:3, 3]],
            "quat_xyzw": [float(x) for x in Rotation.from_matrix(m[:3, :3]).as_quat()]}


def cameras(eye, target, *, perturb_m: float = 0.02, perturb_deg: float = 2.0) -> list[dict]:
    """The examples' ``cameras`` section: ``front`` (images_1, looking from ``eye`` at ``target``,
    varied per demo by ``perturb_m`` / ``perturb_deg``), ``hand`` (images_0) and
    ``frontleft_fisheye`` (images_2); every one stored at 320x240."""
    # the scene camera first (the camera tests and figures call "camera 0"), each key explicit
    return [
        {"name": "front", "key": "images_1", "look_at": {"eye": list(eye), "target": list(target)},
         "perturb": {"trans_sigma_m": perturb_m, "rot_sigma_deg": perturb_deg}},
        {"name": "hand", "key": "images_0", "mount": "link", "link": "arm_link_wr1", "pose": _pose(HAND_CAMERA_POSE),
         "sensor": dict(_SENSOR), "intrinsics": list(HAND_CAMERA_INTRINSICS), "width": 320, "height": 240},
        {"name": "frontleft_fisheye", "key": "images_2", "mount": "link", "link": "body",
         "pose": _pose(FRONTLEFT_FISHEYE_POSE), "model": "fisheye", "distortion": list(FRONTLEFT_FISHEYE_DISTORTION),
         "sensor": dict(_SENSOR), "intrinsics": list(FRONTLEFT_FISHEYE_INTRINSICS), "color": "gray",
         "width": 320, "height": 240},
    ]
