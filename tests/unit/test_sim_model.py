"""The MuJoCo Baxter model: scenes compile and run cleanly, kinematics and limits match DESIGN §7."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from protocol import baxter  # noqa: E402
from sim_bridge.scene import MODELS_DIR, SCENES  # noqa: E402
from sim_bridge.sim import Simulator  # noqa: E402

# DESIGN.md §7, written out again so a drift in protocol.baxter is caught too.
DESIGN_LIMITS = {
    "s0": (-1.70168, 1.70168), "s1": (-2.147, 1.047), "e0": (-3.05418, 3.05418),
    "e1": (-0.05, 2.618), "w0": (-3.059, 3.059), "w1": (-1.5708, 2.094), "w2": (-3.059, 3.059),
}
DESIGN_SPEED = {"s0": 2.0, "s1": 2.0, "e0": 2.0, "e1": 2.0, "w0": 4.0, "w1": 4.0, "w2": 4.0}
DESIGN_TORQUE = {"s0": 50.0, "s1": 50.0, "e0": 50.0, "e1": 50.0, "w0": 15.0, "w1": 15.0, "w2": 15.0}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(MODELS_DIR / SCENES["assembly"]))


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_scene_steps_one_second_of_random_commands_without_warnings(scene: str) -> None:
    sim = Simulator(scene, seed=3)
    rng = np.random.default_rng(7)
    start = {n: p.position.copy() for n, p in sim.object_poses().items()}
    for _ in range(5):  # a new random goal every 200 ms, grippers at random openings
        for arm in baxter.ARMS:
            sim.set_joint_targets(arm, rng.uniform(baxter.LOWER, baxter.UPPER))
            sim.set_gripper(arm, float(rng.uniform(0.0, 0.04)))
        for name in sim.mocap_bodies:
            sim.set_mocap(name, start[name] + rng.normal(0.0, 0.02, 3))
        sim.step(200)
    assert sim.time == pytest.approx(1.0)
    assert sim.warnings() == {}
    state = sim.joint_state()
    assert np.all(np.isfinite(state.positions)) and np.all(np.isfinite(state.velocities))
    # Bricks nobody touched still lie on the table (nothing exploded or sank).
    for name in sim.free_objects:
        assert abs(sim.object_poses()[name].position[2] - start[name][2]) < 0.005, name


def test_hand_sites_match_reference_forward_kinematics() -> None:
    sim = Simulator("assembly")
    m, d = sim.model, sim.data
    rng = np.random.default_rng(0)
    worst_pos, worst_rot = 0.0, 0.0
    for _ in range(100):
        qs = {arm: rng.uniform(baxter.LOWER, baxter.UPPER) for arm in baxter.ARMS}
        for arm, q in qs.items():
            for name, angle in zip(baxter.arm_joint_names(arm), q, strict=True):
                d.qpos[m.jnt_qposadr[m.joint(name).id]] = angle
        mujoco.mj_kinematics(m, d)
        for arm, q in qs.items():
            ref = baxter.forward_kinematics(arm, q)
            pose = sim.hand_pose(arm).matrix()
            worst_pos = max(worst_pos, float(np.linalg.norm(pose[:3, 3] - ref[:3, 3])))
            worst_rot = max(worst_rot, float(np.abs(pose[:3, :3] - ref[:3, :3]).max()))
    assert worst_pos < 1e-3, f"hand position off by {worst_pos * 1000:.3f} mm"
    assert worst_rot < 1e-3


def test_zero_pose_hand_matches_design() -> None:
    """DESIGN §7: with all joints at zero the right hand is at about (0.80, -0.99, 0.32)."""
    sim = Simulator("assembly")
    m, d = sim.model, sim.data
    d.qpos[sim._q_adr] = 0.0
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(sim.hand_pose("right").position, [0.80, -0.99, 0.32], atol=0.01)
    np.testing.assert_allclose(sim.hand_pose("left").position, [0.80, 0.99, 0.32], atol=0.01)


def test_joint_limits_speed_and_torque_limits_equal_design(model: mujoco.MjModel) -> None:
    for arm in baxter.ARMS:
        for suffix in baxter.JOINT_SUFFIXES:
            name = f"{arm}_{suffix}"
            joint = model.joint(name)
            assert joint.limited[0] == 1
            np.testing.assert_allclose(joint.range, DESIGN_LIMITS[suffix], atol=1e-9, err_msg=name)
            np.testing.assert_allclose(joint.range, baxter.LIMITS[suffix], atol=1e-9, err_msg=name)
            np.testing.assert_allclose(model.jnt_actfrcrange[joint.id],
                                       [-DESIGN_TORQUE[suffix], DESIGN_TORQUE[suffix]], err_msg=name)
            assert model.jnt_actfrclimited[joint.id]
            # Target rate (the servo's ctrl) cannot exceed the speed limit; target inside limits.
            servo = model.actuator(name)
            np.testing.assert_allclose(servo.ctrlrange, [-DESIGN_SPEED[suffix], DESIGN_SPEED[suffix]])
            np.testing.assert_allclose(servo.actrange, DESIGN_LIMITS[suffix], atol=1e-9)
            assert model.jnt_type[joint.id] == mujoco.mjtJoint.mjJNT_HINGE
            np.testing.assert_allclose(model.jnt_axis[joint.id], [0, 0, 1])


def test_model_has_named_parts_and_menagerie_classes(model: mujoco.MjModel) -> None:
    names = {mujoco.mjtObj.mjOBJ_BODY: ["torso", "head", "right_hand", "left_hand", "table",
                                         "block_a", "block_b"],
             mujoco.mjtObj.mjOBJ_SITE: ["right_hand", "left_hand", "right_ft", "left_ft"],
             mujoco.mjtObj.mjOBJ_CAMERA: ["head_camera", "right_hand_camera", "left_hand_camera",
                                          "overview"],
             mujoco.mjtObj.mjOBJ_SENSOR: ["right_ft_force", "right_ft_torque", "left_ft_force",
                                          "left_ft_torque"],
             mujoco.mjtObj.mjOBJ_KEY: ["home"]}
    for kind, items in names.items():
        for n in items:
            assert mujoco.mj_name2id(model, kind, n) >= 0, n
    assert model.cam_fovy[model.camera("head_camera").id] == pytest.approx(60.0)
    # The F/T sensor sits between W2 and the gripper: its site's body is the hand, child of W2.
    for arm in baxter.ARMS:
        hand = model.site(f"{arm}_ft").bodyid[0]
        assert model.body(hand).name == f"{arm}_hand"
        assert model.body(model.body_parentid[hand]).name == f"{arm}_wrist"
        for finger in ("l", "r"):
            j = model.joint(f"{arm}_gripper_{finger}_finger_joint")
            assert model.jnt_type[j.id] == mujoco.mjtJoint.mjJNT_SLIDE
            np.testing.assert_allclose(j.range, [0.0, 0.04])
    # Visual geoms never collide; arm links never collide with each other.
    visual = model.geom_group == 2
    assert np.all(model.geom_contype[visual] == 0) and np.all(model.geom_conaffinity[visual] == 0)
    assert model.opt.timestep == pytest.approx(0.001)
    assert model.vis.quality.shadowsize == 0


def test_torso_frame_is_base_and_table_is_below_it() -> None:
    sim = Simulator("assembly")
    base = sim.base_in_world
    np.testing.assert_allclose(base.quaternion, [1, 0, 0, 0], atol=1e-12)
    table_top = sim.model.geom("table_top")
    top_world = sim.data.geom_xpos[table_top.id][2] + table_top.size[2]
    assert 0.15 <= base.position[2] - top_world <= 0.2
    # Reported object poses are base-frame: bricks sit on the table, 0.18 m below the torso.
    for name in ("block_a", "block_b"):
        z = sim.object_poses()[name].position[2]
        assert z == pytest.approx(top_world - base.position[2] + 0.0125, abs=1e-3)


def test_reset_randomises_reachable_layout() -> None:
    sim = Simulator("assembly", seed=1)
    first = {n: p.position.copy() for n, p in sim.object_poses().items()}
    sim.reset(seed=2)
    second = sim.object_poses()
    assert np.linalg.norm(second["block_a"].position - first["block_a"]) > 1e-3
    sim.reset(seed=1)
    np.testing.assert_allclose(sim.object_poses()["block_a"].position, first["block_a"], atol=1e-6)
    # Reach of the right arm: S1 to W1 with the arm straight; a top-down grasp puts W1 about
    # W1->W2 + W2->hand + hand->TCP (0.285 m) above the grasp point.
    frames = baxter.forward_kinematics("right", np.zeros(7), all_frames=True)
    s1, reach = frames[1][:3, 3], np.linalg.norm(frames[5][:3, 3] - frames[1][:3, 3])
    for seed in range(20):
        sim.reset(seed=seed)
        poses = sim.object_poses()
        a, b = poses["block_a"].position, poses["block_b"].position
        assert np.linalg.norm(a[:2] - b[:2]) >= 0.12
        for p in (a, b):
            assert 0.58 <= p[0] <= 0.72 and -0.46 <= p[1] <= -0.10
            assert np.linalg.norm(p + [0, 0, 0.285] - s1) < 0.95 * reach
    assert sim.time == 0.0


def test_mocap_and_object_poses_are_in_the_base_frame() -> None:
    sim = Simulator("teach")
    quat = np.array([np.cos(0.3), 0.0, 0.0, np.sin(0.3)])
    sim.set_mocap("puppet_hand_left", [1.5, -0.2, 0.1], quat)
    pose = sim.object_poses()["puppet_hand_left"]
    np.testing.assert_allclose(pose.position, [1.5, -0.2, 0.1], atol=1e-12)
    np.testing.assert_allclose(pose.quaternion, quat, atol=1e-12)
    world = sim.data.mocap_pos[sim.mocap_bodies["puppet_hand_left"]]
    np.testing.assert_allclose(world, np.array([1.5, -0.2, 0.1]) + sim.base_in_world.position)
    for name in ("puppet_head", "puppet_torso", "puppet_shoulder_left", "puppet_shoulder_right",
                 "puppet_elbow_left", "puppet_elbow_right", "puppet_hand_left", "puppet_hand_right",
                 "teacher_block"):
        assert name in sim.mocap_bodies
    # Across the table, about 2 m in front of the head camera.
    head = sim.camera_info("head_camera").position
    torso = sim.object_poses()["puppet_torso"].position
    assert 1.7 < np.linalg.norm((torso - head)[:2]) < 2.3
    with pytest.raises(KeyError):
        sim.set_mocap("nobody", [0, 0, 0])


def test_sim_tools_run_snapshot_and_video(tmp_path) -> None:
    import cv2

    from sim_bridge import sim_tools

    rtf = sim_tools.run("assembly", fast=True, duration=0.3, seed=1)
    # speed-independent: it ran and timed itself; how fast is bench/sim_rtf.py's (wall clock).
    assert np.isfinite(rtf) and rtf > 0
    png = sim_tools.snapshot("grasp", tmp_path / "snap.png", seed=0, width=160, height=120)
    image = cv2.imread(str(png))
    assert image is not None and image.shape == (120, 320, 3)
    mp4 = sim_tools.video("teach", tmp_path / "clip.mp4", duration=0.5, seed=0, fps=10,
                          width=160, height=120)
    cap = cv2.VideoCapture(str(mp4))
    frames = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        frames.append(frame.astype(int))
    cap.release()
    assert len(frames) == 5
    assert np.abs(frames[-1] - frames[0]).mean() > 0.1  # the arms moved


def _mp4_frames(path) -> int:
    import cv2

    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def test_a_filmed_sim_writes_a_frame_per_period_of_sim_time_and_restarts_on_reset(tmp_path) -> None:
    from sim_bridge.sim_tools import FilmedSim

    with Simulator("grasp", seed=0) as sim:
        with pytest.raises(ValueError, match="camera 'nowhere'"):
            FilmedSim(sim, tmp_path / "x.mp4", camera="nowhere")
        filmed = FilmedSim(sim, tmp_path / "film.mp4", fps=20, width=96, height=64)
        filmed.step(7)  # a frame at 0 ms; none due at 1..7 ms
        for _ in range(12):
            filmed.step(33)  # steps that straddle frame times: 0.403 s in all
        assert abs(sim.time - 0.403) < 1e-9 and filmed.frames == 9  # 0, 50, ..., 400 ms
        sim.reset(1)
        filmed.step(120)  # the clock starts again: frames at 0, 50, 100 ms
        filmed.close()
        assert filmed.frames == 12
        assert filmed.gripper_opening("right") == sim.gripper_opening("right")  # the rest is sim's
    assert _mp4_frames(tmp_path / "film.mp4") == 12
