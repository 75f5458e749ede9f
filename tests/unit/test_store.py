"""The demo/model store: round trips, id checks, corrupt files skipped, crash safety."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from protocol.arrays import NDArray
from protocol.codec import encode
from protocol.messages import Demonstration, SkillModel
from services.learner.store import DemoStore, StoreError, validate_id
from services.runtime.files import atomic_write

REPO = Path(__file__).resolve().parents[2]


def _demo(demo_id: str, n: int = 50, skill: str = "assembly") -> Demonstration:
    t = np.linspace(0, 1, n)
    q = np.column_stack([np.sin(t + k) for k in range(7)])
    return Demonstration(demo_id=demo_id, skill=skill, arm="right",
                         joint_names=[f"right_j{k}" for k in range(7)],
                         times=NDArray.of(t), positions=NDArray.of(q))


def _model(skill: str, covs: np.ndarray | None = None) -> SkillModel:
    c = np.stack([np.eye(3), 2 * np.eye(3)]) if covs is None else covs
    return SkillModel(skill=skill, variables=["t", "a", "b"], priors=NDArray.of([0.4, 0.6]),
                      means=NDArray.of(np.zeros((2, 3))), covariances=NDArray.of(c), n_states=2)


def test_round_trip_and_listing(tmp_path) -> None:
    store = DemoStore(tmp_path)
    assert store.problems == [] and store.list_demos() == [] and store.list_models() == []
    store.save_demo(_demo("d-2"))
    store.save_demo(_demo("d-1", skill="other"))
    store.save_model(_model("assembly"))
    assert store.list_demos() == ["d-1", "d-2"]
    assert store.list_demos(skill="assembly") == ["d-2"]
    got = store.load_demo("d-2")
    np.testing.assert_array_equal(got.positions.numpy(), _demo("d-2").positions.numpy())
    assert store.load_model("assembly").n_states == 2
    # A fresh store finds the same entries by scanning.
    again = DemoStore(tmp_path)
    assert again.list_demos() == ["d-1", "d-2"] and again.list_models() == ["assembly"]
    assert again.problems == []
    # Overwrite replaces.
    again.save_demo(_demo("d-1", n=10))
    assert again.load_demo("d-1").times.shape == [10]
    assert again.delete_demo("d-1") and not again.delete_demo("d-1")
    assert again.list_demos() == ["d-2"]
    with pytest.raises(StoreError, match="no demo id 'd-1'"):
        again.load_demo("d-1")


def test_refused_demos_are_kept_apart_and_never_listed_for_learning(tmp_path) -> None:
    store = DemoStore(tmp_path)
    store.save_demo(_demo("good"))
    store.save_rejected(_demo("bad"))
    assert store.list_demos() == ["good"] and store.list_rejected() == ["bad"]
    again = DemoStore(tmp_path)  # found again by scanning, still apart
    assert again.list_demos() == ["good"] and again.list_rejected() == ["bad"]
    assert again.load_rejected("bad").demo_id == "bad"
    with pytest.raises(StoreError, match="no demo id 'bad'"):
        again.load_demo("bad")


@pytest.mark.parametrize("bad", ["../x", "a/b", ".hidden", "", "a..b", "x" * 129, "a b", "/etc/passwd",
                                 "..", "é"])
def test_ids_are_validated(tmp_path, bad) -> None:
    store = DemoStore(tmp_path)
    with pytest.raises(StoreError, match="bad demo id"):
        store.load_demo(bad)
    with pytest.raises(StoreError):
        validate_id(bad)
    with pytest.raises(StoreError):
        store.save_demo(_demo(bad))
    assert not any(p.name not in ("demos", "models", "rejected", "tp_models")
                   for p in tmp_path.iterdir())
    assert list((tmp_path / "demos").iterdir()) == []


def test_corrupt_and_partial_files_are_reported_and_skipped(tmp_path, caplog) -> None:
    store = DemoStore(tmp_path)
    store.save_demo(_demo("good"))
    demos = tmp_path / "demos"
    full = encode(_demo("trunc", n=400))
    (demos / "trunc.msgpack").write_bytes(full[: len(full) // 2])  # a torn non-atomic write
    (demos / "garbage.msgpack").write_bytes(b"\x00\x01not msgpack at all")
    (demos / "empty.msgpack").write_bytes(b"")
    (demos / "other.msgpack").write_bytes(encode(_demo("someone-else")))  # id != file name
    tmp = demos / ".tmpdemo.msgpack.ab12cd.tmp"
    tmp.write_bytes(full[:100])  # a writer killed before its rename
    (tmp_path / "models" / "bad.msgpack").write_bytes(
        encode(_model("bad", np.stack([np.eye(3), -np.eye(3)]))))  # decodes, not PD
    with caplog.at_level("WARNING", logger="lfd.learner.store"):
        store = DemoStore(tmp_path)
    assert store.list_demos() == ["good"]
    assert store.list_models() == []
    reasons = {p.path.name: p.reason for p in store.problems}
    assert set(reasons) == {"trunc.msgpack", "garbage.msgpack", "empty.msgpack", "other.msgpack",
                            tmp.name, "bad.msgpack"}
    assert "corrupt or partial" in reasons["trunc.msgpack"]
    assert "does not match" in reasons["other.msgpack"]
    assert "unfinished write" in reasons[tmp.name]
    assert "not positive definite" in reasons["bad.msgpack"]
    assert "trunc.msgpack" in caplog.text
    for key in ("trunc", "garbage", "empty", "other"):
        with pytest.raises(StoreError):
            store.load_demo(key)
    with pytest.raises(StoreError):
        store.load_model("bad")


def test_remove_temp_cleans_interrupted_writes(tmp_path) -> None:
    DemoStore(tmp_path).save_demo(_demo("a"))
    tmp = tmp_path / "demos" / ".a.msgpack.xyz.tmp"
    tmp.write_bytes(b"partial")
    assert [p.path for p in DemoStore(tmp_path).problems] == [tmp] and tmp.exists()
    store = DemoStore(tmp_path, remove_temp=True)
    assert "removed" in store.problems[0].reason and not tmp.exists()
    assert store.list_demos() == ["a"] and DemoStore(tmp_path).problems == []


def test_damaged_after_the_scan_is_not_served(tmp_path) -> None:
    store = DemoStore(tmp_path)
    store.save_demo(_demo("x"))
    (tmp_path / "demos" / "x.msgpack").write_bytes(b"\xc1")
    with pytest.raises(StoreError, match="corrupt"):
        store.load_demo("x")
    assert store.list_demos() == []


def test_atomic_write_leaves_old_file_when_interrupted(tmp_path, monkeypatch) -> None:
    target = tmp_path / "f.bin"
    atomic_write(target, b"old")

    def boom(*_a, **_k):
        raise OSError("disk gone")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        atomic_write(target, b"new" * 1000)
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]  # the temp file was removed


WRITER = textwrap.dedent(
    """
    import os
    import stat
    import sys
    import time

    import numpy as np
    from protocol.arrays import NDArray
    from protocol.messages import Demonstration
    from services.learner.store import DemoStore

    # A slow disk: flushing a file takes 0.1 s, which widens the window in which the temp
    # file exists so that the parent's kill lands inside a write nearly every time.
    real_fsync = os.fsync

    def slow_fsync(fd):
        if stat.S_ISREG(os.fstat(fd).st_mode):
            time.sleep(0.1)
        real_fsync(fd)

    os.fsync = slow_fsync
    store = DemoStore(sys.argv[1])
    start = int(sys.argv[2])
    n = 120_000  # 120k x 7 doubles, about 7 MB a file: a write takes a while
    t = np.linspace(0.0, 1.0, n)
    for i in range(start, start + 1000):
        q = np.full((n, 7), float(i))
        # Alternate new ids with rewrites of the first one, so a kill can hit either.
        for demo_id in (f"d{i:04d}", "d-rewritten"):
            demo = Demonstration(demo_id=demo_id, skill="s", arm="right",
                                 joint_names=[f"j{k}" for k in range(7)],
                                 times=NDArray.of(t), positions=NDArray.of(q))
            store.save_demo(demo)
            print(demo_id, i, flush=True)
    """
)


@pytest.mark.slow
def test_sigkill_while_writing_never_serves_a_partial_file(tmp_path) -> None:
    rng = random.Random(1)
    saved: dict[str, int] = {}
    start, torn = 0, set()
    for _round in range(4):
        proc = subprocess.Popen(
            [sys.executable, "-c", WRITER, str(tmp_path), str(start)],
            stdout=subprocess.PIPE, text=True, cwd=REPO,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        assert proc.stdout is not None
        try:
            stamps = []
            for _ in range(rng.randint(3, 5)):
                line = proc.stdout.readline()
                assert line, "writer died early"
                stamps.append(time.monotonic())
                demo_id, i = line.split()
                saved[demo_id] = int(i)
                start = max(start, int(i) + 1)
            # Aim the kill into the middle of the next write: one save takes about the
            # time between two lines, and the write (not building the message) is most of it.
            interval = float(np.median(np.diff(stamps)))
            time.sleep(rng.uniform(0.4, 0.8) * interval)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=30)
        # Anything printed before the kill was saved completely, read or not.
        for line in proc.stdout.read().splitlines():
            demo_id, i = line.split()
            saved[demo_id] = int(i)
            start = max(start, int(i) + 1)
        proc.stdout.close()

        store = DemoStore(tmp_path)
        torn |= {p.path.name for p in store.problems if "unfinished write" in p.reason}
        assert all("unfinished write" in p.reason for p in store.problems), store.problems
        listed = store.list_demos()
        for demo_id in saved:
            assert demo_id in listed
        for demo_id in listed:
            demo = store.load_demo(demo_id)  # full, valid message or an exception
            assert demo.positions.shape == [120_000, 7]
            q = demo.positions.numpy()
            assert (q == q[0, 0]).all()  # one whole write, not a mix of two
            if demo_id != "d-rewritten":
                assert q[0, 0] == int(demo_id[1:])
            else:
                assert q[0, 0] >= saved["d-rewritten"]
    # The kills did land inside writes (a temp file was left behind), or the test proves little.
    assert torn
