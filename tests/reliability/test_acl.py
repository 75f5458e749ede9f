"""Access control on the router (deploy/router-acl.json5): only the executor's identity may
put on cmd/**; wrong or missing credentials cannot even connect; cameras only for perception."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import zenoh

from services.runtime import free_port
from tests.helpers import until_sync

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


@pytest.fixture
def router():
    port = free_port()
    conf = zenoh.Config.from_file(str(DEPLOY / "router-acl.json5"))
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(DEPLOY / "credentials.txt")))
    session = zenoh.open(conf)
    sessions: list[zenoh.Session] = []

    def client(user: str | None = None, password: str | None = None) -> zenoh.Session:
        c = zenoh.Config()
        c.insert_json5("mode", '"client"')
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
        c.insert_json5("connect/timeout_ms", "1500")
        c.insert_json5("scouting/multicast/enabled", "false")
        if user:
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
        s = zenoh.open(c)
        sessions.append(s)
        return s

    yield client
    for s in sessions:
        s.close()
    session.close()


def _creds() -> dict[str, str]:
    return dict(line.split(":", 1) for line in (DEPLOY / "credentials.txt").read_text().split())


def test_only_the_executor_may_command_the_robot(router) -> None:
    creds = _creds()
    robot = router("sim_bridge", creds["sim_bridge"])
    got: list[bytes] = []
    sub = robot.declare_subscriber("lfd/baxter/cmd/**", lambda s: got.append(s.payload.to_bytes()))
    senders = {u: router(u, creds[u]) for u in ("executor", "mapper", "teacher", "perception", "operator")}
    time.sleep(0.5)
    for user, session in senders.items():
        session.put("lfd/baxter/cmd/right/joints", user.encode())
    assert until_sync(lambda: b"executor" in got, 10), got
    time.sleep(0.5)  # waits on purpose: a put the ACL let through would arrive meanwhile
    sub.undeclare()
    print(f"cmd/** puts delivered: {got} (of {len(senders)} senders)")
    assert got == [b"executor"]


@pytest.mark.parametrize("user,password", [(None, None), ("executor", "wrong"), ("intruder", "x")])
def test_bad_credentials_cannot_connect(router, user, password) -> None:
    with pytest.raises(zenoh.ZError):
        router(user, password)


def test_cameras_only_for_perception(router) -> None:
    creds = _creds()
    robot = router("sim_bridge", creds["sim_bridge"])
    seen: dict[str, int] = {"perception": 0, "mapper": 0}
    subs = []
    for user in seen:
        s = router(user, creds[user])
        subs.append(s.declare_subscriber("lfd/baxter/sensors/camera/**",
                                         lambda _s, u=user: seen.__setitem__(u, seen[u] + 1)))
    time.sleep(0.5)
    for _ in range(3):
        robot.put("lfd/baxter/sensors/camera/head_camera/rgb", b"img")
    assert until_sync(lambda: seen["perception"] >= 3, 10), seen
    time.sleep(0.5)  # waits on purpose: a frame the ACL let through would arrive meanwhile
    print(f"camera frames delivered per subscriber: {seen}")
    assert seen == {"perception": 3, "mapper": 0}
