"""Physics of the MuJoCo Baxter: servo tracking, grasping, brick seating and the wrist sensor.

The arm is driven with a small damped-least-squares IK written here (test helper only; the
real IK lives in services/executor/ik.py)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from protocol import (
    baxter,  # noqa: E402
    cameras,  # noqa: E402
)
from sim_bridge.sim import Simulator  # noqa: E402

SEATED_DZ = 0.025  # A's centre above B's centre when seated: one 25 mm brick body
STUD_H = 0.006
PRESS_STOP_N = 14.0  # the thesis' contact force threshold


class DlsIk:
    """Damped least squares on the gripper TCP site, on a scratch copy of the sim's data."""

    def __init__(self, sim: Simulator) -> None:
        self.sim = sim
        self.data = mujoco.MjData(sim.model)

    def solve(self, arm: str, pos: np.ndarray, rot: np.ndarray, q0: np.ndarray | None = None,
              iters: int = 200) -> np.ndarray:
        sim, m, d = self.sim, self.sim.model, self.data
        sl = sim._arm(arm)
        qadr, vadr = sim._q_adr[sl], sim._v_adr[sl]
        sid = m.site(f"{arm}_gripper").id
        d.qpos[:] = sim.data.qpos
        q = sim.arm_positions(arm) if q0 is None else np.array(q0, dtype=float)
        pw, rw = sim.base_to_world(pos, rot)
        jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for _ in range(iters):
            d.qpos[qadr] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            ep = pw - d.site_xpos[sid]
            er = Rotation.from_matrix(rw @ d.site_xmat[sid].reshape(3, 3).T).as_rotvec()
            if np.linalg.norm(ep) < 1e-5 and np.linalg.norm(er) < 1e-4:
                break
            mujoco.mj_jacSite(m, d, jp, jr, sid)
            jac = np.vstack([jp[:, vadr], jr[:, vadr]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 0.05**2 * np.eye(6), np.concatenate([ep, er]))
            q = np.clip(q + dq, baxter.LOWER, baxter.UPPER)
        assert np.linalg.norm(ep) < 1e-4, f"IK did not converge ({np.linalg.norm(ep) * 1000:.2f} mm)"
        return q


def yaw_of(pose) -> float:
    return float(Rotation.from_quat(pose.quaternion, scalar_first=True).as_euler("xyz")[2])


def top_down(yaw: float) -> np.ndarray:
    """Hand z pointing down, fingers closing along a brick's y axis at ``yaw``."""
    y = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


def move(sim: Simulator, ik: DlsIk, pos, rot, seconds: float, q0=None) -> np.ndarray:
    q = ik.solve("right", np.asarray(pos, dtype=float), rot, q0=q0)
    sim.set_joint_targets("right", q)
    sim.step(int(seconds * 1000))
    return q


# Right arm elbow-up seed for top-down reaches on the table.
SEED_Q = np.array([0.3, -0.6, 0.0, 1.5, 0.0, 0.7, 0.0])


def grasp_block_a(sim: Simulator, ik: DlsIk) -> None:
    """Top-down grasp of A with the palm 2 mm above its studs, then lift 8 cm."""
    a = sim.object_poses()["block_a"]
    rot = top_down(yaw_of(a))
    move(sim, ik, a.position + [0, 0, 0.10], rot, 2.5, q0=SEED_Q)
    # TCP 15 mm below the palm: palm 2 mm above the stud tops (A centre + 18.5 mm).
    move(sim, ik, a.position + [0, 0, 0.0055], rot, 1.0)
    sim.set_gripper("right", "close")
    sim.step(400)


def test_speed_limited_move_is_tracked_within_one_degree() -> None:
    sim = Simulator("assembly")
    start = {arm: sim.arm_positions(arm) for arm in baxter.ARMS}
    # Every joint of both arms at once, far enough to cruise at its speed limit.
    sim.set_joint_targets("right", start["right"] + [1.0, 0.6, 0.8, -0.6, 1.5, -1.0, 2.0])
    sim.set_joint_targets("left", start["left"] + [-1.0, 0.5, -0.8, 0.8, -1.5, 0.8, -2.0])
    vmax = np.tile(baxter.MAX_SPEED, 2)
    worst = np.zeros(14)
    peak_target_speed = np.zeros(14)
    peak_speed = np.zeros(14)
    prev = np.concatenate([sim.joint_targets(a) for a in baxter.ARMS])
    for _ in range(2000):
        sim.step(1)
        target = np.concatenate([sim.joint_targets(a) for a in baxter.ARMS])
        state = sim.joint_state()
        worst = np.maximum(worst, np.abs(state.positions[:14] - target))
        peak_target_speed = np.maximum(peak_target_speed, np.abs(target - prev) / sim.timestep)
        peak_speed = np.maximum(peak_speed, np.abs(state.velocities[:14]))
        prev = target
    # The target really moved at the speed limit, never faster; the joints followed.
    assert np.all(peak_target_speed <= vmax + 1e-6)
    assert peak_target_speed[0] == pytest.approx(2.0, abs=1e-6)
    assert np.all(peak_speed[[0, 7]] > 1.9)
    assert np.degrees(worst.max()) < 1.0, f"tracking error {np.degrees(worst).round(3)} deg"
    goal = np.concatenate([sim.joint_goal(a) for a in baxter.ARMS])
    np.testing.assert_allclose(sim.joint_state().positions[:14], goal, atol=math.radians(0.1))
    assert sim.warnings() == {}


@pytest.mark.parametrize("steps_per_call", [1, 10])
def test_streamed_trajectory_is_followed_without_lag(steps_per_call: int) -> None:
    """Goals streamed at 100 Hz (as the executor sends them) are followed closely, not with
    the lag of a profile that stops at every goal (~0.1-0.4 rad here)."""
    sim = Simulator("assembly")
    q0 = sim.arm_positions("right")
    amp = np.array([0.6, 0.4, 0.5, 0.5, 0.8, 0.3, 1.0])
    omega = np.array([3.0, 3.0, 3.0, 3.0, 4.0, 4.0, 3.5])  # peak speeds 1.2 - 3.5 rad/s

    def trajectory(t: float) -> np.ndarray:
        return q0 + amp * (1.0 - np.cos(omega * t))

    lag, tracking = np.zeros(7), np.zeros(7)
    for i in range(300):
        sim.set_joint_targets("right", trajectory(i * 0.01))
        for _ in range(10 // steps_per_call):
            sim.step(steps_per_call)
            tracking = np.maximum(tracking, np.abs(sim.arm_positions("right") - sim.joint_targets("right")))
        lag = np.maximum(lag, np.abs(sim.joint_targets("right") - trajectory((i + 1) * 0.01)))
    assert np.all(lag < 0.01), f"lag {lag.round(4)} rad"
    assert np.degrees(tracking.max()) < 1.0
    # When the stream stops, the arm settles on the last goal (no run-away feed-forward).
    sim.step(1000)
    np.testing.assert_allclose(sim.arm_positions("right"), sim.joint_goal("right"), atol=1e-4)



def _stream_ramp(sim: Simulator, direction: np.ndarray, v_peak: float, v_end: float) -> np.ndarray:
    """Stream 100 Hz goals on the right arm: up to ``v_peak`` (rad/s, on the leading joint) at
    2 rad/s^2, then down to ``v_end`` at the same rate. Returns the last goal sent."""
    q, v = sim.arm_positions("right"), 0.0
    for target in (v_peak, v_end):
        while abs(v - target) > 1e-9:
            v += float(np.clip(target - v, -0.02, 0.02))
            q = q + direction * v * 0.01
            sim.set_joint_targets("right", q, stamp=sim.time)
            sim.step(10)
    return q


def test_a_stream_cut_while_moving_stops_at_once_without_coming_back() -> None:
    """Goals that stop coming while the arm moves (a cut link) stop it soon, near where it
    then is: once the stream counts as lost it does not return to the last goal it has
    overshot. A stream that slows onto its last goal still ends exactly there."""
    direction = np.array([1.0, 0.5, 0.3, 0.8, 0.2, 0.6, 0.3])
    sim = Simulator("assembly")
    _stream_ramp(sim, direction, 0.47, 0.47)
    t_last, still_after = sim.time, math.inf
    path = []
    for _ in range(60):
        sim.step(10)
        path.append(sim.arm_positions("right"))
        if math.isinf(still_after) and np.abs(sim.joint_state().velocities[:7]).max() < 0.02:
            still_after = sim.time - t_last
    # Returning to the last goal took ~270 ms and came back up to 26 mrad. Now the target
    # heads back only until the stream counts as lost (STREAM_GAP_S), then stops: about
    # 100 ms and 7 mrad at most (on the joints with the lowest acceleration bound).
    assert still_after < 0.16, f"still only {1e3 * still_after:.0f} ms after the last goal"
    came_back = np.max(path, axis=0) - path[-1]
    assert came_back.max() < 0.012, f"the arm came back {1e3 * came_back.round(4)} mrad"

    sim = Simulator("assembly")
    last = _stream_ramp(sim, direction, 0.47, 0.0)
    sim.step(1000)
    np.testing.assert_allclose(sim.arm_positions("right"), last, atol=1e-4)


def test_a_stream_alternating_short_and_long_intervals_does_not_end_between_them() -> None:
    """A follower sending on targets between its regular ticks streams at 10 and 20 ms
    intervals in turn: the goal keeps its speed through every long interval (it would
    stop for 5 ms in each if the end were 1.5 times the last interval only). Once the
    commands stop, the stream ends."""
    sim = Simulator("assembly")
    q = sim.arm_positions("right")
    ended = 0
    for i in range(40):
        q = q + np.array([0.3, 0.2, 0, 0.3, 0, 0, 0]) * (0.01 if i % 2 else 0.02)  # 0.3 rad/s
        sim.set_joint_targets("right", q, stamp=sim.time)
        for _ in range(10 if i % 2 else 20):
            sim.step(1)
            ended += i > 1 and not sim._goal_moving[0]
    assert ended == 0, f"the stream ended {ended} ms between commands"
    sim.step(40)
    assert not sim._goal_moving[0]


def test_bunched_commands_keep_their_stamped_speed() -> None:
    """Commands computed 10 ms apart but arriving in pairs 1 ms apart (a busy controller,
    transport jitter) stream at the speed of their stamps, not at dq over the arrival gap."""
    speed = 0.05  # rad/s: a slow press
    peaks = {}
    for stamped in (True, False):
        sim = Simulator("assembly")
        right = sim._arm_slice["right"]
        q0, t0 = sim.arm_positions("right"), sim.time
        peak = 0.0
        for i in range(40):
            q = q0.copy()
            q[1] += speed * i * 0.01
            sim.set_joint_targets("right", q, stamp=t0 + i * 0.01 if stamped else None)
            peak = max(peak, float(np.max(np.abs(sim._v_goal[right]))))
            sim.step(1 if i % 2 == 0 else 19)
        peaks[stamped] = peak
    assert peaks[True] == pytest.approx(speed, rel=0.05), peaks
    assert peaks[False] > 5 * speed, f"the arrival-time estimate should be spoiled: {peaks}"


def test_goal_is_clamped_and_hold_stops_the_arm() -> None:
    sim = Simulator("assembly")
    sim.set_joint_targets("right", np.full(7, 10.0))
    np.testing.assert_allclose(sim.joint_goal("right"), baxter.UPPER)
    sim.step(150)
    sim.hold("right")
    held = sim.arm_positions("right")
    sim.step(300)
    # It stops within the distance the servo lag allows, and stays there.
    assert np.abs(sim.arm_positions("right") - held).max() < math.radians(1.0)
    np.testing.assert_allclose(sim.joint_goal("right"), held, atol=1e-9)
    with pytest.raises(ValueError):
        sim.set_joint_targets("right", [0.0] * 6)
    with pytest.raises(ValueError):
        sim.set_joint_targets("middle", [0.0] * 7)


def test_wrist_wrench_reads_zero_at_rest_in_any_orientation() -> None:
    sim = Simulator("assembly")
    ik = DlsIk(sim)
    tilts = [top_down(0.3), Rotation.from_euler("y", 40, degrees=True).as_matrix() @ top_down(1.0),
             Rotation.from_euler("x", -60, degrees=True).as_matrix() @ top_down(-0.5)]
    for rot in tilts:
        move(sim, ik, [0.65, -0.3, 0.1], rot, 2.0, q0=SEED_Q)
        for frame in ("hand", "base"):
            w = sim.wrist_wrench("right", frame)
            assert np.linalg.norm(w.force) < 0.1, (frame, w.force)
            assert np.linalg.norm(w.torque) < 0.01, (frame, w.torque)


def test_gripper_grasps_block_a_and_lifts_it_10cm() -> None:
    sim = Simulator("assembly", seed=5)
    ik = DlsIk(sim)
    grasp_block_a(sim, ik)
    a0 = sim.object_poses()["block_a"].position.copy()
    opening = sim.gripper_opening("right")
    assert 0.009 < opening < 0.013  # fingers stopped on the 30 mm wide brick, not closed
    tcp0 = sim.gripper_pose("right").position
    rot = top_down(yaw_of(sim.object_poses()["block_a"]))
    move(sim, ik, tcp0 + [0, 0, 0.10], rot, 2.0)
    sim.step(500)
    a1 = sim.object_poses()["block_a"].position
    assert a1[2] - a0[2] > 0.098, f"lifted only {(a1[2] - a0[2]) * 1000:.1f} mm"
    # Still between the fingers, where it was grasped (no slip).
    np.testing.assert_allclose(a1 - sim.gripper_pose("right").position, a0 - tcp0, atol=0.002)
    # The wrist sensor now carries the brick's weight.
    mass = sim.model.body_subtreemass[sim.model.body("block_a").id]
    assert sim.wrist_wrench("right", "base").force[2] == pytest.approx(-mass * 9.81, abs=0.05)
    assert sim.warnings() == {}


def press_a_on_b(offset: float, seed: int = 0, axis: int = 0) -> tuple[float, float, float, Simulator]:
    """Grasp A, hold it over B (shifted ``offset`` m along B's x or y axis), lower it at 1.5 cm/s
    until the wrist force passes 14 N, hold, release. Returns (A-B height while held, peak
    wrist force, A-B height and the sim after release)."""
    sim = Simulator("assembly", seed=seed)
    ik = DlsIk(sim)
    grasp_block_a(sim, ik)
    a = sim.object_poses()["block_a"]
    move(sim, ik, sim.gripper_pose("right").position + [0, 0, 0.07], top_down(yaw_of(a)), 1.0)
    # Where A sits in the gripper; carry that relation over B.
    g = sim.gripper_pose("right")
    a = sim.object_poses()["block_a"]
    rg, ra = cameras.quat_to_matrix(g.quaternion), cameras.quat_to_matrix(a.quaternion)
    r_rel, p_rel = rg.T @ ra, rg.T @ (a.position - g.position)
    b = sim.object_poses()["block_b"]
    rb = cameras.quat_to_matrix(b.quaternion)
    r_tcp = rb @ r_rel.T

    def tcp_for(height: float) -> np.ndarray:
        return b.position + rb[:, axis] * offset + [0, 0, height] - r_tcp @ p_rel

    q = move(sim, ik, tcp_for(0.045), r_tcp, 2.0)
    peak, height = 0.0, 0.045
    while height > 0.0:
        height -= 0.00015
        q = ik.solve("right", tcp_for(height), r_tcp, q0=q)
        sim.set_joint_targets("right", q)
        sim.step(10)
        fz = sim.wrist_wrench("right", "base").force[2]  # the table pushes up: +z
        peak = max(peak, fz)
        if fz > PRESS_STOP_N:
            break
    sim.hold("right")
    sim.step(200)
    held_dz = sim.object_poses()["block_a"].position[2] - sim.object_poses()["block_b"].position[2]
    sim.set_gripper("right", "open")
    sim.step(500)
    move(sim, ik, sim.gripper_pose("right").position + [0, 0, 0.06], r_tcp, 1.0, q0=q)
    poses = sim.object_poses()
    final_dz = poses["block_a"].position[2] - poses["block_b"].position[2]
    return held_dz, peak, final_dz, sim


def test_aligned_press_seats_a_on_b() -> None:
    held_dz, peak, final_dz, sim = press_a_on_b(0.0)
    assert peak > PRESS_STOP_N
    assert held_dz == pytest.approx(SEATED_DZ, abs=0.001)
    assert final_dz == pytest.approx(SEATED_DZ, abs=0.001)
    poses = sim.object_poses()
    a, b = poses["block_a"], poses["block_b"]
    ra, rb = cameras.quat_to_matrix(a.quaternion), cameras.quat_to_matrix(b.quaternion)
    assert ra[2, 2] > math.cos(math.radians(1.0))  # flat
    # Studs inside the cavity: A's centre over B's within the 1 mm clearance, yaw aligned.
    np.testing.assert_allclose((rb.T @ (a.position - b.position))[:2], 0.0, atol=0.0012)
    assert abs(yaw_of(a) - yaw_of(b)) < math.radians(3.0)
    assert sim.warnings() == {}


@pytest.mark.parametrize("axis", [0, 1], ids=["along_x", "along_y"])
def test_press_5mm_off_does_not_seat(axis: int) -> None:
    held_dz, peak, final_dz, sim = press_a_on_b(0.005, axis=axis)
    assert peak > PRESS_STOP_N  # the force guard tripped on the stud tops
    assert held_dz > SEATED_DZ + 0.8 * STUD_H  # resting on B's studs, not over them
    # Released, it is not seated: it stays perched (or slides off B altogether).
    assert abs(final_dz - SEATED_DZ) > 0.0015
    assert sim.warnings() == {}


def test_eval_layout_keeps_the_issue_ranges_and_noise_is_seeded() -> None:
    from sim_bridge.scene import EVAL_RANGES, named_layout
    from sim_bridge.sensors import SensorNoise

    sim = Simulator("assembly")
    sim.layout = named_layout("eval", list(sim.free_objects))
    nominal = {"block_a": (0.68, -0.20, 0.25), "block_b": (0.67, -0.37, 0.10)}
    for seed in range(20):
        sim.reset(seed)
        poses = sim.object_poses()
        for name, (x0, y0, half) in nominal.items():
            p = poses[name].position
            (xl, xh), (yl, yh), _ = EVAL_RANGES[name]
            assert xl <= p[0] <= xh and yl <= p[1] <= yh, (seed, name, p)
            assert abs(p[0] - x0) <= half and abs(p[1] - y0) <= half
        assert np.linalg.norm(poses["block_a"].position[:2] - poses["block_b"].position[:2]) >= 0.12
    with pytest.raises(ValueError, match="layout must be one of"):
        named_layout("everywhere", ["block_a"])

    clean = sim.wrist_wrench("right").force
    sim.set_sensor_noise(SensorNoise(), seed=1)
    forces = np.array([sim.wrist_wrench("right").force for _ in range(400)])
    assert 0.12 < float((forces - clean).std()) < 0.18
    rgb1, z1 = sim.render("head_camera", 80, 60, depth=True)
    sim.set_sensor_noise(None)
    rgb0, z0 = sim.render("head_camera", 80, 60, depth=True)
    dz = (z1 - z0)[z0 < 3.0]
    sigma = 0.0012 + 0.0019 * (z0[z0 < 3.0] - 0.4) ** 2
    assert 0.8 < float(np.std(dz / sigma)) < 1.2
    assert 1.0 < float(np.std(rgb1.astype(float) - rgb0)) < 3.0
    sim.close()


def test_wrist_readings_are_the_chunk_mean_from_mujoco_history() -> None:
    """A 10-step chunk reports each wrist sensor's mean over its steps from MuJoCo's sensor
    history, the same as summing step by step (the path a partial chunk takes): both through
    the strided views of the history (the models' layout) and through the gather that any
    other layout would take."""
    fast, gather, slow = Simulator("assembly"), Simulator("assembly"), Simulator("assembly")
    assert fast._wrist.hist_n == 10 and fast._wrist.mean_views is not None
    gather._wrist.mean_views = None  # the index gather
    slow._wrist.hist_n = 0  # no history: the per-step loop
    q = np.array([0.3, -0.6, 0.2, 1.2, 0.0, 0.9, 0.0])
    for sim in (fast, gather, slow):
        sim.set_joint_targets("right", q)
    readings = []
    for _ in range(60):  # the arm accelerates and swings: the readings change every step
        for sim in (fast, gather, slow):
            sim.step(10)
        readings.append(np.abs(fast.wrist_wrench("right").force).max())
        for arm in baxter.ARMS:
            b = slow.wrist_wrench(arm)
            for a in (fast.wrist_wrench(arm), gather.wrist_wrench(arm)):
                np.testing.assert_allclose(a.force, b.force, atol=1e-9)
                np.testing.assert_allclose(a.torque, b.torque, atol=1e-9)
    assert max(readings) > 0.5  # the comparison saw real forces, not zeros
