"""Hostile payloads (issue #7 e): the real nodes, each its own `lfd run` process on one
loopback bus, get LFD_HOSTILE_S seconds (60 in CI) of hostile payloads on every key they
subscribe to (keys from deploy/wiring.toml, built by protocol/keys.py): random bytes,
truncated msgpack of valid messages, other message types, non-map msgpack, valid msgpack with
wrong field types, newer schema versions, NDArray headers claiming giant shapes, msgpack
length headers claiming 4 G elements, deep nesting, NaN and inf in float fields and 50 MB
payloads. Afterwards every node must still run (same pid, token present, health coming, still
processing real traffic), count decode errors under each key it subscribes, and refuse a
NaN command with a Fault while still publishing finite joint states. Hostile payloads that
happen to decode (another message type whose fields fit) are sent too and listed."""

from __future__ import annotations

import math
import os
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from protocol import baxter, codec
from protocol import messages as m
from protocol.arrays import NDArray
from protocol.keys import SPECS
from services.executor.node import ExecutorConfig
from services.perception.node import PerceptionConfig
from services.runtime import BusConfig, free_port
from statemachine.node import SequencerConfig
from tests.reliability.conftest import (
    KEYS,
    Fleet,
    Probe,
    Seen,
    concrete_key,
    wait_for,
    wiring_inputs,
)

HOSTILE_S = float(os.environ.get("LFD_HOSTILE_S", "60"))
ARM = ExecutorConfig().arm
# Key parameters as the nodes' default configs use them (so the payloads reach them).
PARAMS = {"arm": ARM, "cam": PerceptionConfig().camera, "skill": SequencerConfig().skill,
          "node": SequencerConfig().learner_node, "demo_id": "hostile"}
RECORDER_ONLY = {**PARAMS, "node": "hostile"}  # keys only the recorder reads
NODE_ARGS: dict[str, list[str]] = {
    "sim_bridge": ["--scene", "teach", "--head-rate-hz", "5", "--head-width", "160",
                   "--head-height", "120", "--wrist-rate-hz", "0", "--truth-rate-hz", "2"],
    "teacher": ["--demos", "0", "--clock-wait-s", "5"],
    "smoother": [], "mapper": [], "perception": [], "executor": [],
    "learner": ["--data-dir", "{tmp}/data"], "sequencer": [],
    "recorder": ["--output", "{tmp}/hostile.mcap"],
}
NODES = tuple(NODE_ARGS)
HUGE = bytes(50 * 2**20)  # 50 MB
_enc = msgspec.msgpack.Encoder()


# --------------------------------------------------------------------------- keys

# Keys a node reads only as replies to its own queries: a put reaches no subscriber there,
# so the storm cannot test them; hostile replies are tested in
# tests/integration/test_learner_tp.py (test_hostile_reproduce_replies_are_counted...).
QUERIED_ONLY = {"executor": {"reproduce"}}


def node_keys() -> dict[str, list[str]]:
    """The concrete keys each node reads; the recorder (``**``) reads every typed key."""
    out = {n: sorted({concrete_key(s, PARAMS) for s in wiring_inputs(n)
                      if s.type is not None and s.name not in QUERIED_ONLY.get(n, set())})
           for n in NODES if n != "recorder"}
    everything = {k for keys in out.values() for k in keys}
    covered = {KEYS.parse(k)[0].name for k in everything}
    everything |= {concrete_key(s, RECORDER_ONLY) for s in SPECS
                   if s.type is not None and s.name not in covered}
    out["recorder"] = sorted(everything)
    return out


# --------------------------------------------------------------------------- samples

def _f(*shape: int) -> NDArray:
    return NDArray.of(np.zeros(shape))


