"""pytest fixtures for groot-ros tests (registered as the ``groot_ros`` pytest11 plugin).

* ``domain_id``: a ROS domain id unique to the test, partitioned per xdist worker (safe under ``-n 2``).
* :func:`module_domain_id`: the domain for a module-scoped graph; xdist builds such a fixture once per worker, so
  one fixed id would put two workers' graphs on one domain.
* ``ros_context``: a fresh, initialised ``rclpy.Context`` on that domain, shut down after the test.
* ``ros_env``: the environment for a subprocess on that domain (localhost discovery, the project profile).
* ``spawn_node``: starts a node executable as a real process and stops it (SIGINT, then SIGKILL) at teardown.
* :func:`spin_until`: spin an executor until a condition holds or a timeout passes; never a fixed sleep.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence

import pytest

from groot_common.runtime import (configure_ros_environment, format_parameter, resolve_executable,
                                     ros_child_environment)

# In-process nodes of every test session get the project's DDS settings before rclpy is initialised.
configure_ros_environment()

# Domain ids: 40 per xdist worker from 10 up, then one per worker for module-scoped graphs; 10..169 stays
# inside the range Linux leaves for DDS ports.
DOMAINS_PER_WORKER = 40
FIRST_DOMAIN = 10
MAX_WORKERS = 3
_domain_counter = itertools.count()


def _worker_index(config) -> int:
    worker = getattr(config, "workerinput", {}).get("workerid", "gw0")
    index = int(worker[2:]) if worker.startswith("gw") else 0
    if index >= MAX_WORKERS:
        raise pytest.UsageError(f"xdist worker {worker}: the ROS domain ids are partitioned for at most "
                                f"{MAX_WORKERS} workers (-n {MAX_WORKERS})")
    return index


def module_domain_id(request) -> int:
    """A domain no per-test id uses, one per xdist worker (call from a module- or session-scoped fixture)."""
    return FIRST_DOMAIN + DOMAINS_PER_WORKER * MAX_WORKERS + _worker_index(request.config)


@pytest.fixture
def domain_id(request) -> int:
    worker = _worker_index(request.config)
    return FIRST_DOMAIN + DOMAINS_PER_WORKER * worker + next(_domain_counter) % DOMAINS_PER_WORKER


@pytest.fixture
def ros_context(domain_id):
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    yield context
    context.try_shutdown()


@pytest.fixture
def ros_env(domain_id) -> Dict[str, str]:
    return ros_child_environment(domain_id=domain_id)


def spin_until(executor, condition: Callable[[], bool], timeout: float = 15.0, step: float = 0.05) -> bool:
    """Spin ``executor`` until ``condition()`` is true; returns whether it became true within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=step)
    return condition()


class NodeProcess:
    """A node running as a subprocess, its combined output captured to a file."""

    def __init__(self, command: List[str], env: Dict[str, str], log_path: Path) -> None:
        self.command = command
        self.log_path = log_path
        self._log = open(log_path, "wb")
        self.process = subprocess.Popen(command, env=env, stdout=self._log, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL)

    def output(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")

    def wait_for_output(self, text: str, timeout: float = 15.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if self.process.poll() is not None:
                return text in self.output()
            time.sleep(0.05)
        return False

    def stop(self, timeout: float = 10.0) -> int:
        """SIGINT, wait, then SIGKILL; returns the exit code."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()
        return self.process.returncode


@pytest.fixture
def spawn_node(ros_env, tmp_path):
    started: List[NodeProcess] = []

    def spawn(package: str, executable: str, *, parameters: Optional[Dict[str, object]] = None,
              params_file: Optional[os.PathLike] = None, ros_args: Sequence[str] = (),
              env: Optional[Dict[str, str]] = None) -> NodeProcess:
        command = [resolve_executable(package, executable), "--ros-args"]
        if params_file is not None:
            command += ["--params-file", str(params_file)]
        for key, value in (parameters or {}).items():
            command += ["-p", f"{key}:={format_parameter(value)}"]
        command += list(ros_args)
        node = NodeProcess(command, env or ros_env, tmp_path / f"{executable}-{len(started)}.log")
        started.append(node)
        return node

    yield spawn
    for node in started:
        node.stop()
