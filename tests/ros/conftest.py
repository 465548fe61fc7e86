"""pytest fixtures for the ROS 2 suites (real rclpy/FastDDS, real pdfactor binary).

Run: .venv/bin/python -m pytest tests/ros -q        (after scripts/setup.sh)

Fixtures:
  ros_domain_id   a ROS_DOMAIN_ID of its own per test (1..200, never 0, free at the time),
                  also put in os.environ for the test's duration
  rclpy_context   an initialised rclpy Context on that domain, shut down at teardown
  harness         a ros_harness.HarnessNode (publishers + Recorder) spinning in that context
  bridge_env      factory: the simulated cell with `pdfactor bridge` in its loop (bridge_cell.py)
  pdfactor_node   factory: pdfactor_node(params="config/test.yaml", args=(), env=None)
                  starts `target/release/pdfactor node --params <yaml>` on the test's domain
                  with scripts/env.sh's variables, logs to tmp_path, stops it at teardown
                  (SIGINT, then SIGKILL). Its log is attached to the report of a failing test.
                  Skips when the binary is missing, unless PDFACTOR_REQUIRE_BINARY is set
                  (CI sets it), which makes that a failure.
Every test gets a default pytest-timeout of 180 s (override with @pytest.mark.timeout).
"""
from __future__ import annotations

import itertools
import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

import rclpy

import ros_harness

ROOT = Path(__file__).resolve().parents[2]

BINARY = ROOT / "target" / "release" / "pdfactor"
DEFAULT_PARAMS = "config/test.yaml"
DEFAULT_TIMEOUT_S = 180
STOP_GRACE_S = 5.0

_domain_counter = itertools.count()


def _env_sh_vars() -> dict[str, str]:
    """The variables scripts/env.sh exports (sourced by bash, so the file stays the truth)."""
    out = subprocess.run(
        ["bash", "-c", 'source "$1" >/dev/null && env -0', "bash", str(ROOT / "scripts" / "env.sh")],
        check=True, capture_output=True, env={"PATH": os.environ.get("PATH", "/usr/bin:/bin")},
    ).stdout.decode()
    env = dict(kv.split("=", 1) for kv in out.split("\0") if "=" in kv)
    keep = ("ROS_DISTRO", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE", "PATH", "PDFACTOR_ROOT")
    return {k: env[k] for k in keep if k in env}


ENV_SH = _env_sh_vars()
# This process's own rclpy participants take the same settings (its FastDDS reads the
# profile variable when the first participant is created, i.e. after this import).
for _k in ("ROS_DISTRO", "RMW_IMPLEMENTATION", "FASTRTPS_DEFAULT_PROFILES_FILE"):
    os.environ.setdefault(_k, ENV_SH[_k])


def pytest_collection_modifyitems(items):
    for item in items:
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(DEFAULT_TIMEOUT_S))


def wait_locked(lock, pred, timeout: float, period: float = 0.02):
    """Polls ``pred()`` under ``lock`` until it returns something truthy (returned) or
    ``timeout`` seconds pass (None)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        with lock:
            r = pred()
        if r:
            return r
        time.sleep(period)
    return None


def trigger_client(node, service: str, timeout: float = 10.0):
    """A std_srvs/Trigger client of `service` on rclpy `node`, once the service is discovered.
    Made before the moment it is needed, a call on it is not delayed by discovery (which can
    take over a second on a loaded machine)."""
    from std_srvs.srv import Trigger

    cli = node.create_client(Trigger, service)
    assert cli.wait_for_service(timeout_sec=timeout), f"{service} not offered"
    return cli


def call_trigger(node, service: str, timeout: float = 10.0, client=None):
    """Calls the std_srvs/Trigger `service` from rclpy `node` (spun elsewhere), on `client` when
    given (see `trigger_client`), else on a new one; its response."""
    from std_srvs.srv import Trigger

    cli = client if client is not None else trigger_client(node, service, timeout)
    fut = cli.call_async(Trigger.Request())
    end = time.monotonic() + timeout
    while not fut.done():
        assert time.monotonic() < end, f"{service} did not answer"
        time.sleep(0.01)
    if client is None:
        node.destroy_client(cli)
    return fut.result()


def resume_after_release(node, service: str, timeout: float = 10.0):
    """Calls `service` (a ~/resume) until it succeeds: right after the stop topic's release the
    peer may not have the release yet and refuses, which changes nothing. The last response."""
    end = time.monotonic() + timeout
    while True:
        r = call_trigger(node, service)
        if r.success or time.monotonic() > end:
            return r
        assert "stop topic" in r.message, r
        time.sleep(0.1)


def latched_qos():
    """Reliable, transient local, depth 1: the stop topic's QoS."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                      history=HistoryPolicy.KEEP_LAST, depth=1)