def samples() -> dict[type[m.Message], m.Message]:
    """A harmless valid message of every type: the base the hostile variants are made from."""
    names = list(baxter.arm_joint_names(ARM))
    n = len(names)
    return {t: msg for msg in (
        m.SkeletonFrame(positions=_f(25, 3), states=NDArray.of(np.full(25, 2, np.uint8)), body_id=9),
        m.JointState(names=names, position=_f(n), velocity=_f(n), effort=_f(n)),
        m.EndpointState(arm=ARM, position=[0.5, 0.0, 0.2], orientation=[1.0, 0.0, 0.0, 0.0]),
        m.CameraFrame(camera=PARAMS["cam"], width=4, height=2, encoding="rgb8", step=12,
                      data=bytes(24), fx=1.0, fy=1.0, cx=2.0, cy=1.0),
        m.ObjectDetections(camera=PARAMS["cam"], objects=[
            m.ObjectDetection(label="hostile", position=[0.5, 0.0, 0.0])]),
        m.JointCommand(arm=ARM, names=names, positions=_f(n)),
        m.GripperCommand(arm=ARM, command="position", position=0.02),
        m.Fault(node="hostile", code="hostile", message="hostile"),
        m.Clock(real_time_factor=1.0),
        m.PuppetState(names=["head"], points=_f(1, 3)),
        m.SimTruth(objects=[m.ObjectPose(name="hostile", position=[0.0, 0.0, 0.0],
                                         orientation=[1.0, 0.0, 0.0, 0.0])]),
        m.MappedJoints(arm=ARM, names=names, positions=_f(n)),
        m.SegmentEvent(event="abort", demo_id="hostile", thresholds={"x": 0.1}),
        m.Demonstration(demo_id="hostile", skill="hostile", arm=ARM, joint_names=names,
                        times=_f(3), positions=_f(3, n)),
        m.SkillModel(skill="hostile", variables=["t", "q"], priors=_f(2), means=_f(2, 2),
                     covariances=_f(2, 2, 2), n_states=2),
        m.Trajectory(skill="hostile", arm=ARM, joint_names=names, times=_f(3), means=_f(3, n)),
        m.SkillReproduction(skill="hostile", ok=True, path=m.Trajectory(
            skill="hostile", arm=ARM, joint_names=list(m.HAND_PATH_NAMES), times=_f(3),
            means=_f(3, 3)), layout={"grasp_x": 0.5}),
        m.TaskCommand(command="pause", skill="hostile"),
        m.TaskStatus(state="hostile", progress=0.5),
        m.ExecutorGoal(goal_id="hostile", action="hold", arm="hostile", params={"x": 0.1}),
        m.ExecutorResult(goal_id="hostile", action="hold", success=False, detail={"x": 1.0}),
        m.Health(node="hostile", uptime_s=1.0),
        m.NodeInfo(node="hostile", kind="hostile", config_json="{}"),
        m.DemoVerdict(demo_id="hostile", skill="hostile", arm=ARM, accepted=False,
                      reasons=["hostile"], figures={"x": 1.0}),
    ) for t in [type(msg)]}


def _builtins(msg: m.Message) -> dict[str, Any]:
    return msgspec.to_builtins(msg, builtin_types=(bytes,))


def _is_array(v: Any) -> bool:
    return isinstance(v, dict) and set(v) == {"data", "shape", "dtype"}


def _floats(obj: Any, value: float) -> tuple[Any, int]:
    """``obj`` with every float (and every float NDArray element) set to ``value``."""
    if _is_array(obj) and obj["dtype"] in ("<f8", "<f4"):
        arr = np.full(obj["shape"], value, dtype=np.dtype(obj["dtype"]))
        return {**obj, "data": arr.tobytes()}, arr.size
    if isinstance(obj, dict):
        out, count = {}, 0
        for k, v in obj.items():
            out[k], c = _floats(v, value)
            count += c
        return out, count
    if isinstance(obj, list):
        pairs = [_floats(v, value) for v in obj]
        return [p[0] for p in pairs], sum(p[1] for p in pairs)
    if isinstance(obj, float):
        return value, 1
    return obj, 0


def _wrong(v: Any) -> Any:
    """A value of another msgpack type than ``v``."""
    if isinstance(v, bool):
        return "yes"
    if isinstance(v, int | float):
        return "not a number"
    if isinstance(v, str):
        return 12345
    if isinstance(v, bytes):
        return [1, 2, 3]
    if isinstance(v, list):
        return "not a list"
    if isinstance(v, dict):
        return [["not", "a", "map"]]
    return {"x": 1}


# --------------------------------------------------------------------------- hostile cases

Case = Callable[[dict[str, Any], np.random.Generator, int], bytes | None]


