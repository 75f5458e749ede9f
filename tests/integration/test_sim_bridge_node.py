"""The sim_bridge node over real Zenoh: states, cameras and clock out; commands in; bad
commands refused with a Fault while the arm holds; the command watchdog; garbage survived."""

from __future__ import annotations

import asyncio
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from protocol import (
    baxter,  # noqa: E402
    cameras,  # noqa: E402
)
from protocol.arrays import NDArray  # noqa: E402
from protocol.messages import (  # noqa: E402
    Fault,
    GripperCommand,
    JointCommand,
    JointState,
    PuppetState,
)
from services.runtime import Node  # noqa: E402
from sim_bridge.node import SimBridgeConfig, SimBridgeNode, _ScriptedMotion  # noqa: E402
from sim_bridge.robot import MujocoRobot  # noqa: E402
from sim_bridge.sim_tools import scripted_targets  # noqa: E402
from tests.helpers import running, until  # noqa: E402

RIGHT = list(baxter.arm_joint_names("right"))
NEUTRAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])  # the scenes' home keyframe
W, H = SimBridgeConfig.head_width, SimBridgeConfig.head_height  # the head camera's default size


class Probe(Node):
    """Plays the executor: sends commands, watches everything the bridge says."""

    kind = "probe"
    inputs = ("*",)
    outputs = ("*",)

    async def setup(self) -> None:
        k = self.keys
        self.cmd = {arm: self.publisher(k.cmd_joints(arm)) for arm in ("right", "left", "middle")}
        self.grip = self.publisher(k.cmd_gripper("right"))
        self.puppet = self.publisher(k.puppet)
        self.js = self.subscribe(k.joint_states, delivery="latest")
        self.ep = self.subscribe(k.endpoint("right"), delivery="latest")
        self.ep_left = self.subscribe(k.endpoint("left"), delivery="latest")
        self.rgb = self.subscribe(k.camera("head_camera", "rgb"), delivery="latest")
        self.depth = self.subscribe(k.camera("head_camera", "depth"), delivery="latest")
        self.truth = self.subscribe(k.truth, delivery="latest")
        self.clock = self.subscribe(k.clock, delivery="latest")
        self.health_in = self.subscribe(k.health("sim_bridge"), delivery="latest")
        self.faults = self.subscribe(k.fault("sim_bridge"), delivery="fifo")
        self.counts: dict[str, int] = {}
        for expr in (k.joint_states, k.pattern("endpoint"), k.clock):
            self.subscribe_raw(expr, self._count)

    def _count(self, key: str, payload: bytes) -> None:
        self.counts[key] = self.counts.get(key, 0) + 1

    def command(self, q: np.ndarray, arm: str = "right", names: list[str] | None = None,
                key_arm: str | None = None) -> None:
        names = names or list(baxter.arm_joint_names(arm))
        self.cmd[key_arm or arm].put(JointCommand(arm=arm, names=names, positions=NDArray.of(q)))

    async def right_q(self) -> tuple[np.ndarray, JointState]:
        """The newest right-arm joint angles (waits for a state not seen yet)."""
        _, js = await asyncio.wait_for(self.js.get(), 2)
        return js.position.numpy()[:7].copy(), js

    async def after_sim(self, seconds: float) -> tuple[np.ndarray, JointState]:
        """The right-arm joint angles once ``seconds`` of sim time have passed since the next
        joint state (by their stamps): the sim's pace, however slow the machine runs it."""
        q, js = await self.right_q()
        until_ns = js.header.stamp_ns + seconds * 1e9
        while js.header.stamp_ns < until_ns:
            q, js = await self.right_q()
        return q, js

    async def fault(self, timeout: float = 2.0) -> Fault:
        _, f = await asyncio.wait_for(self.faults.get(), timeout)
        return f


async def _refused_and_holds(probe: Probe, send_bad, code: str, *words: str) -> None:
    """Start a long move, send a bad command mid-way: a Fault names the problem and the arm
    stops short of the goal."""
    q0, _ = await probe.right_q()
    goal = q0.copy()
    goal[0] = -1.2 if q0[0] > 0 else 1.2
    probe.command(goal)
    await probe.after_sim(0.2)
    send_bad()
    fault = await probe.fault()
    assert fault.code == code, fault
    for w in words:
        assert w in fault.message, fault.message
    qa, _ = await probe.after_sim(0.6)  # a hold at speed rings ~0.5 s (Simulator.hold)
    qb, _ = await probe.after_sim(0.2)
    assert abs(qb[0] - qa[0]) < 2e-3, "the arm kept moving after the refusal"
    assert abs(qb[0] - goal[0]) > 0.3, "the arm went on to the goal"


