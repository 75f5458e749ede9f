"""`lfd up`: run a set of nodes on this machine, each its own process, restarted on crash.

A crashed node comes back after a back-off that doubles up to a cap and resets after
the node has run steadily; past a restart limit it is left down and reported. A node that
is still running but has gone silent (no ``health/{node}`` for ``hang_timeout_s``: its loop
is blocked, it is deadlocked or stopped) is killed and comes back the same way. The
supervisor also holds the embedded-default Zenoh listener, so nodes that come and go
always find one another on 127.0.0.1.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from protocol.keys import Keys
from services.runtime import BusConfig, open_session

log = logging.getLogger("lfd.up")


@dataclass
class ChildSpec:
    """One node process to keep running."""

    node: str
    args: list[str] = field(default_factory=list)  # extra `lfd run NODE` arguments
    name: str = ""  # instance name; defaults to the node kind

    @property
    def label(self) -> str:
        return self.name or self.node


@dataclass
class RestartPolicy:
    backoff_initial_s: float = 0.5  # first restart delay
    backoff_max_s: float = 10.0  # cap on the doubling delay
    steady_s: float = 30.0  # a run this long resets the back-off and the restart count
    max_restarts: int = 20  # give up on a node after this many quick restarts
    # A running node that published no health for this long is taken to be hung: killed,
    # then restarted as after a crash (0: never). Must exceed the nodes' health_period_s.
    hang_timeout_s: float = 15.0

    def __post_init__(self) -> None:
        if self.backoff_initial_s <= 0 or self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("back-off delays must be positive and max >= initial")
        if self.max_restarts < 0:
            raise ValueError("max_restarts must be >= 0")
        if not self.hang_timeout_s >= 0:
            raise ValueError(f"hang_timeout_s must be >= 0 (0: off), got {self.hang_timeout_s!r}")


class ChildProcess:
    def __init__(self, spec: ChildSpec, command: list[str], log_dir: Path | None) -> None:
        self.spec = spec
        self.command = command
        self.log_dir = log_dir
        self.proc: subprocess.Popen[bytes] | None = None
        self.started = 0.0
        self.restarts = 0
        self.delay = 0.0
        self.next_start = 0.0
        self.given_up = False

    def start(self) -> None:
        out = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{self.spec.label}.log", "ab")  # noqa: SIM115
        self.proc = subprocess.Popen(self.command, stdout=out, stderr=subprocess.STDOUT
                                     if out else None, start_new_session=True)
        if out is not None:
            out.close()  # the child holds its own descriptor
        self.started = time.monotonic()
        log.info("started %s (pid %d)", self.spec.label, self.proc.pid)

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def signal_stop(self) -> None:
        """SIGTERM to the child's process group (it shuts down cleanly)."""
        if self.running():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGTERM)  # type: ignore[union-attr]

    def wait_stopped(self, deadline: float) -> None:
        """Wait until ``deadline`` (monotonic), then SIGKILL what is left."""
        if self.proc is None:
            return
        try:
            self.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop in time; killing it", self.spec.label)
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()

    def stop(self, grace_s: float = 5.0) -> None:
        self.signal_stop()
        self.wait_stopped(time.monotonic() + grace_s)

    def kill(self) -> None:
        """SIGKILL to the child's process group: a hung node cannot shut down cleanly."""
        if self.running():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGKILL)  # type: ignore[union-attr]


def silent_for(now: float, started: float, last_health: float | None,
               policy: RestartPolicy) -> float | None:
    """How long a running node has been silent, once that is past the policy's hang
    timeout; None while it is within bounds or the watchdog is off. Only a node heard from
    since this start can be hung: one whose health this supervisor never receives (not up
    yet, or on a bus the supervisor does not see) is never killed for silence, and health
    from an earlier run of the node does not count."""
    if policy.hang_timeout_s <= 0 or last_health is None or last_health < started:
        return None
    silent = now - last_health
    return silent if silent > policy.hang_timeout_s else None