def _random_bytes(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    return rng.bytes(int(rng.integers(0, 4096)))


def _truncated(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    enc = _enc.encode(obj)
    return enc[: int(rng.integers(0, len(enc)))]


def _other_type(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    """A valid message of another type (those whose fields all have defaults, such as Clock,
    accept it: unknown fields are ignored)."""
    pool = [s for s in SAMPLES.values() if _builtins(s).keys() != obj.keys()]
    return _enc.encode(pool[r % len(pool)])


def _not_a_map(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    return _enc.encode([42, "hostile", [1.0, 2.0], None, 3.5, True, b"\x00"][r % 7])


def _wrong_field(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    fields = sorted(obj)
    name = fields[r % len(fields)]
    return _enc.encode({**obj, name: _wrong(obj[name])})


def _future_schema(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    return _enc.encode({**obj, "schema_version": 99})


GIANT_SHAPES = ([2**32, 2**32], [2**64 - 1], [-1], [2**62, 4], [2**31] * 8)


def _giant_shape(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes | None:
    """An NDArray header claiming a giant (or overflowing, or negative) shape, no data."""
    arrays = [k for k, v in obj.items() if _is_array(v)]
    if not arrays:
        return None
    shape = GIANT_SHAPES[r % len(GIANT_SHAPES)]
    return _enc.encode({**obj, arrays[r % len(arrays)]: {"data": b"", "shape": shape, "dtype": "<f8"}})


def _length_bomb(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    """A field whose msgpack header claims 4 G elements (array, map, bin or str), no data."""
    name = sorted(obj)[r % len(obj)]
    header = (b"\xdd", b"\xdf", b"\xc6", b"\xdb")[r % 4] + b"\xff\xff\xff\xff"
    return b"\x81" + _enc.encode(name) + header


def _deep(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    name = sorted(obj)[r % len(obj)]
    return b"\x81" + _enc.encode(name) + b"\x91" * 100_000 + b"\xc0"


def _nan(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes | None:
    body, count = _floats(obj, (math.nan, math.inf, -math.inf)[r % 3])
    return _enc.encode(body) if count else None


def _huge(obj: dict[str, Any], rng: np.random.Generator, r: int) -> bytes:
    """50 MB in the first array, bytes, list or string field."""
    for name, v in obj.items():
        if _is_array(v):
            return _enc.encode({**obj, name: {"data": HUGE, "shape": [len(HUGE) // 8], "dtype": "<f8"}})
        if isinstance(v, bytes | list | str) and name != "header":
            return _enc.encode({**obj, name: HUGE})
    return _enc.encode({**obj, "header": HUGE})


def _sample_type(payload: bytes) -> str:
    """Which sample type a payload made by ``_other_type`` came from."""
    fields = msgspec.msgpack.decode(payload).keys()
    return next((t.__name__ for t, s in SAMPLES.items() if _builtins(s).keys() == fields), "?")


CASES: dict[str, Case] = {
    "random bytes": _random_bytes, "truncated": _truncated, "other type": _other_type,
    "not a map": _not_a_map, "wrong field type": _wrong_field, "future schema": _future_schema,
    "giant shape": _giant_shape, "length bomb": _length_bomb, "deep nesting": _deep,
    "nan/inf": _nan,
}
SAMPLES = samples()


# --------------------------------------------------------------------------- the test

class Storm:
    """Sends the cases round after round and keeps the books: per key, what was sent and
    how many of those payloads this build's codec refuses (so nodes must count them)."""

    def __init__(self, probe: Probe, keys: list[str]) -> None:
        self.rng = np.random.default_rng(7)
        self.pubs = {k: probe.publisher(k) for k in keys}
        self.base = {k: _builtins(SAMPLES[KEYS.type_of(k)]) for k in keys}
        self.sent: Counter[str] = Counter()
        self.refused: Counter[str] = Counter()
        self.by_case: Counter[str] = Counter()
        self.accepted: dict[str, Counter[str]] = defaultdict(Counter)  # key -> case -> count
        self.bytes = 0
        self.rounds = 0

    def send(self, key: str, case: str, payload: bytes) -> None:
        msg_type = KEYS.type_of(key)
        assert msg_type is not None
        try:
            codec.decode(payload, msg_type, key)
        except codec.DecodeError:
            self.refused[key] += 1
        else:
            kind = f"{_sample_type(payload)} payload" if case == "other type" else case
            self.accepted[key][kind] += 1
        self.pubs[key].put(payload)
        self.sent[key] += 1
        self.by_case[case] += 1
        self.bytes += len(payload)

    def round(self) -> None:
        keys = sorted(self.pubs)
        for key in keys:
            for case, make in CASES.items():
                payload = make(self.base[key], self.rng, self.rounds)
                if payload is not None:
                    self.send(key, case, payload)
        if self.rounds % 4 == 0:  # one 50 MB payload every fourth round (~2 s), keys in turn
            key = keys[(self.rounds // 4) % len(keys)]
            self.send(key, "50 MB", _huge(self.base[key], self.rng, self.rounds))
        self.rounds += 1


def _work(h: m.Health) -> tuple[int, int]:
    """Messages in and out apart from health reports."""
    def total(counts: dict[str, int]) -> int:
        return sum(v for k, v in counts.items() if not k.startswith(KEYS.prefix + "health/"))
    return total(h.msgs_in), total(h.msgs_out)


def _start(fleet: Fleet, tmp: Path, port: int) -> None:
    for node, args in NODE_ARGS.items():
        fleet.node(node, *[a.format(tmp=tmp) for a in args], bus=["--port", str(port)])


@pytest.mark.timeout(HOSTILE_S + 300)
def test_nodes_survive_hostile_payloads_on_every_key(fleet: Fleet, probes: Callable[..., Probe],
                                                    tmp_path: Path) -> None:
    keys = node_keys()
    assert set(keys) == set(NODES) and all(keys.values()), keys
    port = free_port()
    probe = probes(BusConfig(port=port), take_anchor=True)  # the test holds the meeting point
    faults = probe.collect(KEYS.fault("sim_bridge"))
    states = probe.collect(KEYS.joint_states)
    statuses = probe.collect(KEYS.task_status)
    _start(fleet, tmp_path, port)
    missing = probe.wait_alive(set(NODES), 150)
    assert not missing, f"not up: {sorted(missing)}\n" + "\n".join(
        f"--- {n}\n{fleet.log_tail(n)}" for n in missing)
    assert wait_for(lambda: _right_arm(states) is not None, 30), "no joint states before the storm"
    q0 = _right_arm(states)

    storm = Storm(probe, sorted({k for ks in keys.values() for k in ks}))
    t0 = time.monotonic()
    while time.monotonic() - t0 < HOSTILE_S:
        storm.round()
        time.sleep(0.2)
    storm_s = time.monotonic() - t0
    time.sleep(2.5)  # backlogs drain; then two fresh health reports from everyone
    after = probe.fresh_health(set(NODES), time.monotonic())
    time.sleep(1.5)
    later = probe.fresh_health(set(NODES), time.monotonic())

    # A NaN command on a quiet bus: refused by the bridge with a Fault naming it.
    nan_faults = {}
    for spec_name in ("cmd_joints", "cmd_gripper"):
        key = KEYS.build(spec_name, arm=ARM)
        sent_at = time.monotonic()
        body, _ = _floats(_builtins(SAMPLES[KEYS.type_of(key)]), math.nan)
        probe.publisher(key).put(_enc.encode(body))
        nan_faults[key] = _wait_fault(faults, key, sent_at)
    q1 = _right_arm(states)
    alive = probe.alive()
    dead = fleet.dead()

    rows, problems = [], []
    for node in NODES:
        h = later.get(node) or after.get(node)
        errors = h.decode_errors if h else {}
        sent = sum(storm.sent[k] for k in keys[node])
        refused = sum(storm.refused[k] for k in keys[node])
        # Keys with an open-ended part (a node, a demonstration) count under their template.
        counted = sum(errors.get(c, 0) for c in {KEYS.counted(k) for k in keys[node]})
        uncounted = [k.removeprefix(KEYS.prefix) for k in keys[node]
                     if not errors.get(KEYS.counted(k))]
        w1 = _work(after[node]) if node in after else (0, 0)
        w2 = _work(later[node]) if node in later else (0, 0)
        pid_ok = h is not None and h.pid == fleet.pid(node)
        rows.append(f"{node:11s} {'yes' if node not in dead else 'DIED':5s} "
                    f"{'yes' if node in alive else 'NO':5s} {'same' if pid_ok else 'CHANGED':7s} "
                    f"{len(keys[node]):4d} {sent:7d} {refused:7d} {counted:8d} "
                    f"{w2[0] - w1[0]:7d} {w2[1] - w1[1]:7d}  {','.join(uncounted) or '-'}")
        if node in dead or node not in alive or not pid_ok:
            problems.append(f"{node} did not survive (exit {dead.get(node)}): {fleet.log_tail(node, 8)}")
        if uncounted:
            problems.append(f"{node}: no decode errors counted on {uncounted}")
        if counted < 0.95 * refused:
            problems.append(f"{node}: counted {counted} decode errors of {refused} bad payloads")
        if w2[0] <= w1[0]:
            problems.append(f"{node} receives nothing after the storm")
        if node in ("sim_bridge", "teacher", "smoother", "mapper", "perception") and w2[1] <= w1[1]:
            problems.append(f"{node} publishes nothing after the storm")
    accepted = {k.removeprefix(KEYS.prefix): c for k, c in storm.accepted.items()}
    last_state = states[-1].at - time.monotonic() if states else -math.inf
    t_check = time.monotonic()  # the bridge still publishes: a joint state after now
    fresh_state = wait_for(lambda: bool(states) and states[-1].at > t_check, 10)
    moved = float(np.max(np.abs(q1 - q0))) if q0 is not None and q1 is not None else math.nan
    state = statuses[-1].msg.state if statuses else "?"  # type: ignore[attr-defined]
    figure = "\n".join([
        f"hostile storm: {storm_s:.0f} s, {storm.rounds} rounds, {sum(storm.sent.values())} payloads "
        f"({storm.bytes / 2**20:.0f} MiB) on {len(storm.pubs)} keys; by case: {dict(storm.by_case)}",
        "node        ran   token pid     keys    sent     bad  counted  in-after out-after  keys without errors",
        *rows,
        f"hostile payloads the codec accepts (they reach handlers): {_accepted_text(accepted)}",
        "NaN commands after the storm -> sim_bridge Fault: "
        + ", ".join(f"{k.removeprefix(KEYS.prefix)}: {_fault_text(f)}" for k, f in nan_faults.items()),
        f"right arm moved {moved:.4f} rad during the storm (valid-by-accident commands above "
        f"may move it); last finite joint state {-last_state:.2f} s ago; sequencer state at the "
        f"end: {state}",
    ])
    print(figure)
    assert not problems, "\n".join(problems) + "\n" + figure
    assert fresh_state, f"the bridge publishes no (finite) joint states\n{figure}"
    for key, fault in nan_faults.items():
        assert fault is not None and fault.code == "bad_payload" and "nan" in fault.message.lower(), (
            f"NaN command on {key} not refused with a Fault\n{figure}")
    assert state == "idle", f"hostile payloads changed the task state\n{figure}"


def _accepted_text(accepted: dict[str, Counter[str]]) -> str:
    parts = []
    for key, kinds in sorted(accepted.items()):
        names = sorted(kinds)
        shown = ", ".join(names) if len(names) <= 3 else (
            f"{', '.join(names[:2])} and {len(names) - 2} more kinds")
        parts.append(f"{key} {sum(kinds.values())} ({shown})")
    return "; ".join(parts) or "none"


def _right_arm(states: list[Seen]) -> np.ndarray | None:
    if not states:
        return None
    js = states[-1].msg
    assert isinstance(js, m.JointState)
    pos = js.position.numpy()
    return np.array([pos[js.names.index(n)] for n in baxter.arm_joint_names(ARM)])


def _wait_fault(faults: list[Seen], key: str, after: float, timeout: float = 5.0) -> m.Fault | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in list(faults):
            f = s.msg
            if s.at > after and isinstance(f, m.Fault) and f.key == key:
                return f
        time.sleep(0.05)
    return None


def _fault_text(f: m.Fault | None) -> str:
    return "NONE" if f is None else f"{f.code} ({f.message[:90]})"


def test_every_subscribed_key_has_a_hostile_sample() -> None:
    """The storm covers every message type a node reads (a new type needs a sample here)."""
    keys = node_keys()
    types = {KEYS.type_of(k) for ks in keys.values() for k in ks}
    missing = sorted(t.__name__ for t in types if t not in SAMPLES)
    print(f"{len(types)} message types on {len({k for ks in keys.values() for k in ks})} keys; "
          f"without a sample: {missing or 'none'}")
    assert not missing
    assert all(s.type in SAMPLES for s in SPECS if s.type is not None)