async def test_bridge_moves_publishes_refuses_and_holds(bus) -> None:
    bridge = SimBridgeNode(SimBridgeConfig(speed=1.0), bus)
    probe = Probe(bus=bus)
    async with running(bridge, probe):
        # States arrive, stamped with sim time; the arm starts at the home pose.
        q, js = await probe.right_q()
        np.testing.assert_allclose(q, NEUTRAL, atol=2e-3)
        assert js.names[:7] == RIGHT and 0 < js.header.stamp_ns < 30e9

        # States, endpoints and clock keep coming (their 100 Hz at 1.0x is bench/sim_rtf.py's
        # paced check: a wall-clock rate).
        c0 = dict(probe.counts)
        k = probe.keys
        streams = (k.joint_states, k.endpoint("right"), k.endpoint("left"), k.clock)
        assert await until(lambda: all(probe.counts.get(s, 0) - c0.get(s, 0) >= 100
                                       for s in streams), 15), probe.counts

        # The clock: sim time in the stamp (a second of it by now), a real-time factor.
        _, clock = await asyncio.wait_for(probe.clock.get(), 2)
        # speed-independent: a factor it measured; how fast is bench/sim_rtf.py's
        assert clock.header.stamp_ns > 1e9 and clock.real_time_factor > 0

        # Endpoint: hand pose in the base frame matches FK of the measured angles.
        _, ep = await asyncio.wait_for(probe.ep.get(), 2)
        q, _ = await probe.right_q()
        fk = baxter.forward_kinematics("right", q)
        np.testing.assert_allclose(ep.position, fk[:3, 3], atol=5e-3)
        assert ep.header.frame_id == "base" and abs(np.linalg.norm(ep.force)) < 1.0
        assert ep.gripper_opening == pytest.approx(0.088, abs=1e-3)  # open: 8 mm + 2 x 40 mm
        _, left = await asyncio.wait_for(probe.ep_left.get(), 2)
        assert left.arm == "left" and left.position[1] > 0.3  # the robot's left: +y

        # Head camera: size, intrinsics (fovy 60 deg), encodings, a camera pose, sane depth.
        _, rgb = await asyncio.wait_for(probe.rgb.get(), 2)
        _, depth = await asyncio.wait_for(probe.depth.get(), 2)
        want = cameras.intrinsics_from_fovy(60.0, W, H)
        for frame in (rgb, depth):
            assert (frame.width, frame.height) == (W, H)
            assert (frame.fx, frame.fy, frame.cx, frame.cy) == pytest.approx(
                (want.fx, want.fy, want.cx, want.cy))
            assert np.linalg.norm(frame.orientation) == pytest.approx(1.0)
            assert frame.position[2] > 0.5  # on the mast above the torso
        assert rgb.encoding == "rgb8" and depth.encoding == "32FC1"
        # Block A (red) from the truth projects, with the published intrinsics and pose, onto
        # red pixels whose depth is that of the block (its top face: a little nearer).
        _, truth = await asyncio.wait_for(probe.truth.get(), 2)
        block_a = next(o for o in truth.objects if o.name == "block_a")
        uv, z = cameras.project(np.array([block_a.position]), want, np.array(depth.position),
                                np.array(depth.orientation))
        u, v = (int(round(c)) for c in uv[0])
        img = np.frombuffer(rgb.data, np.uint8).reshape(H, W, 3).astype(int)
        assert img[v, u, 0] > img[v, u, 1] + 40 and img[v, u, 0] > img[v, u, 2] + 40, img[v, u]
        d = np.frombuffer(depth.data, "<f4").reshape(H, W)
        assert -0.03 < float(d[v, u]) - float(z[0]) < 0.0, (d[v, u], z)

        # A streamed joint command moves the arm; joint states report it.
        goal = NEUTRAL.copy()
        goal[0], goal[3] = 0.4, 1.0
        for _ in range(40):
            probe.command(goal)
            await asyncio.sleep(0.02)
        q, _ = await probe.after_sim(0.3)
        np.testing.assert_allclose(q, goal, atol=5e-3)

        # The gripper closes (nothing between the pads).
        probe.grip.put(GripperCommand(arm="right", command="close"))
        await probe.after_sim(0.5)
        _, ep = await asyncio.wait_for(probe.ep.get(), 2)
        assert ep.gripper_opening < 0.012

        # Bad commands: refused with a Fault naming the problem; the arm holds.
        bad_names = RIGHT[:6] + ["right_x9"]
        await _refused_and_holds(probe, lambda: probe.command(goal, names=bad_names),
                                 "bad_joint_names", "right_x9", "right_w2")
        beyond = goal.copy()
        beyond[1] = 1.5
        await _refused_and_holds(probe, lambda: probe.command(beyond), "beyond_limits",
                                 "right_s1", "1.5000")
        await _refused_and_holds(probe, lambda: probe.command(goal, arm="left", key_arm="right"),
                                 "wrong_arm", "'left'")
        probe.command(goal, arm="right", key_arm="middle")  # no such arm: nothing to hold
        fault = await probe.fault()
        assert fault.code == "wrong_arm" and "'middle'" in fault.message

        # Garbage on a command key: counted in health, a Fault, the arm holds, node lives on.
        await _refused_and_holds(
            probe, lambda: probe.session.put(probe.keys.cmd_joints("right"), b"\x93garbage"),
            "bad_payload", "undecodable")
        _, health = await asyncio.wait_for(probe.health_in.get(), 3)
        for _ in range(10):  # the first health report built after the garbage came
            if probe.keys.cmd_joints("right") in health.decode_errors:
                break
            _, health = await asyncio.wait_for(probe.health_in.get(), 3)
        assert health.decode_errors.get(probe.keys.cmd_joints("right")) == 1
        # The sim thread's streams are counted too (folded in when health is built).
        k = probe.keys
        for key, least in ((k.joint_states, 100), (k.endpoint("right"), 100), (k.clock, 100),
                           (k.truth, 10), (k.camera("head_camera", "rgb"), 10)):
            assert health.msgs_out.get(key, 0) > least, (key, health.msgs_out)

        # Watchdog: one far goal and then silence; 0.5 s later the moving arm holds.
        q0, js0 = await probe.right_q()
        far = q0.copy()
        far[0] = -1.5 if q0[0] > 0 else 1.5
        probe.command(far)
        fault = await probe.fault(5.0)
        _, js_fault = await probe.right_q()
        assert fault.code == "command_timeout" and "right" in fault.message
        # After the timeout of silence in sim time (the wall time it takes is the machine's).
        silent_s = (js_fault.header.stamp_ns - js0.header.stamp_ns) * 1e-9
        assert silent_s >= bridge.config.command_timeout_s, silent_s
        qa, _ = await probe.after_sim(0.6)
        qb, _ = await probe.after_sim(0.2)
        assert abs(qb[0] - qa[0]) < 2e-3 and abs(qb[0] - far[0]) > 0.2

        assert probe.faults._queue.empty(), "unexpected extra faults"
    assert bridge.stats["holds"] >= 5
    assert bridge.stats["steps"] > 0  # its real-time factor at 1.0x: bench/sim_rtf.py (paced)