def run_command(spec: ChildSpec, common: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "lfd.cli", "run", spec.node, *common, *spec.args]
    if spec.name:
        cmd += ["--name", spec.name]
    return cmd


class Supervisor:
    """Starts children, restarts them with back-off, stops them all on SIGINT/SIGTERM."""

    def __init__(self, specs: list[ChildSpec], *, common_args: list[str] | None = None,
                 bus: BusConfig | None = None, policy: RestartPolicy | None = None,
                 log_dir: Path | None = None, hold_anchor: bool = True) -> None:
        self.policy = policy or RestartPolicy()
        self.children = [ChildProcess(s, run_command(s, common_args or []), log_dir) for s in specs]
        self.bus = bus or BusConfig()
        self.hold_anchor = hold_anchor
        self._stopping = False
        self._health: dict[str, float] = {}  # node name -> monotonic time of its last health

    def _on_health(self, sample: object) -> None:
        # On a Zenoh thread; a dict store is atomic under the GIL. Only the key matters.
        self._health[str(sample.key_expr).rsplit("/", 1)[-1]] = time.monotonic()  # type: ignore[attr-defined]

    def _on_signal(self, *_: object) -> None:
        self._stopping = True

    def run(self, duration_s: float = 0.0) -> int:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        watch = self.policy.hang_timeout_s > 0
        anchor = (open_session(self.bus, take_anchor=self.hold_anchor)
                  if self.hold_anchor or watch else None)
        health_sub = None
        if watch and anchor is not None:
            health_sub = anchor.declare_subscriber(Keys(self.bus.robot).pattern("health"),
                                                   self._on_health)
        t0 = time.monotonic()
        try:
            for child in self.children:
                child.start()
            while not self._stopping:
                if duration_s and time.monotonic() - t0 > duration_s:
                    break
                self._poll()
                time.sleep(0.05)
        finally:
            self._stop_all()
            if health_sub is not None:
                health_sub.undeclare()
            if anchor is not None:
                anchor.close()
        return 0

    def _poll(self) -> None:
        now = time.monotonic()
        for child in self.children:
            if child.given_up:
                continue
            if child.proc is None:
                if now >= child.next_start:
                    child.start()
                continue
            code = child.proc.poll()
            if code is None:
                silent = silent_for(now, child.started, self._health.get(child.spec.label),
                                    self.policy)
                if silent is not None:
                    log.error("%s (pid %d) published no health for %.1f s: hung; killing it",
                              child.spec.label, child.proc.pid, silent)
                    child.kill()
                continue
            ran = now - child.started
            if ran >= self.policy.steady_s:
                child.restarts, child.delay = 0, 0.0
            child.restarts += 1
            if child.restarts > self.policy.max_restarts:
                child.given_up = True
                log.error("%s exited with %s; restart limit (%d) reached, leaving it down",
                          child.spec.label, code, self.policy.max_restarts)
                continue
            child.delay = (self.policy.backoff_initial_s if child.delay == 0
                           else min(child.delay * 2, self.policy.backoff_max_s))
            child.next_start = now + child.delay
            child.proc = None
            log.warning("%s exited with %s after %.1f s; restart %d in %.1f s",
                        child.spec.label, code, ran, child.restarts, child.delay)

    def _stop_all(self, grace_s: float = 5.0) -> None:
        stop_all(self.children, grace_s)


def stop_all(children: list[ChildProcess], grace_s: float = 5.0) -> None:
    """Stop children together: SIGTERM to all, then wait, then SIGKILL stragglers."""
    for child in children:
        child.signal_stop()
    deadline = time.monotonic() + grace_s
    for child in children:
        child.wait_stopped(deadline)


def exit_on_sigterm() -> None:
    """Make SIGTERM (and SIGHUP) raise SystemExit in the main thread, so that ``finally``
    blocks stop the children of a command such as `lfd demo` instead of orphaning them."""

    def _raise(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, _raise)