def next_domain_id() -> int:
    """Counter + pid based domain in 1..200 that no participant on the machine uses now."""
    base = os.getpid() * 37
    for _ in range(200):
        d = 1 + (base + next(_domain_counter)) % 200
        if not ros_harness.domain_in_use(d):
            return d
    raise RuntimeError("no free ROS domain id in 1..200")


@pytest.fixture
def ros_domain_id(monkeypatch) -> int:
    d = next_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    return d


@pytest.fixture
def rclpy_context(ros_domain_id):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain_id)
    yield ctx
    ctx.try_shutdown()


@pytest.fixture
def harness(rclpy_context):
    h = ros_harness.HarnessNode(context=rclpy_context)
    yield h
    h.close()


class NodeProcess:
    """A running `pdfactor node`; stdout+stderr go to log_path."""

    def __init__(self, cmd: list[str], env: dict[str, str], log_path: Path):
        self.cmd, self.log_path = cmd, log_path
        self._log = open(log_path, "wb")
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL,
                                     stdout=self._log, stderr=subprocess.STDOUT)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace")

    def assert_alive(self) -> None:
        if not self.alive():
            raise AssertionError(f"pdfactor node exited with {self.proc.returncode}:\n{self.log_text()}")

    def wait_for_log(self, pattern: str, timeout: float = 10.0) -> re.Match:
        """Wait for a regex to appear in the log; fails early if the process exits."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while True:
            m = rx.search(self.log_text())
            if m:
                return m
            if not self.alive():
                raise AssertionError(f"pdfactor node exited ({self.proc.returncode}) before "
                                     f"logging {pattern!r}:\n{self.log_text()}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"{pattern!r} not in the node log after {timeout}s:\n{self.log_text()}")
            time.sleep(0.05)

    def stop(self, grace: float = STOP_GRACE_S) -> int:
        """SIGINT, then SIGKILL after `grace` seconds; returns the exit code."""
        if self.alive():
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self._log.close()
        return self.proc.returncode


def need_binary():
    """Skips the calling test when target/release/pdfactor is missing; fails it instead when
    PDFACTOR_REQUIRE_BINARY is set (CI)."""
    if not BINARY.exists():
        msg = f"{BINARY.relative_to(ROOT)} not built (cargo build --release)"
        if os.environ.get("PDFACTOR_REQUIRE_BINARY"):
            pytest.fail(msg + " and PDFACTOR_REQUIRE_BINARY is set")
        pytest.skip(msg)


@pytest.fixture
def pdfactor_node(request, ros_domain_id, tmp_path):
    """Factory starting the release binary as a ROS node on the test's domain."""
    started: list[NodeProcess] = []
    request.node._pdfactor_nodes = started

    def start(params: str | os.PathLike = DEFAULT_PARAMS, args: tuple[str, ...] = (),
              env: dict[str, str] | None = None) -> NodeProcess:
        need_binary()
        params_path = Path(params)
        if not params_path.is_absolute():
            params_path = ROOT / params_path
        full_env = dict(os.environ)
        full_env.update(ENV_SH)
        full_env["ROS_DOMAIN_ID"] = str(ros_domain_id)
        full_env.update(env or {})
        cmd = [str(BINARY), "node", "--params", str(params_path), *args]
        p = NodeProcess(cmd, full_env, tmp_path / f"pdfactor_node_{len(started)}.log")
        started.append(p)
        return p

    yield start
    for p in started:
        p.stop()


@pytest.fixture
def bridge_env(request, rclpy_context, ros_domain_id, tmp_path):
    """Factory: bridge_env(obstacles=(), params=config/sim_bridge.yaml, monitor=None,
    env_extra=None) -> (cell, client, bridge process): the simulated cell and a `pdfactor
    bridge` in its loop (tests/ros/bridge_cell.py). Stops both at teardown."""
    from bridge_cell import start_bridge

    started = []

    def start(**kw):
        out = start_bridge(started, rclpy_context, ros_domain_id, tmp_path, **kw)
        request.node._pdfactor_nodes = [p for _, p in started]
        return out

    yield start
    for cell, proc in started:
        proc.stop()
        cell.stop()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    nodes = getattr(item, "_pdfactor_nodes", None)
    if rep.failed and nodes and not getattr(item, "_pdfactor_logs_attached", False):
        item._pdfactor_logs_attached = True
        for i, p in enumerate(nodes):
            state = "running" if p.alive() else f"exited {p.proc.returncode}"
            rep.sections.append((f"pdfactor node {i} log ({state}; {' '.join(p.cmd)})",
                                 p.log_text()[-20000:]))