async def test_teach_scene_puppet_and_truth_fast(bus) -> None:
    bridge = SimBridgeNode(SimBridgeConfig(scene="teach", fast=True, head_rate_hz=0,
                                           wrist_rate_hz=0, truth_rate_hz=50), bus)
    probe = Probe(bus=bus)
    block = [1.0, 0.1, -0.05]
    hand = [1.05, 0.12, 0.0]
    async with running(bridge, probe):
        probe.puppet.put(PuppetState(names=["HandRight", "head"],
                                     points=NDArray.of(np.array([hand, [1.3, 0.0, 0.5]])),
                                     grasping=True, block_position=block))
        for _ in range(100):
            _, truth = await asyncio.wait_for(probe.truth.get(), 2)
            poses = {o.name: o for o in truth.objects}
            if np.allclose(poses["teacher_block"].position, block, atol=1e-9):
                break
        np.testing.assert_allclose(poses["teacher_block"].position, block, atol=1e-9)
        h = truth.header
        assert (h.frame_id, h.source) == ("base", "sim_bridge") and h.seq > 0 and h.stamp_ns > 0
        np.testing.assert_allclose(poses["puppet_hand_right"].position, hand, atol=1e-9)
        np.testing.assert_allclose(poses["puppet_head"].position, [1.3, 0.0, 0.5], atol=1e-9)
        # As fast as possible, sim time goes on (how far ahead of the wall clock it runs is
        # bench/sim_rtf.py's figure, a wall-clock one).
        for _ in range(500):
            _, js = await asyncio.wait_for(probe.js.get(), 2)
            if js.header.stamp_ns * 1e-9 > 1.5:
                break
        assert js.header.stamp_ns * 1e-9 > 1.5
    assert bridge.stats["steps"] >= 1500


