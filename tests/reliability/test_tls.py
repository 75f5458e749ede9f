"""Mutual TLS on the router (deploy/router-tls.json5): certificates from a throwaway CA made by
deploy/tls/make-certs.sh in a temporary directory; `lfd router` listens on tls/127.0.0.1 on a
free port. A client with a certificate from that CA connects (a real node too, with
deploy/tls/client-tls.json5); without a certificate, with one from another CA, not trusting
the router's CA, or over plain TCP, the session is refused. The access rules key on the
certificate's common name: only CN=executor may command the robot."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

from services.runtime import anchor_is_up, free_port
from tests.reliability.conftest import (
    DEPLOY,
    KEYS,
    Fleet,
    Probe,
    client_config,
    config_copy,
    lfd,
    router_config,
    wait_for,
)

MAKE_CERTS = DEPLOY / "tls" / "make-certs.sh"
CLIENTS = ("operator", "smoother", "executor", "sim_bridge", "mapper", "teacher", "perception")
TLS = "transport/link/tls/"


@dataclass
class TlsRouter:
    endpoint: str
    port: int
    good: Path  # the router's CA and its client certificates
    rogue: Path  # another CA with the same client names
    fleet: Fleet
    tmp: Path


@pytest.fixture(scope="module")
def tls_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TlsRouter]:
    if shutil.which("openssl") is None:
        why = "openssl not found: cannot make the test certificates"
        print(f"skip reason: {why}")
        pytest.skip(why)
    tmp = tmp_path_factory.mktemp("tls")
    good, rogue = tmp / "good", tmp / "rogue"
    for d in (good, rogue):
        subprocess.run(["sh", str(MAKE_CERTS), str(d)], check=True, capture_output=True,
                       env={**os.environ, "CLIENTS": " ".join(CLIENTS)}, timeout=60)
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    config = router_config(DEPLOY / "router-tls.json5", tmp / "router-tls.json", [endpoint], {
        TLS + "root_ca_certificate": str(good / "ca.pem"),
        TLS + "listen_certificate": str(good / "router.pem"),
        TLS + "listen_private_key": str(good / "router-key.pem")})
    fleet = Fleet(tmp / "logs")
    try:
        fleet.start("router", lfd("router", "--config", str(config)))
        assert wait_for(lambda: anchor_is_up(port), 20), fleet.log_tail("router")
        yield TlsRouter(endpoint, port, good, rogue, fleet, tmp)
    finally:
        fleet.stop_all()


def tls_client(endpoint: str, ca: Path | None, cert: Path | None = None) -> zenoh.Session:
    """A client session; ``cert`` is NAME.pem next to NAME-key.pem (None: no certificate)."""
    overrides: dict[str, object] = {TLS + "verify_name_on_connect": True}
    if ca is not None:
        overrides[TLS + "root_ca_certificate"] = str(ca)
    if cert is not None:
        overrides.update({TLS + "connect_certificate": str(cert),
                          TLS + "connect_private_key": str(cert.with_name(cert.stem + "-key.pem")),
                          TLS + "enable_mtls": True})
    return zenoh.open(client_config(endpoint, overrides))


def test_client_with_a_certificate_from_the_ca_connects_and_a_node_runs_over_tls(
        tls_router: TlsRouter, tmp_path: Path) -> None:
    r = tls_router
    t0 = time.monotonic()
    probe = Probe.open(tls_client(r.endpoint, r.good / "ca.pem", r.good / "operator.pem"))
    opened = time.monotonic() - t0
    node_conf = config_copy(DEPLOY / "tls" / "client-tls.json5", tmp_path / "smoother-tls.json", {
        TLS + "root_ca_certificate": str(r.good / "ca.pem"),
        TLS + "connect_certificate": str(r.good / "smoother.pem"),
        TLS + "connect_private_key": str(r.good / "smoother-key.pem")})
    fleet = Fleet(tmp_path / "logs")
    try:
        t0 = time.monotonic()
        fleet.node("smoother", bus=["--mode", "client", "--connect", r.endpoint,
                                    "--zenoh-config", str(node_conf)])
        missing = probe.wait_alive({"smoother"}, 60)
        up = time.monotonic() - t0
        figure = (f"mTLS client (CN=operator) session opened in {opened * 1000:.0f} ms; "
                  f"smoother node over {r.endpoint}: token and health seen "
                  f"{'NEVER' if missing else f'{up:.1f} s after start'}")
        print(figure)
        assert not missing, f"{figure}\n{fleet.log_tail('smoother')}"
    finally:
        fleet.stop_all()
        probe.close()


def test_only_the_executor_certificate_may_command_the_robot(tls_router: TlsRouter) -> None:
    r = tls_router
    sessions = {cn: tls_client(r.endpoint, r.good / "ca.pem", r.good / f"{cn}.pem")
                for cn in CLIENTS if cn != "smoother"}
    try:
        got: list[bytes] = []
        seen = {"perception": 0, "mapper": 0}
        subs = [sessions["sim_bridge"].declare_subscriber(
            KEYS.pattern("cmd_joints"), lambda s: got.append(s.payload.to_bytes()))]
        for cn in seen:
            subs.append(sessions[cn].declare_subscriber(
                KEYS.pattern("camera_rgb"), lambda _s, cn=cn: seen.__setitem__(cn, seen[cn] + 1)))
        time.sleep(0.5)
        for cn, session in sessions.items():
            if cn != "sim_bridge":
                session.put(KEYS.cmd_joints("right"), cn.encode())
        for _ in range(3):
            sessions["sim_bridge"].put(KEYS.camera("head_camera", "rgb"), b"img")
        wait_for(lambda: len(got) >= 1 and sum(seen.values()) >= 3, 10.0)
        time.sleep(0.3)  # waits on purpose: a put the ACL let through would arrive meanwhile
        figure = (f"cmd/** puts delivered over mTLS: {sorted(got)} (of {len(sessions) - 1} "
                  f"certificates); camera frames per subscriber: {seen}")
        print(figure)
        assert got == [b"executor"], figure
        assert seen == {"perception": 3, "mapper": 0}, figure
    finally:
        for session in sessions.values():
            session.close()


@pytest.mark.parametrize("case", ["no client certificate", "client certificate from another CA",
                                  "router certificate not trusted", "plain tcp to the tls port"])
def test_session_without_the_right_certificates_is_refused(tls_router: TlsRouter, case: str) -> None:
    r = tls_router
    endpoint, ca, cert = r.endpoint, r.good / "ca.pem", r.good / "operator.pem"
    if case == "no client certificate":
        cert = None
    elif case == "client certificate from another CA":
        cert = r.rogue / "operator.pem"
    elif case == "router certificate not trusted":
        ca = r.rogue / "ca.pem"
    else:
        endpoint, ca, cert = f"tcp/127.0.0.1:{r.port}", None, None
    t0 = time.monotonic()
    outcome = "connected"
    try:
        session = tls_client(endpoint, ca, cert)
    except zenoh.ZError as err:
        outcome = f"refused ({str(err).split(' at ')[0]})"
    else:
        session.close()
    print(f"{case}: {outcome} in {(time.monotonic() - t0) * 1000:.0f} ms")
    assert outcome.startswith("refused"), f"{case}: {outcome}"
    assert r.fleet.children["router"].running(), "the router died"


def test_control_the_same_client_without_a_certificate_connects_when_mtls_is_off(
        tls_router: TlsRouter) -> None:
    """The refusals above come from mTLS: the same config with enable_mtls false admits a
    client that presents no certificate (but still checks the router's)."""
    r = tls_router
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    conf = zenoh.Config.from_file(str(router_config(
        DEPLOY / "router-tls.json5", r.tmp / "router-tls-no-mtls.json", [endpoint], {
            TLS + "root_ca_certificate": str(r.good / "ca.pem"),
            TLS + "listen_certificate": str(r.good / "router.pem"),
            TLS + "listen_private_key": str(r.good / "router-key.pem"),
            TLS + "enable_mtls": False})))
    router = zenoh.open(conf)
    try:
        session = tls_client(endpoint, r.good / "ca.pem", None)
        session.close()
        with pytest.raises(zenoh.ZError):
            tls_client(endpoint, r.rogue / "ca.pem", None).close()
        print("TLS without mTLS: a client with no certificate connects; one not trusting the "
              "router's CA is still refused")
    finally:
        router.close()
