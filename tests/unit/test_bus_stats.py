"""The figures behind `lfd stats`: rates, gaps, losses by sequence number, stamp age."""

from __future__ import annotations

import time

import pytest

from lfd import bus_stats
from lfd.bus_stats import BusStats, StreamStats, format_table
from protocol import codec
from protocol.keys import Keys
from protocol.messages import Header, TaskStatus


def test_steady_stream_rate_gaps_and_bandwidth() -> None:
    s = StreamStats(window_s=5.0)
    for i in range(51):  # 50 Hz for one second, 100 bytes each
        s.add(10.0 + i * 0.02, 100, seq=i + 1, source="a")
    out = s.summary(11.0)
    assert out["rate_hz"] == pytest.approx(50.0)
    assert out["gap_p50_ms"] == pytest.approx(20.0)
    assert out["gap_max_ms"] == pytest.approx(20.0)
    assert out["bytes_mean"] == 100
    assert out["bandwidth_kb_s"] == pytest.approx(5.0)  # 50 messages of 100 B in 1 s
    assert out["lost"] == 0 and out["total"] == 51 and out["n_window"] == 51


def test_a_stall_shows_as_the_longest_gap() -> None:
    s = StreamStats()
    times = [0.0, 0.01, 0.02, 0.25, 0.26]
    for t in times:
        s.add(t, 10)
    out = s.summary(0.3)
    assert out["gap_max_ms"] == pytest.approx(230.0)
    assert out["gap_p50_ms"] == pytest.approx(10.0)


def test_window_forgets_old_arrivals_but_totals_stay() -> None:
    s = StreamStats(window_s=1.0)
    for i in range(10):
        s.add(i * 0.1, 10)
    assert s.summary(5.0)["n_window"] == 0
    out = s.summary(5.0)
    assert out["rate_hz"] is None and out["bytes_mean"] is None and out["total"] == 10


def test_losses_reorders_and_restarts_by_sequence_number() -> None:
    s = StreamStats()
    for t, seq in enumerate([1, 2, 5, 6]):  # 3 and 4 never arrived
        s.add(float(t), 1, seq=seq, source="a")
    assert s.lost == 2
    s.add(4.0, 1, seq=4, source="a")  # late: out of order, not a loss undone
    assert s.out_of_order == 1 and s.lost == 2
    s.add(5.0, 1, seq=7, source="a")
    assert s.lost == 2  # 7 follows the highest seen (6)
    s.add(6.0, 1, seq=1, source="a")  # the publisher restarted
    s.add(7.0, 1, seq=2, source="a")
    assert s.restarts == 1 and s.lost == 2
    for t, seq in enumerate([10, 11, 13]):  # a second publisher on the same key
        s.add(8.0 + t, 1, seq=seq, source="b")
    assert s.lost == 3  # b's first message sets its start; 12 is lost
    s.add(20.0, 1, seq=0, source="c")  # seq 0: not numbered, never a loss
    assert s.lost == 3


def test_stamp_age_for_wall_clock_stamps_only() -> None:
    s = StreamStats()
    for i in range(5):
        s.add(float(i) * 0.01, 1, age_s=0.002 + 0.001 * i)
    out = s.summary(0.05)
    assert out["age_p50_ms"] == pytest.approx(4.0)
    assert out["age_max_ms"] == pytest.approx(6.0)
    sim = StreamStats()
    for i in range(5):  # stamped with a simulator clock that started near zero
        sim.add(float(i) * 0.01, 1, age_s=1.7e9)
    assert sim.summary(0.05)["age_p50_ms"] is None


def test_window_must_be_positive() -> None:
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="window_s"):
            StreamStats(window_s=bad)
    with pytest.raises(ValueError, match="window_s"):
        BusStats(window_s=0.0)


def test_take_decodes_headers_and_counts_bad_payloads() -> None:
    keys = Keys()
    stats = BusStats()
    key = keys.task_status
    now_ns = time.time_ns()
    for seq in (1, 2, 4):
        msg = TaskStatus(header=Header(stamp_ns=now_ns - 3_000_000, seq=seq, source="seq"),
                         state="idle")
        stats.take(keys, float(seq), now_ns, key, codec.encode(msg))
    stats.take(keys, 5.0, now_ns, key, b"\x00not msgpack")
    stats.take(keys, 6.0, now_ns, keys.prefix + "no/such/key", b"")
    out = stats.summaries(6.0)
    s = out[key]
    assert s["type"] == "TaskStatus" and s["lost"] == 1 and s["decode_errors"] == 1
    assert "TaskStatus" in s["last_error"]
    assert s["age_p50_ms"] == pytest.approx(3.0)
    assert out[keys.prefix + "no/such/key"]["decode_errors"] == 1


def test_keys_beyond_the_limit_are_pooled(monkeypatch) -> None:
    monkeypatch.setattr(bus_stats, "MAX_KEYS", 3)
    stats = BusStats()
    for i in range(10):
        stats.stream(f"lfd/baxter/learner/demos/{i}").add(float(i), 1)
    assert len(stats.streams) == 4  # three keys and the pool
    assert stats.streams[bus_stats.OTHER_KEYS].total == 7


def test_table_names_every_key_and_leaves_unknown_figures_blank() -> None:
    stats = BusStats()
    stats.stream("lfd/baxter/robot/joint_states").add(0.0, 800)
    stats.stream("lfd/baxter/sensors/camera/right_hand_camera/rgb").add(0.0, 5)
    text = format_table(stats.summaries(0.0), Keys())
    lines = text.splitlines()
    assert lines[0].startswith("key") and len(lines) == 4
    assert lines[2].startswith("robot/joint_states ")
    assert lines[3].startswith("sensors/camera/right_hand_camera/rgb ")
    assert " - " in lines[2]  # one message: no rate yet
