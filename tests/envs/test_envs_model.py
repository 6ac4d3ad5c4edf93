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


def _pairs(model):
    """The candidate geom pairs MJX-JAX computes at every substep (names)."""
    from mujoco.mjx._src import collision_driver as cd

    name = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
    return {(name(a), name(b)) for v in cd._geom_groups(model).values() for a, b, _ in v}


def test_collision_filter_and_mjx_culling_options():
    from envs.tasks.base import get_task

    def scene(options, exclude=False, task="pnp_bottle"):
        spec = g1.build_robot_spec(options)
        g1.add_floor(spec)
        get_task(task).build_scene(spec)
        n = g1.exclude_static_pairs(spec) if exclude else 0
        return spec.compile(), n

    full, _ = scene(g1.RobotOptions(arm_floor_contacts=True, max_contact_points=-1))
    pairs = _pairs(full)
    robot = {"left_foot", "right_foot", "left_shin", "right_shin", "left_forearm", "right_forearm", "left_palm",
             "right_palm"} | {f"{s}_finger_{f}_pad" for s in ("left", "right") for f in ("a", "b")}
    assert not any(a in robot and b in robot for a, b in pairs)  # no robot self-collision
    floor = {b if a == "floor" else a for a, b in pairs if "floor" in (a, b)}
    assert robot <= floor and "bottle" in floor
    assert not any(n.startswith(("basket", "table_top")) for n in floor)  # containers / surfaces skip the floor

    legs_only, _ = scene(g1.RobotOptions())  # default: only the legs touch the floor
    floor2 = {b if a == "floor" else a for a, b in _pairs(legs_only) if "floor" in (a, b)}
    assert floor2 == (floor - robot) | set(g1.LEG_COLLIDERS)
    assert _pairs(legs_only) - {p for p in pairs if "floor" in p} <= pairs

    # static-static pairs (a mocap stool's legs on the floor, the trash can next to it) are excluded,
    # nothing else
    full, _ = scene(g1.RobotOptions(), task="toss_garbage")
    pairs = _pairs(full)
    ex, n = scene(g1.RobotOptions(), exclude=True, task="toss_garbage")
    static = {mujoco.mj_id2name(full, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(full.ngeom)
              if full.body_dofnum[full.body_rootid[full.geom_bodyid[g]]] == 0}
    assert n > 0 and _pairs(ex) == {(a, b) for a, b in pairs if not (a in static and b in static)}
    assert len(_pairs(ex)) < len(pairs)
    # ... and C MuJoCo physics does not change: those contacts can exert no force
    traj = []
    for mm in (full, ex):
        d = mujoco.MjData(mm)
        idx = g1.robot_index(mm)
        d.qpos[:] = g1.default_qpos(mm, idx)
        d.ctrl[idx.act_joints] = g1.DEFAULT_POSE
        for _ in range(100):
            mujoco.mj_step(mm, d)
        traj.append(d.qpos.copy())
    np.testing.assert_allclose(traj[0], traj[1], atol=1e-6)

    # MJX numerics: C MuJoCo ignores them, MJX caps the contacts it carries per condim group
    from mujoco.mjx._src import collision_driver as cd

    capped, _ = scene(g1.RobotOptions(max_contact_points=8, max_geom_pairs=4))
    dims = cd.make_condim(capped)
    assert len(dims) < len(cd.make_condim(full)) and max(np.bincount(dims)) == 8
