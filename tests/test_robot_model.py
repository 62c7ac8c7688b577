"""Robot model: URDF loading, bad input, and the numba kinematics against pinocchio's own."""


import numpy as np
import pytest
from pydantic import ValidationError

from fte.errors import FteError
from fte.robot import (
    PoseOptions,
    RobotOptions,
    link_poses,
    load_robot,
    spot_arm_options,
    spot_arm_urdf,
    tool_jacobians,
    tool_poses,
)

pin = pytest.importorskip("pinocchio")


def _panda_options():
    try:
        from fte.robot import panda_options

        return panda_options()
    except FteError as e:
        pytest.skip(f"example-robot-data is not installed ({e})")


def test_packaged_spot_arm_has_license_and_meshes():
    d = spot_arm_urdf().parent
    assert (d / "LICENSE").read_text().count("MIT License") == 1
    assert "Clearpath" in (d / "LICENSE").read_text()
    assert (d / "README.md").is_file()
    assert len(list((d / "meshes" / "visual").glob("*.obj"))) == 8
    assert len(list((d / "meshes" / "collision").glob("*.obj"))) == 18


def test_spot_arm_loads_with_readme_limits():
    r = load_robot(spot_arm_options())
    assert r.arm_joints == ("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1")
    assert r.n == 6 and r.nq == 7
    np.testing.assert_allclose(r.lower, [-2.617994, -3.141593, 0.0, -2.792527, -1.832596, -2.879793], atol=1e-6)
    np.testing.assert_allclose(r.upper, [3.141593, 0.523599, 3.141593, 2.792527, 1.832596, 2.879793], atol=1e-6)
    np.testing.assert_allclose(r.velocity_limit, 10.0)
    assert r.acceleration_limit is None
    # the README's table: stow pose, jaw tip in body (base frame, no tool offset)
    r0 = load_robot(spot_arm_options(tool_offset=PoseOptions()))
    T = tool_poses(r0, np.array([0, -3.11, 3.13, 1.56, 0, -1.56]), frame="base")
    np.testing.assert_allclose(T[:3, 3], [0.5934, 0.0, 0.2215], atol=1e-4)
    # gripper map: 0 open -> -1.57, 1 closed -> 0
    np.testing.assert_allclose(r.full_q(np.zeros(6), 0.0)[6], -1.57)
    np.testing.assert_allclose(r.full_q(np.zeros(6), 1.0)[6], 0.0)


@pytest.mark.parametrize("which", ["spot", "panda"])
def test_fk_and_jacobian_match_pinocchio(which):
    opts = spot_arm_options() if which == "spot" else _panda_options()
    # an offset with a translation and rotation, and a base pose, so every composition is exercised
    off = PoseOptions(pos=(0.01, -0.02, 0.03), quat_xyzw=(0.1, 0.2, -0.3, 0.9))
    base = PoseOptions(pos=(0.3, -0.1, 0.2), quat_xyzw=(0.0, 0.0, 0.38268343, 0.92387953))
    r = load_robot(RobotOptions(**{**opts.__dict__, "tool_offset": off, "base": base}))
    model, data = r.model, r.model.createData()
    rng = np.random.default_rng(1)
    q = rng.uniform(np.maximum(r.lower, -3), np.minimum(r.upper, 3), size=(25, r.n))
    g = rng.uniform(0, 1, 25)
    T = tool_poses(r, q, g)
    Tb = tool_poses(r, q, g, frame="base")
    Jk = tool_jacobians(r, q, g)
    L = link_poses(r, r.full_q(q, g), frame="base")
    fid = model.getFrameId(opts.tool_frame)
    Moff = pin.SE3(off.matrix())
    for i in range(len(q)):
        qf = r.full_q(q[i], g[i])
        pin.forwardKinematics(model, data, qf)
        pin.updateFramePlacements(model, data)
        for j in range(model.njoints):
            np.testing.assert_allclose(L[i, j], data.oMi[j].homogeneous, atol=1e-9)
        Mt = data.oMf[fid] * Moff
        np.testing.assert_allclose(Tb[i], Mt.homogeneous, atol=1e-9)
        np.testing.assert_allclose(T[i], base.matrix() @ Mt.homogeneous, atol=1e-9)
        # Jacobian of the offset tool point: pinocchio's frame Jacobian of a frame added there
        f = pin.Frame("tcp_test", model.frames[fid].parentJoint, model.frames[fid].placement * Moff,
                      pin.FrameType.OP_FRAME)
        m2 = pin.Model(model)
        tid = m2.addFrame(f)
        d2 = m2.createData()
        J = pin.computeFrameJacobian(m2, d2, qf, tid, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(Jk[i], J[:, r.arm_qidx], atol=1e-9)


def _write(tmp_path, text, name="r.urdf"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_urdf_errors_name_file_and_item(tmp_path):
    src = spot_arm_urdf().read_text()
    d = spot_arm_urdf().parent
    bad = _write(tmp_path, src[: len(src) // 2])
    with pytest.raises(FteError, match=r"r\.urdf.*not a parsable URDF"):
        load_robot(spot_arm_options(urdf=str(bad)))
    # a missing mesh: the URDF copied without its meshes folder
    nomesh = _write(tmp_path, src, "spot.urdf")
    with pytest.raises(FteError, match=r"spot\.urdf.*arm_link_sh0.*meshes/visual/arm_link_sh0\.obj.*not found"):
        load_robot(spot_arm_options(urdf=str(nomesh)))
    with pytest.raises(FteError, match=r"spot_arm\.urdf: robot\.tool_frame: no frame 'hand'"):
        load_robot(spot_arm_options(tool_frame="hand"))
    with pytest.raises(FteError, match=r"spot_arm\.urdf: robot\.arm_joints: no movable joint 'arm_wr2'"):
        load_robot(spot_arm_options(arm_joints=("arm_sh0", "arm_wr2")))
    with pytest.raises(FteError, match=r"robot\.gripper_joints: no movable joint 'finger'"):
        load_robot(spot_arm_options(gripper_joints="finger"))
    with pytest.raises(FteError, match=r"robot\.rest_q: expected 6 values"):
        load_robot(spot_arm_options(rest_q=(0.0, 0.0)))
    with pytest.raises(FteError, match=r"nope\.urdf: URDF file not found"):
        load_robot(spot_arm_options(urdf="nope.urdf"), base_dir=tmp_path)
    # relative URDF path against base_dir
    assert load_robot(spot_arm_options(urdf="spot_arm.urdf"), base_dir=d).n == 6


def test_options_are_strict():
    with pytest.raises(ValidationError):
        RobotOptions(urdf="x.urdf", arm_joints=("a",), tool_frame="t", bogus=1)
    with pytest.raises(ValidationError):
        spot_arm_options(ik_tol_pos_m=-1.0)
    with pytest.raises(ValidationError):
        PoseOptions(quat_xyzw=(0, 0, 0, 0))
    assert spot_arm_options().ik_tol_pos_m == 1e-3 and spot_arm_options().ik_tol_rot_deg == 0.5
