"""Camera model: OpenCV look-at, projection, pose perturbation, batching."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fte.errors import FteError
from fte.scene.cameras import (
    Camera,
    intrinsics_from_fov,
    look_at_viewmats,
    perturb_viewmats,
    project_points,
    stack_cameras,
)


def _manual_project(K, viewmat, p):
    """u = fx X/Z + cx, v = fy Y/Z + cy, with (X, Y, Z) = R p + t (written out, no matrices)."""
    out = []
    for x in p:
        X, Y, Z = (sum(viewmat[i][k] * x[k] for k in range(3)) + viewmat[i][3] for i in range(3))
        out.append((K[0][0] * X / Z + K[0][1] * Y / Z + K[0][2], K[1][1] * Y / Z + K[1][2], Z))
    return np.array(out)


@pytest.mark.parametrize(
    "eye,target,up",
    [
        ((0.3, -0.9, 1.4), (0.0, 0.7, 0.7), (0, 0, 1)),
        ((2.0, 1.0, 0.5), (-1.0, 0.2, 0.1), (0, 0, 1)),
        ((0.0, 0.0, 3.0), (0.1, 0.0, 0.0), (0, 1, 0)),  # looking almost straight down, y up
    ],
)
def test_look_at_target_centre_up_and_right(eye, target, up):
    cam = Camera.look_at(eye, target, up, width=64, height=48, fov_y=np.deg2rad(50))
    eye, target, up = np.asarray(eye, float), np.asarray(target, float), np.asarray(up, float)
    uv, z = cam.project(target[None])
    assert np.allclose(uv[0], (32.0, 24.0), atol=1e-9)  # principal point = image centre
    assert np.isclose(z[0], np.linalg.norm(target - eye))
    # world up appears upwards in the image (towards -v), and stays on the vertical through the centre
    fwd = (target - eye) / np.linalg.norm(target - eye)
    up_perp = up - fwd * (up @ fwd)
    up_perp /= np.linalg.norm(up_perp)
    uv_up, _ = cam.project((target + 0.1 * up_perp)[None])
    assert uv_up[0, 1] < 24.0 - 0.5 and abs(uv_up[0, 0] - 32.0) < 1e-9
    # camera -y axis in world is the (perpendicular) up direction, +z is forward
    r_wc = cam.world_from_cam[:3, :3]
    assert np.allclose(-r_wc[:, 1], up_perp, atol=1e-12)
    assert np.allclose(r_wc[:, 2], fwd, atol=1e-12)
    # right-handed: x = y cross z; right of the view lands at u > cx
    assert np.allclose(np.cross(r_wc[:, 1], r_wc[:, 2]), r_wc[:, 0])
    uv_r, _ = cam.project((target + 0.1 * r_wc[:, 0])[None])
    assert uv_r[0, 0] > 32.5
    assert np.allclose(cam.center, eye)


def test_look_at_rejects_degenerate():
    with pytest.raises(FteError):
        Camera.look_at((0, 0, 1), (0, 0, 0), up=(0, 0, 1))  # looking along up
    with pytest.raises(FteError):
        Camera.look_at((0, 0, 1), (0, 0, 1))


def test_projection_matches_manual_formula():
    rng = np.random.default_rng(3)
    rot = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    vm = np.eye(4)
    vm[:3, :3] = rot
    vm[:3, 3] = rng.normal(size=3)
    K = np.array([[310.0, 0.0, 161.3], [0.0, 305.0, 118.9], [0.0, 0.0, 1.0]])
    cam = Camera(K=K, viewmat=vm, height=240, width=320)
    pc = rng.uniform([-1, -1, 1], [1, 1, 4], (50, 3))  # in front of the camera
    pw = (pc - vm[:3, 3]) @ rot  # to world
    uv, z = cam.project(pw)
    ref = _manual_project(K.tolist(), vm.tolist(), pw.tolist())
    assert np.allclose(uv, ref[:, :2], rtol=0, atol=1e-9)
    assert np.allclose(z, ref[:, 2])
    assert np.allclose(cam.to_camera(pw), pc)
    assert np.allclose(cam.to_world(pc), pw)
    assert np.allclose(cam.world_from_cam @ cam.cam_from_world, np.eye(4))
    # behind the camera: nan pixel coordinates, negative depth
    uvb, zb = cam.project(cam.to_world(np.array([[0.1, 0.2, -1.0]])))
    assert np.all(np.isnan(uvb)) and zb[0] < 0


def test_from_fov_and_fov_roundtrip():
    cam = Camera.from_fov(320, 240, np.deg2rad(60.0))
    fy = 120.0 / np.tan(np.deg2rad(30.0))
    assert np.allclose(cam.K, [[fy, 0, 160.0], [0, fy, 120.0], [0, 0, 1]])
    assert np.isclose(cam.fov[1], np.deg2rad(60.0))
    k = intrinsics_from_fov(100, 50, 0.5, fov_x=1.0)
    assert np.isclose(2 * np.arctan(50 / k[0, 0]), 1.0) and np.isclose(2 * np.arctan(25 / k[1, 1]), 0.5)
    with pytest.raises(FteError):
        intrinsics_from_fov(10, 10, 3.5)


def test_perturbed_about_own_centre():
    cam = Camera.look_at((0.5, -1.0, 1.2), (0.0, 0.5, 0.6), width=80, height=60)
    same = cam.perturbed(np.zeros(3), np.zeros(3))
    assert np.allclose(same.viewmat, cam.viewmat)
    # pure rotation: centre fixed, orientation R_wc Exp(w)
    w = np.array([0.05, -0.1, 0.2])
    rot = cam.perturbed(np.zeros(3), w)
    assert np.allclose(rot.center, cam.center)
    assert np.allclose(rot.world_from_cam[:3, :3], cam.world_from_cam[:3, :3] @ Rotation.from_rotvec(w).as_matrix())
    # roll about the optical axis keeps the principal ray: the look-at target stays at the centre
    roll = cam.perturbed(np.zeros(3), (0.0, 0.0, 0.7))
    assert np.allclose(roll.project(np.array([[0.0, 0.5, 0.6]]))[0], (40.0, 30.0))
    # translation in the world frame moves the centre by exactly that, orientation kept
    t = np.array([0.1, 0.02, -0.03])
    tr = cam.perturbed(t, np.zeros(3))
    assert np.allclose(tr.center, cam.center + t)
    assert np.allclose(tr.viewmat[:3, :3], cam.viewmat[:3, :3])
    # camera-frame translation: +z moves along the viewing direction
    fw = cam.perturbed((0, 0, 0.25), np.zeros(3), frame="camera")
    assert np.allclose(fw.center, cam.center + 0.25 * cam.world_from_cam[:3, 2])
    assert np.allclose(fw.K, cam.K) and fw.image_size == cam.image_size


def test_perturbed_many_matches_single():
    cam = Camera.look_at((0.5, -1.0, 1.2), (0.0, 0.5, 0.6))
    rng = np.random.default_rng(0)
    t, w = rng.normal(0, 0.05, (7, 3)), rng.normal(0, 0.1, (7, 3))
    many = cam.perturbed_many(t, w)
    for i, c in enumerate(many):
        assert np.allclose(c.viewmat, cam.perturbed(t[i], w[i]).viewmat)
    vms = perturb_viewmats(cam.viewmat, t, w)
    assert vms.shape == (7, 4, 4)


def test_batch_helpers():
    eyes = np.array([[0.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, -2.0, 0.5]])
    targets = np.zeros((3, 3))
    vms = look_at_viewmats(eyes, targets)
    assert vms.shape == (3, 4, 4)
    cams = [Camera.look_at(e, t, width=32, height=24) for e, t in zip(eyes, targets)]
    for c, v in zip(cams, vms):
        assert np.allclose(c.viewmat, v)
    V, Ks = stack_cameras(cams)
    assert V.shape == (3, 4, 4) and Ks.shape == (3, 3, 3)
    pts = np.random.default_rng(1).normal(0, 0.2, (10, 3))
    uv, z = project_points(V, Ks, pts)
    assert uv.shape == (3, 10, 2) and z.shape == (3, 10)
    for i, c in enumerate(cams):
        uvi, zi = c.project(pts)
        assert np.allclose(uv[i], uvi) and np.allclose(z[i], zi)
    with pytest.raises(FteError):
        stack_cameras([cams[0], cams[0].scaled(2.0)])


def test_validation():
    with pytest.raises(FteError):
        Camera(K=np.eye(2), viewmat=np.eye(4), height=10, width=10)
    with pytest.raises(FteError):
        Camera(K=np.array([[100, 1.0, 5], [0, 100, 5], [0, 0, 1]]), viewmat=np.eye(4), height=10, width=10)
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(FteError):
        Camera(K=np.diag([100.0, 100.0, 1.0]), viewmat=bad, height=10, width=10)
    refl = np.diag([1.0, 1.0, -1.0, 1.0])
    with pytest.raises(FteError):
        Camera(K=np.diag([100.0, 100.0, 1.0]), viewmat=refl, height=10, width=10)
    cam = Camera.from_fov(32, 24, 1.0)
    assert not cam.K.flags.writeable and not cam.viewmat.flags.writeable
    half = cam.scaled(0.5)
    assert half.image_size == (12, 16) and np.allclose(half.fov, cam.fov)


def test_link_cameras_follow_forward_kinematics():
    """The examples' hand camera rides on ``arm_link_wr1`` and the fisheye on ``body``: their
    centres and axes are pinocchio's frame placement of the link (an independent FK) composed with
    the mount, per frame; the body camera does not move."""
    import pinocchio as pin

    from fte.config import config_from_dict
    from fte.examples import get_example
    from fte.examples._cameras import FRONTLEFT_FISHEYE_POSE, HAND_CAMERA_POSE
    from fte.scene.render.demos import DemoRenderer
    from fte.task.render import camera_rig
    from fte.task.robot import task_robot

    cfg = config_from_dict(get_example("push-pick-place").config())
    robot = task_robot(cfg)
    rig = camera_rig(cfg, robot)
    names = rig.names
    assert names == ("front", "hand", "frontleft_fisheye") and cfg.camera_keys == ("images_1", "images_0", "images_2")
    hand, fish = names.index("hand"), names.index("frontleft_fisheye")
    assert rig.link_of(hand).name == "arm_link_wr1" and not rig.link_of(hand).static
    assert rig.link_of(fish).static and rig.cameras[fish].model == "fisheye" and rig.gray_of(fish)
    assert rig.size_of(hand) == (320, 240) and rig.cameras[hand].width == 640
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.lower, robot.upper, (5, robot.n))
    g = rng.uniform(0, 1, 5)
    wr1 = rig.link_of(hand).poses(q, g)
    body = rig.link_of(fish).poses(q, g)
    model = pin.buildModelFromUrdf(str(robot.urdf))
    data = model.createData()
    fid = model.getFrameId("arm_link_wr1")
    for k in range(5):
        qf = pin.neutral(model)
        for nm, v in zip(robot.arm_joints, q[k]):
            qf[model.joints[model.getJointId(nm)].idx_q] = v
        pin.forwardKinematics(model, data, qf)
        pin.updateFramePlacements(model, data)
        ref = robot.task_from_base @ data.oMf[fid].homogeneous
        np.testing.assert_allclose(wr1[k], ref, atol=1e-9)
        ref_cam = ref @ HAND_CAMERA_POSE
        links = [wr1[k] if i == hand else body[k] if i == fish else None for i in range(len(names))]
        # the renderer's world-to-camera matrices from those link poses (viewmats reads only the rig)
        vms = DemoRenderer.viewmats(type("Rig", (), {"rig": rig})(), np.eye(4), None, None, links)
        np.testing.assert_allclose(np.linalg.inv(vms[hand]), ref_cam, atol=1e-9)
        np.testing.assert_allclose(np.linalg.inv(vms[fish]), robot.task_from_base @ FRONTLEFT_FISHEYE_POSE, atol=1e-9)
    # the hand camera looks out of the gripper, along the hand frame's x (Spot's hand = wr1 + 0.19557 x)
    axis = (wr1[0][:3, :3].T @ (wr1[0] @ HAND_CAMERA_POSE)[:3, 2])
    assert axis[0] > 0.98
