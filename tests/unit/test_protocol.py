"""Codec round trips for every message type, schemas, key building and bad payloads."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol import codec
from protocol import messages as m
from protocol.arrays import NDArray
from protocol.keys import SPECS, Keys, UnknownKeyError

finite = st.floats(-1e6, 1e6, allow_nan=False)
names = st.text(st.characters(whitelist_categories=("Ll", "Nd")), min_size=1, max_size=8)
headers = st.builds(m.Header, stamp_ns=st.integers(0, 2**62), frame_id=names,
                    seq=st.integers(0, 2**31), source=names)


def arrays(shape: tuple[int, ...], dtype: str = "<f8") -> st.SearchStrategy[NDArray]:
    n = int(np.prod(shape))
    return st.lists(finite, min_size=n, max_size=n).map(
        lambda v: NDArray.of(np.array(v, dtype=dtype).reshape(shape)))


def vec(n: int) -> st.SearchStrategy[list[float]]:
    return st.lists(finite, min_size=n, max_size=n)


@st.composite
def joint_state(draw):
    n = draw(st.integers(1, 14))
    return m.JointState(header=draw(headers), names=[f"j{i}" for i in range(n)],
                        position=draw(arrays((n,))), velocity=draw(arrays((n,))),
                        effort=draw(arrays((n,))))


@st.composite
def camera_frame(draw):
    w, h = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    enc = draw(st.sampled_from(["rgb8", "32FC1", "mono8"]))
    bpp = m.CameraFrame.BYTES_PER_PIXEL[enc]
    return m.CameraFrame(header=draw(headers), camera="head_camera", width=w, height=h,
                         encoding=enc, step=w * bpp,
                         data=draw(st.binary(min_size=w * h * bpp, max_size=w * h * bpp)),
                         fx=draw(finite), fy=draw(finite), cx=draw(finite), cy=draw(finite),
                         position=draw(vec(3)), orientation=draw(vec(4)))


@st.composite
def skill_model(draw):
    k, d = draw(st.integers(1, 4)), draw(st.integers(1, 4))
    return m.SkillModel(header=draw(headers), skill="s", variables=[f"v{i}" for i in range(d)],
                        priors=draw(arrays((k,))), means=draw(arrays((k, d))),
                        covariances=draw(arrays((k, d, d))), n_states=k,
                        fit=m.FitReport(log_likelihood=draw(finite), n_iter=3, converged=True,
                                        bic=draw(finite)), demo_ids=["a", "b"])


@st.composite
def demonstration(draw):
    t, n = draw(st.integers(1, 6)), draw(st.integers(1, 7))
    return m.Demonstration(header=draw(headers), demo_id="d1", skill="s", arm="right",
                           joint_names=[f"j{i}" for i in range(n)], times=draw(arrays((t,))),
                           positions=draw(arrays((t, n))),
                           hand_track=draw(st.none() | arrays((t, 3))),
                           lineage=m.Lineage(source="teacher", segmentation={"d": 0.1}))


@st.composite
def skill_range(draw):
    lows = draw(vec(3))
    spreads = draw(st.lists(st.floats(0.0, 6.0), min_size=3, max_size=3))
    (d0, a0, h0), (dd, da, dh) = lows, spreads
    return m.SkillRange(n_demos=draw(st.integers(1, 50)), distance_min_m=d0,
                        distance_max_m=d0 + dd, direction_min_rad=a0, direction_max_rad=a0 + da,
                        height_min_m=h0, height_max_m=h0 + dh)


@st.composite
def trajectory(draw):
    t, n = draw(st.integers(1, 5)), draw(st.integers(1, 4))
    return m.Trajectory(header=draw(headers), skill="s", arm="left",
                        joint_names=[f"j{i}" for i in range(n)], times=draw(arrays((t,))),
                        means=draw(arrays((t, n))),
                        covariances=draw(st.none() | arrays((t, n, n))),
                        demo_range=draw(st.none() | skill_range()))


@st.composite
def skill_reproduction(draw):
    if draw(st.booleans()):
        return m.SkillReproduction(header=draw(headers), skill="s", ok=True,
                                   path=draw(trajectory()),
                                   layout=draw(st.dictionaries(names, finite, max_size=3)))
    return m.SkillReproduction(header=draw(headers), skill="s", ok=False,
                               reason=draw(st.text(min_size=1)))


STRATEGIES: dict[type, st.SearchStrategy] = {
    m.SkeletonFrame: st.builds(m.SkeletonFrame, header=headers, positions=arrays((25, 3)),
                               states=st.lists(st.integers(0, 2), min_size=25, max_size=25).map(
                                   lambda s: NDArray.of(np.array(s, dtype=np.uint8)))),
    m.JointState: joint_state(),
    m.EndpointState: st.builds(m.EndpointState, header=headers, arm=st.just("right"),
                               position=vec(3), orientation=vec(4), force=vec(3), torque=vec(3),
                               force_hand=vec(3), gripper_opening=finite),
    m.CameraFrame: camera_frame(),
    m.ObjectDetections: st.builds(m.ObjectDetections, header=headers, camera=names, objects=st.lists(
        st.builds(m.ObjectDetection, label=names, position=vec(3), pixel=vec(2), yaw=finite,
                  area_px=finite, confidence=finite), max_size=3)),
    m.JointCommand: st.integers(1, 7).flatmap(lambda n: st.builds(
        m.JointCommand, header=headers, arm=st.just("right"), names=st.just([f"j{i}" for i in range(n)]),
        positions=arrays((n,)), velocities=st.none() | arrays((n,)))),
    m.GripperCommand: st.builds(m.GripperCommand, header=headers, arm=st.just("left"),
                                command=st.sampled_from(["open", "close", "position"]),
                                position=finite, max_force=finite),
    m.Fault: st.builds(m.Fault, header=headers, node=names, code=names, message=st.text(), key=names),
    m.Clock: st.builds(m.Clock, header=headers, real_time_factor=finite),
    m.PuppetState: st.integers(1, 5).flatmap(lambda n: st.builds(
        m.PuppetState, header=headers, names=st.just([f"p{i}" for i in range(n)]),
        points=arrays((n, 3)), grasping=st.booleans(), block_position=st.none() | vec(3))),
    m.SimTruth: st.builds(m.SimTruth, header=headers, objects=st.lists(st.builds(
        m.ObjectPose, name=names, position=vec(3), orientation=vec(4)), max_size=3)),
    m.MappedJoints: st.builds(m.MappedJoints, header=headers, arm=st.just("right"),
                              names=st.just(["a", "b", "c", "d"]), positions=arrays((4,)),
                              hand_position=st.none() | vec(3))
    | st.builds(m.MappedJoints, header=headers, arm=st.just("right"), names=st.just([]),
                positions=arrays((0,)), ok=st.just(False), reason=st.text(min_size=1),
                hand_position=st.none() | vec(3)),
    m.SegmentEvent: st.builds(m.SegmentEvent, header=headers,
                              event=st.sampled_from(["start", "end", "abort"]), demo_id=names,
                              reason=st.text(), start_stamp_ns=st.integers(0, 2**62),
                              end_stamp_ns=st.integers(0, 2**62),
                              thresholds=st.dictionaries(names, finite, max_size=3)),
    m.Demonstration: demonstration(),
    m.DemoVerdict: st.builds(m.DemoVerdict, header=headers, demo_id=names, skill=names,
                             arm=st.just("left"), accepted=st.booleans(),
                             reasons=st.lists(st.text(), max_size=3),
                             figures=st.dictionaries(names, finite, max_size=3),
                             notes=st.lists(st.text(), max_size=2), stored_as=names),
    m.SkillModel: skill_model(),
    m.Trajectory: trajectory(),
    m.SkillReproduction: skill_reproduction(),
    m.TaskCommand: st.builds(m.TaskCommand, header=headers, command=st.sampled_from(
        ["teach", "learn", "reproduce", "pause", "resume", "abort", "reset"]), skill=names,
        args=st.dictionaries(names, st.text(), max_size=2)),
    m.TaskStatus: st.builds(m.TaskStatus, header=headers, state=names, previous=names,
                            trigger=names, cause=st.text(), progress=finite),
    m.ExecutorGoal: st.builds(m.ExecutorGoal, header=headers, goal_id=names,
                              action=st.sampled_from(["approach", "insert", "follow"]),
                              params=st.dictionaries(names, finite, max_size=4), timeout_s=finite),
    m.ExecutorResult: st.builds(m.ExecutorResult, header=headers, goal_id=names, action=names,
                                success=st.booleans(), cause=st.text(),
                                detail=st.dictionaries(names, finite, max_size=3)),
    m.Health: st.builds(m.Health, header=headers, node=names, pid=st.integers(0, 2**20),
                        uptime_s=finite, msgs_in=st.dictionaries(names, st.integers(0, 10**9)),
                        decode_errors=st.dictionaries(names, st.integers(0, 10**9)),
                        last_error=st.text()),
    m.NodeInfo: st.builds(m.NodeInfo, header=headers, node=names, kind=names,
                          pid=st.integers(0, 2**22), host=names, started_ns=st.integers(0, 2**62),
                          inputs=st.lists(names, max_size=3), outputs=st.lists(names, max_size=3),
                          config_json=st.dictionaries(names, finite, max_size=3).map(json.dumps)),
}


def test_every_type_has_a_strategy() -> None:
    assert set(STRATEGIES) == set(m.MESSAGE_TYPES.values())


@pytest.mark.parametrize("cls", list(STRATEGIES), ids=lambda c: c.__name__)
def test_round_trip(cls: type) -> None:
    @settings(max_examples=40, suppress_health_check=[HealthCheck.too_slow], deadline=None)
    @given(STRATEGIES[cls])
    def check(msg: m.Message) -> None:
        assert codec.decode(codec.encode(msg), cls, "k") == msg
        assert codec.from_json(codec.to_json(msg), cls, "k") == msg

    check()


@pytest.mark.parametrize("cls", list(m.MESSAGE_TYPES.values()), ids=lambda c: c.__name__)
def test_schema_export(cls: type) -> None:
    schema = codec.json_schema(cls)
    text = json.dumps(schema)
    assert schema["title"] == cls.__name__
    assert "header" in schema["$defs"][cls.__name__]["properties"]
    assert "schema_version" in text
    if "NDArray" in schema["$defs"]:
        assert "values" in schema["$defs"]["NDArray"]["properties"]


def _skeleton() -> m.SkeletonFrame:
    return m.SkeletonFrame(positions=NDArray.of(np.zeros((25, 3))),
                           states=NDArray.of(np.full(25, 2, np.uint8)))


def test_decode_error_names_key_type_and_field() -> None:
    raw = msgspec.msgpack.decode(codec.encode(_skeleton()))
    raw["positions"]["shape"] = [25, 2]
    with pytest.raises(codec.DecodeError) as err:
        codec.decode(msgspec.msgpack.encode(raw), m.SkeletonFrame, "lfd/baxter/sensors/skeleton/raw")
    assert err.value.key == "lfd/baxter/sensors/skeleton/raw"
    assert err.value.type_name == "SkeletonFrame"
    assert err.value.field == "positions"
    assert "needs 400 bytes" in str(err.value)


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"not msgpack at all", b"\x93\x01\x02\x03",
                                     msgspec.msgpack.encode({"command": 5})])
def test_garbage_raises_decode_error(payload: bytes) -> None:
    with pytest.raises(codec.DecodeError):
        codec.decode(payload, m.TaskCommand, "k")


def test_nan_refused_in_commands_but_allowed_for_lost_joints() -> None:
    with pytest.raises(ValueError, match="NaN"):
        m.JointCommand(arm="right", names=["a"], positions=NDArray.of([math.nan]))
    pos = np.zeros((25, 3))
    pos[3] = np.nan
    states = np.full(25, 2, np.uint8)
    states[3] = 0
    m.SkeletonFrame(positions=NDArray.of(pos), states=NDArray.of(states))  # lost joint: fine
    states[3] = 2
    with pytest.raises(ValueError, match="NaN"):
        m.SkeletonFrame(positions=NDArray.of(pos), states=NDArray.of(states))


def test_missing_field_and_newer_schema_refused() -> None:
    with pytest.raises(codec.DecodeError, match="missing required field `command`"):
        codec.decode(msgspec.msgpack.encode({"skill": "x"}), m.TaskCommand, "k")
    newer = msgspec.msgpack.encode({"command": "teach", "schema_version": 99})
    with pytest.raises(codec.DecodeError, match="newer"):
        codec.decode(newer, m.TaskCommand, "k")


def test_hostile_array_sizes_refused() -> None:
    with pytest.raises(ValueError, match="dtype"):
        NDArray(data=b"1234", shape=[1], dtype="object")
    with pytest.raises(ValueError, match="bytes"):
        NDArray(data=b"1234", shape=[10**6, 10**6], dtype="<f8")


def test_keys_build_and_parse() -> None:
    k = Keys()
    assert k.cmd_joints("right") == "lfd/baxter/cmd/right/joints"
    assert k.camera("head_camera", "depth") == "lfd/baxter/sensors/camera/head_camera/depth"
    assert Keys("r2").skeleton_raw == "lfd/r2/sensors/skeleton/raw"
    assert k.pattern("camera_rgb") == "lfd/baxter/sensors/camera/*/rgb"
    spec, params = k.parse("lfd/baxter/learner/demos/demo-7")
    assert spec.type is m.Demonstration and params == {"demo_id": "demo-7"}
    assert k.type_of("lfd/baxter/task/cmd") is m.TaskCommand
    with pytest.raises(UnknownKeyError):
        k.parse("lfd/baxter/no/such/key")
    with pytest.raises(UnknownKeyError):
        k.parse("lfd/other/task/cmd")
    with pytest.raises(ValueError):
        k.cmd_joints("ri/ght")
    with pytest.raises(ValueError):
        Keys("bad robot")


def test_keys_with_open_ended_parts_are_counted_per_template() -> None:
    from services.runtime import Counters

    k = Keys()
    assert k.counted(k.cmd_joints("left")) == k.cmd_joints("left")  # arms, cameras: as is
    assert k.counted(k.camera("head_camera", "rgb")) == k.camera("head_camera", "rgb")
    assert k.counted(k.demo("demo-7")) == "lfd/baxter/learner/demos/*"
    assert k.counted(k.build("health", node="x")) == "lfd/baxter/health/*"
    assert k.counted(k.model("assembly")) == "lfd/baxter/learner/models/*"
    assert k.counted("lfd/baxter/no/such/key") == k.everything
    # A node that sees thousands of demonstrations (or made-up keys) keeps one entry each.
    c = Counters(k.counted)
    for i in range(3000):
        c.incoming(k.demo(f"demo-{i}"))
        c.outgoing(k.demo(f"demo-{i}"))
        c.bad_payload(f"lfd/baxter/junk/{i}", "not a key")
    c.incoming(k.task_cmd)
    assert c.msgs_in == {"lfd/baxter/learner/demos/*": 3000, k.task_cmd: 1}
    assert c.msgs_out == {"lfd/baxter/learner/demos/*": 3000}
    assert c.decode_errors == {k.everything: 3000}
    assert len(c._logged_keys) == 1


def test_every_template_parses_back() -> None:
    k = Keys()
    for spec in SPECS:
        params = {name: "x1" for name in spec.regex.groupindex}
        assert k.parse(k.build(spec.name, **params))[0] is spec


# --------------------------------------------------------------------------- zero-copy binary fields

def _frame(data: bytes) -> m.CameraFrame:
    return m.CameraFrame(camera="head_camera", width=len(data), height=1, encoding="mono8",
                         step=len(data), data=data, fx=1.0, fy=1.0, cx=0.0, cy=0.0)


def test_decoded_binary_fields_view_the_payload_and_act_like_bytes() -> None:
    data = bytes(range(256)) * 4
    payload = codec.encode(_frame(data))
    frame = codec.decode(payload, m.CameraFrame, "k")
    # No copy: a read-only view into the payload, which it keeps alive.
    assert isinstance(frame.data, memoryview) and frame.data.readonly
    assert frame.data.obj is payload
    assert frame.data == data and bytes(frame.data) == data and len(frame.data) == len(data)
    assert np.array_equal(np.frombuffer(frame.data, np.uint8), np.frombuffer(data, np.uint8))
    assert frame == _frame(data)
    skel = _skeleton()
    back = codec.decode(codec.encode(skel), m.SkeletonFrame, "k")
    assert isinstance(back.positions.data, memoryview)
    assert back == skel and hash(frame.data) == hash(data)
    assert not back.positions.numpy().flags.writeable  # as with bytes: read-only
    # Re-encoding a decoded message and its JSON forms are unchanged.
    assert codec.encode(frame) == payload
    assert codec.to_json(frame) == codec.to_json(_frame(data))
    assert codec.from_json(codec.to_json(frame), m.CameraFrame) == frame


def test_decode_from_a_mutable_buffer_copies_it() -> None:
    buf = bytearray(codec.encode(_frame(b"\x01" * 64)))
    views = [codec.decode(buf, m.CameraFrame), codec.decode(memoryview(buf), m.CameraFrame)]
    buf[-80:] = b"\x00" * 80  # the owner reuses its buffer ...
    for frame in views:  # ... the messages must not change with it
        assert bytes(frame.data) == b"\x01" * 64


def test_encode_into_matches_encode_and_keeps_its_allocation() -> None:
    big, small = _frame(bytes(300_000)), m.TaskCommand(command="teach")
    buf = bytearray()
    codec.encode_into(big, buf)
    assert bytes(buf) == codec.encode(big)
    codec.encode_into(small, buf)
    assert bytes(buf) == codec.encode(small)


def test_array_sizes_count_bytes_not_items() -> None:
    a = np.arange(6.0)
    assert NDArray(memoryview(a), [6], "<f8").numpy().tolist() == a.tolist()
    with pytest.raises(ValueError, match="needs 48 bytes"):
        NDArray(memoryview(a)[:3], [6], "<f8")
    with pytest.raises(ValueError, match="bytes, expected"):
        m.CameraFrame(camera="c", width=2, height=1, encoding="32FC1", step=8,
                      data=memoryview(np.zeros(1, "<f4")), fx=1, fy=1, cx=0, cy=0)


@pytest.mark.parametrize("shape", [[2**32, 2**32], [2**64 - 1], [2**62, 4], [2**31] * 8, [1] * 33])
def test_overflowing_shapes_refused(shape: list[int]) -> None:
    payload = msgspec.msgpack.encode({"data": b"", "shape": shape, "dtype": "<f8"})
    with pytest.raises(msgspec.ValidationError):
        msgspec.msgpack.decode(payload, type=NDArray)


def test_binary_fields_schema_is_base64_string() -> None:
    props = codec.json_schema(m.CameraFrame)["$defs"]["CameraFrame"]["properties"]
    assert props["data"] == {"type": "string", "contentEncoding": "base64"}


@pytest.mark.parametrize("values", [(1.0, 2), [math.nan], (math.inf,), [[1.0, 2.0], [3.0, math.nan]],
                                    [np.float32(1)], [np.float64("nan")], (), (True,),
                                    np.array([1.0, np.nan]), ["1.5"]])
def test_is_finite_fast_path_agrees_with_numpy(values) -> None:
    from protocol.arrays import is_finite

    assert is_finite(values) == bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


@pytest.mark.parametrize("dtype", ["<f8", "<f4", ">f8", "<i4", "|u1"])
@pytest.mark.parametrize("size", [1, 7, 75, 256, 257, 5000])
@pytest.mark.parametrize("bad", [None, math.nan, math.inf, -math.inf, "huge"])
def test_all_finite_agrees_with_numpy(dtype: str, size: int, bad) -> None:
    """The summing fast path (small float arrays) and numpy's exact check (large ones, or a
    sum that overflowed) give numpy's answer, decoded or built."""
    a = np.linspace(-1.0, 1.0, size)
    if dtype[1] == "f":
        if bad == "huge":  # finite values whose sum overflows: must still count as finite
            a[:] = np.finfo(np.dtype(dtype)).max
        elif bad is not None:
            a[size // 2] = bad
    a = a.astype(dtype)
    arr = NDArray.of(a)
    want = bool(np.isfinite(a).all())
    assert arr.all_finite() is want
    view = msgspec.msgpack.decode(msgspec.msgpack.encode(arr), type=NDArray)
    assert isinstance(view.data, memoryview) and view.all_finite() is want
    if dtype[1] == "f":  # the ndarray checks of the hot paths: exact, and never a false "finite"
        from protocol.arrays import finite_array, surely_finite

        with np.errstate(over="ignore"):  # pytest resets the module's warning filter
            assert finite_array(a) is want
            assert not surely_finite(a) or want


def test_skeleton_states_checked_whatever_their_dtype() -> None:
    pos = NDArray.of(np.zeros((25, 3)))
    for dtype in (np.uint8, np.int32):
        states = np.full(25, 2, dtype)
        m.SkeletonFrame(positions=pos, states=NDArray.of(states))
        states[4] = 3
        with pytest.raises(ValueError, match="states must be 0, 1 or 2"):
            m.SkeletonFrame(positions=pos, states=NDArray.of(states))
    with pytest.raises(ValueError, match="states must be 0, 1 or 2"):
        m.SkeletonFrame(positions=pos, states=NDArray.of(np.full(25, -1, np.int8)))


def test_a_trajectory_refuses_a_negative_or_nan_demonstrated_clearance() -> None:
    args = dict(skill="s", arm="right", joint_names=["a"], times=NDArray.of([0.0, 1.0]),
                means=NDArray.of(np.zeros((2, 1))))
    assert m.Trajectory(**args, demo_clearance_m=0.03).demo_clearance_m == 0.03
    for bad in (-0.01, math.nan):
        with pytest.raises(ValueError, match="demo_clearance_m"):
            m.Trajectory(**args, demo_clearance_m=bad)