def test_scripted_motion_matches_sim_tools() -> None:
    """The bridge's both-arms scripted motion is sim_tools.scripted_targets, bit for bit."""
    motion = _ScriptedMotion()
    times = np.concatenate([np.arange(0.0, 30.0, 0.01), np.random.default_rng(1).uniform(0, 1e4, 2000)])
    for t in times:
        goals = motion.targets(float(t))
        for i, arm in enumerate(baxter.ARMS):
            np.testing.assert_array_equal(goals[i], scripted_targets(arm, float(t)))


def test_mujoco_robot_agrees_with_simulator() -> None:
    """The bridge's fast state readout equals the Simulator's own methods (moving arms,
    a closed gripper, wrench under motion)."""
    robot = MujocoRobot("assembly")
    robot.connect()
    try:
        sim = robot.sim
        for i in range(200):
            for arm in baxter.ARMS:
                robot.send_joint_targets(arm, scripted_targets(arm, i * 0.01))
            robot.step(10)
        robot.send_gripper("right", "position", 0.03)
        robot.step(100)
        js, ref = robot.read_joints(), sim.joint_state()
        assert js.names == ref.names
        for a, b in ((js.positions, ref.positions), (js.velocities, ref.velocities),
                     (js.efforts, ref.efforts)):
            np.testing.assert_array_equal(a, b)
        for arm, ep in robot.read_endpoints().items():
            pose, wh, wb = sim.hand_pose(arm), sim.wrist_wrench(arm), sim.wrist_wrench(arm, "base")
            np.testing.assert_allclose(ep.position, pose.position, atol=1e-12)
            np.testing.assert_allclose(ep.quaternion, pose.quaternion, atol=1e-12)
            np.testing.assert_allclose(ep.force_hand, wh.force, atol=1e-9)
            np.testing.assert_allclose(ep.torque_hand, wh.torque, atol=1e-9)
            np.testing.assert_allclose(ep.force, wb.force, atol=1e-9)
            np.testing.assert_allclose(ep.torque, wb.torque, atol=1e-9)
            assert abs(np.linalg.norm(wh.force)) > 1e-3  # the arms move: a real test
            assert ep.gripper_opening == pytest.approx(0.008 + 2 * sim.gripper_opening(arm))
        assert robot.read_endpoints()["right"].gripper_opening == pytest.approx(0.03, abs=2e-3)
        truth = robot.truth()
        for name, pose in sim.object_poses().items():
            np.testing.assert_allclose(truth[name][0], pose.position, atol=1e-12)
            np.testing.assert_allclose(truth[name][1], pose.quaternion, atol=1e-12)
    finally:
        robot.disconnect()


def test_mujoco_robot_sensor_noise_on_joints_and_wrench() -> None:
    """With sensor noise on, the bridge's joint angles and wrist wrench scatter around the
    clean values with SensorNoise's standard deviations (the tare stays clean); off, they
    are exact."""
    from sim_bridge.sensors import SensorNoise

    noisy, clean = MujocoRobot("assembly", seed=3, sensor_noise=True), MujocoRobot("assembly")
    noisy.connect()
    clean.connect()
    try:
        nz = SensorNoise()
        np.testing.assert_allclose(noisy._tare, clean._tare, atol=1e-9)
        dq, dw = [], []
        for _ in range(300):  # at rest: the clean readings do not change
            dq.append(noisy.read_joints().positions - clean.read_joints().positions)
            for arm in baxter.ARMS:
                a, b = noisy.read_endpoints()[arm], clean.read_endpoints()[arm]
                dw.append(np.r_[a.force_hand, a.torque_hand] - np.r_[b.force_hand, b.torque_hand])
                # The base-frame wrench is the hand-frame one rotated: same norm.
                assert np.linalg.norm(a.force) == pytest.approx(np.linalg.norm(a.force_hand))
        dq, dw = np.array(dq), np.array(dw)
        n_arm = 2 * len(baxter.JOINT_SUFFIXES)
        assert np.std(dq[:, :n_arm]) == pytest.approx(nz.joint_std, rel=0.1)
        assert np.all(dq[:, n_arm:] == 0)  # fingers: clean
        assert np.std(dw[:, :3]) == pytest.approx(nz.force_std, rel=0.1)
        assert np.std(dw[:, 3:]) == pytest.approx(nz.torque_std, rel=0.1)
        assert abs(np.mean(dw[:, :3])) < 0.05
    finally:
        noisy.disconnect()
        clean.disconnect()
