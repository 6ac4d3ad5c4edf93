"""The composed G1: joints, grippers, camera, gains, physics options, joint-order maps, g1_sim spec."""

import mujoco
import numpy as np
import pytest

from envs import g1, g1_spec


@pytest.fixture(scope="module")
def model():
    return g1.robot_model()


def test_model_has_29_joints_grippers_camera(model):
    idx = g1.robot_index(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(model.njnt)]
    assert all(n in names for n in g1.JOINT_NAMES) and len(g1.JOINT_NAMES) == 29
    assert len(idx.qpos_fingers) == 4 and model.nu == 29 + 4
    assert model.ncam == 1 and abs(model.cam_fovy[idx.camera] - 42.5) < 1e-6
    # the camera looks forward and down: its -z axis has +x and -z world components at the default pose
    d = mujoco.MjData(model)
    d.qpos[:] = g1.default_qpos(model, idx)
    mujoco.mj_forward(model, d)
    view = -d.cam_xmat[idx.camera].reshape(3, 3)[:, 2]
    assert view[0] > 0.4 and view[2] < -0.6
    assert model.nmesh == 0  # default options: no visual meshes, primitive colliders only
    assert model.opt.timestep == 0.005 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_gains_are_the_7520_14_set(model):
    idx = g1.robot_index(model)
    kp = model.actuator_gainprm[idx.act_joints, 0]
    kv = -model.actuator_biasprm[idx.act_joints, 2]
    hip_pitch = g1.JOINT_NAMES.index("left_hip_pitch_joint")
    knee = g1.JOINT_NAMES.index("left_knee_joint")
    wrist_yaw = g1.JOINT_NAMES.index("right_wrist_yaw_joint")
    np.testing.assert_allclose(kp[[hip_pitch, knee, wrist_yaw]], [40.179, 99.098, 16.778], rtol=1e-3)
    np.testing.assert_allclose(kv[[hip_pitch, knee]], [2.558, 6.309], rtol=1e-3)
    np.testing.assert_allclose(model.actuator_forcerange[idx.act_joints[knee]], [-139, 139])


def test_isaaclab_mapping_round_trips():
    assert sorted(g1.ISAACLAB_TO_MUJOCO) == list(range(29))
    x = np.arange(29)
    np.testing.assert_array_equal(x[g1.ISAACLAB_TO_MUJOCO][g1.MUJOCO_TO_ISAACLAB], x)
    # IsaacLab order is breadth-first, alternating left/right: hip pitch L, hip pitch R, waist yaw, ...
    isaac_names = [g1.JOINT_NAMES[i] for i in g1.MUJOCO_TO_ISAACLAB]
    assert isaac_names[:3] == ["left_hip_pitch_joint", "right_hip_pitch_joint", "waist_yaw_joint"]
    assert g1.ISAACLAB_TO_MUJOCO[6] == 1


def test_g1_spec_layout():
    assert g1_spec.NAME == "g1_sim" and g1_spec.SLOT == 0
    assert g1_spec.STATE_PARTS[-1][3][1] == 64 and g1_spec.ACTION_PARTS[-1][3][1] == 66
    raw = np.zeros(35, np.float32)
    raw[31:34] = [0, 0, -1]
    s = g1_spec.state_to_model(raw)
    assert s.shape == (64,) and np.allclose(s[29:58], 1.0)
    with pytest.raises(ValueError, match="35"):
        g1_spec.state_to_model(np.zeros(34))


def test_data_registry_uses_this_spec():
    from wam_jax.data import transforms

    spec = transforms.get_embodiment("g1_sim")
    assert not transforms.is_provisional("g1_sim") and spec.slot == g1_spec.SLOT
    assert [p.norm for p in spec.state] == [p[2] for p in g1_spec.STATE_PARTS]
