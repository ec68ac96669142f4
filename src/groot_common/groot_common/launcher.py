"""``groot_launch``: start a graph of nodes as processes (``ros2 launch`` is not on PyPI, docs/architecture.md).

A graph file (``config/graphs/NAME.yaml``)::

    nodes:
      - name: listener              # node name (remapped with __node:=, so parameter files key on it)
        package: groot_bridge
        executable: listener
        params_files: [../talker_listener.yaml]   # relative to the graph file
        parameters: {expected_count: 10}          # -p overrides, after the files
        ros_args: []                              # anything else for --ros-args
        required: true                            # its exit ends the whole graph
        isolated_cpus: [-1]                       # this node alone on these CPUs, every other node on the rest
        stop_last: true                           # stopped once the others have exited (a recorder: it takes
                                                  # what they sent last)

Every node gets the project's ROS environment (localhost discovery, the Fast DDS profile), its output
prefixed with ``[name]``. SIGINT/SIGTERM are forwarded as SIGINT; nodes still running after the shutdown
timeout get SIGTERM, then SIGKILL. When a required node exits the rest are stopped; the launcher exits
non-zero, naming the node, if that exit was a failure.

Supervision (docs/safety.md): every node dies with the launcher (SIGKILL of the launcher, or the OOM killer,
leaves none running: ``runtime.die_with_parent``), and every node beats on a pipe from its executor
(``runtime.start_heartbeat``); a required node whose beats stop for ``--heartbeat-timeout`` seconds (stopped,
deadlocked, stuck in a callback) is reported as hung and the graph stops with exit code 1, naming it.

``isolated_cpus`` gives a node CPUs of its own, as ``isolcpus`` and ros2_control's ``cpu_affinity`` do for a
control loop: indices into the CPUs the launcher may use (negative from the last), and the nodes without the key
run on the CPUs no node isolates. Where that would leave them none, the graph runs unpinned, with a warning.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import yaml

from groot_common.config_files import find_config, read_yaml
from groot_common.runtime import (HEARTBEAT_FD_VAR, PARENT_PID_VAR, die_with_parent, format_parameter,
                                  resolve_executable, ros_child_environment)

LOG = logging.getLogger("groot.launch")
LAST_GRACE_S = 0.5   # between the other nodes' exit and stopping the stop_last ones
NODE_KEYS = {"name", "package", "executable", "params_files", "parameters", "ros_args", "required", "env",
             "isolated_cpus", "stop_last"}


@dataclass
class NodeSpec:
    name: str
    package: str
    executable: str
    params_files: List[Path] = field(default_factory=list)
    parameters: Dict[str, object] = field(default_factory=dict)
    ros_args: List[str] = field(default_factory=list)
    required: bool = False
    env: Dict[str, str] = field(default_factory=dict)
    isolated_cpus: List[int] = field(default_factory=list)   # indices into the launcher's CPUs, negative from the end
    stop_last: bool = False   # at shutdown, stopped after the other nodes have exited (and LAST_GRACE_S more)

    def command(self) -> List[str]:
        command = [resolve_executable(self.package, self.executable), "--ros-args", "-r", f"__node:={self.name}"]
        for path in self.params_files:
            command += ["--params-file", str(path)]
        for key, value in self.parameters.items():
            command += ["-p", f"{key}:={format_parameter(value)}"]
        return command + list(self.ros_args)


def load_graph(path: os.PathLike, overrides: Sequence[str] = ()) -> List[NodeSpec]:
    """Parse and validate a graph file; ``overrides`` are ``node.param=value`` strings (YAML values)."""
    path = Path(path)
    document = read_yaml(path, "graph file")
    if not isinstance(document, dict) or not isinstance(document.get("nodes"), list) or not document["nodes"]:
        raise ValueError(f"graph file {path}: expected a mapping with a non-empty 'nodes' list")
    specs: List[NodeSpec] = []
    for index, entry in enumerate(document["nodes"]):
        where = f"graph file {path}, nodes[{index}]"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected a mapping")
        unknown = set(entry) - NODE_KEYS
        if unknown:
            raise ValueError(f"{where}: unknown keys {sorted(unknown)}, expected some of {sorted(NODE_KEYS)}")
        missing = [k for k in ("package", "executable") if not entry.get(k)]
        if missing:
            raise ValueError(f"{where}: missing {missing}")
        params_files = []
        for file_name in entry.get("params_files") or []:
            resolved = (path.parent / file_name).resolve()
            if not resolved.is_file():
                raise ValueError(f"{where}: params file {file_name} not found (looked at {resolved})")
            params_files.append(resolved)
        parameters = entry.get("parameters") or {}
        if not isinstance(parameters, dict):
            raise ValueError(f"{where}: 'parameters' must be a mapping of name: value")
        spec = NodeSpec(name=str(entry.get("name") or entry["executable"]), package=str(entry["package"]),
                        executable=str(entry["executable"]), params_files=params_files,
                        parameters=dict(parameters), ros_args=[str(a) for a in entry.get("ros_args") or []],
                        required=bool(entry.get("required", False)),
                        env={str(k): str(v) for k, v in (entry.get("env") or {}).items()},
                        isolated_cpus=cpu_indices(entry.get("isolated_cpus"), where),
                        stop_last=bool(entry.get("stop_last", False)))
        if spec.name in {s.name for s in specs}:
            raise ValueError(f"{where}: duplicate node name {spec.name!r}")
        specs.append(spec)
    by_name = {s.name: s for s in specs}
    for override in overrides:
        target, sep, value = override.partition("=")
        node_name, dot, param = target.partition(".")
        if not sep or not dot or not param:
            raise ValueError(f"override {override!r}: expected NODE.PARAM=VALUE")
        if node_name not in by_name:
            raise ValueError(f"override {override!r}: no node {node_name!r} in {path} ({sorted(by_name)})")
        by_name[node_name].parameters[param] = yaml.safe_load(value)
    return specs


def cpu_indices(value, where: str) -> List[int]:
    if value is None:
        return []
    if not isinstance(value, list) or not value or not all(isinstance(v, int) and not isinstance(v, bool)
                                                           for v in value):
        raise ValueError(f"{where}: 'isolated_cpus' must be a non-empty list of CPU indices (negative from the "
                         f"last), got {value!r}")
    return list(value)


def cpu_assignment(specs: Sequence[NodeSpec], available: Sequence[int]) -> Tuple[Dict[str, List[int]], str]:
    """Each node's CPUs (empty: all of them) under the specs' ``isolated_cpus``, and a warning when the
    isolation cannot be kept. ``available``: the CPUs this process may run on."""
    cpus = sorted(available)
    chosen: Dict[str, List[int]] = {}
    for spec in specs:
        if spec.isolated_cpus:
            out_of_range = [i for i in spec.isolated_cpus if not -len(cpus) <= i < len(cpus)]
            if out_of_range:
                return {}, (f"{spec.name}: isolated_cpus {spec.isolated_cpus} outside the {len(cpus)} CPUs "
                            f"available ({cpus}); running every node unpinned")
            chosen[spec.name] = sorted({cpus[i] for i in spec.isolated_cpus})
    if not chosen:
        return {}, ""
    taken = [c for name in chosen for c in chosen[name]]
    if len(taken) != len(set(taken)):
        return {}, f"isolated_cpus overlap between nodes ({chosen}); running every node unpinned"
    rest = [c for c in cpus if c not in taken]
    if not rest:
        return {}, (f"isolated_cpus {taken} would leave the other nodes no CPU of the {len(cpus)} available; "
                    "running every node unpinned")
    return {spec.name: chosen.get(spec.name, rest) for spec in specs}, ""


def pin_process(pid: int, cpus: Sequence[int]) -> None:
    """Every thread of ``pid`` onto ``cpus`` (threads it starts later inherit their creator's CPUs)."""
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            os.sched_setaffinity(int(task.name), cpus)
        except ProcessLookupError:   # a thread that has just ended
            pass


class RunningNode:
    def __init__(self, spec: NodeSpec, env: Dict[str, str], out, lock: threading.Lock,
                 cpus: Sequence[int] = ()) -> None:
        self.spec = spec
        node_env = dict(env)
        node_env.update(spec.env)
        beats_read, beats_write = os.pipe()
        node_env[HEARTBEAT_FD_VAR] = str(beats_write)
        node_env[PARENT_PID_VAR] = str(os.getpid())
        try:
            self.process = subprocess.Popen(spec.command(), env=node_env, stdout=subprocess.PIPE,
                                            stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            pass_fds=(beats_write,),
                                            start_new_session=True)  # a terminal's Ctrl-C reaches only us
        finally:
            os.close(beats_write)
        if cpus:   # right after exec, before the node's interpreter has started any thread of its own
            pin_process(self.process.pid, cpus)
        self.last_beat: Optional[float] = None    # monotonic time of the newest heartbeat (None: none yet)
        self.hung_reported = False
        self.reader = threading.Thread(target=self._forward, args=(out, lock), daemon=True)
        self.reader.start()
        self.beats = threading.Thread(target=self._listen, args=(beats_read,), daemon=True)
        self.beats.start()

    def _listen(self, fd: int) -> None:
        with os.fdopen(fd, "rb", buffering=0) as beats:
            while beats.read(64):
                self.last_beat = time.monotonic()

    def silent_for(self, now: float) -> float:
        """Seconds since the newest heartbeat (0 before the first: a node still starting is not hung)."""
        return 0.0 if self.last_beat is None else now - self.last_beat

    def _forward(self, out, lock: threading.Lock) -> None:
        prefix = f"[{self.spec.name}] ".encode()
        for line in iter(self.process.stdout.readline, b""):
            with lock:
                out.write(prefix + line if line.endswith(b"\n") else prefix + line + b"\n")
                out.flush()
        self.process.stdout.close()

    def signal(self, signum: int) -> None:
        if self.process.poll() is None:
            try:
                self.process.send_signal(signum)
            except ProcessLookupError:
                pass


class GraphLauncher:
    def __init__(self, specs: Sequence[NodeSpec], *, domain_id: Optional[int] = None,
                 shutdown_timeout: float = 10.0, heartbeat_timeout: float = 30.0, out=None) -> None:
        self.specs = list(specs)
        self.shutdown_timeout = shutdown_timeout
        self.heartbeat_timeout = heartbeat_timeout
        self.env = ros_child_environment(domain_id=domain_id, PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
        self.out = out if out is not None else sys.stdout.buffer
        self.lock = threading.Lock()
        self.nodes: List[RunningNode] = []
        self._reported: set = set()
        self._stop_requested = threading.Event()

    def say(self, text: str) -> None:
        with self.lock:
            self.out.write(f"[launch] {text}\n".encode())
            self.out.flush()

    def _report_exit(self, node: RunningNode) -> bool:
        """Log a node's exit once; returns False when it was already reported."""
        if node.spec.name in self._reported:
            return False
        self._reported.add(node.spec.name)
        self.say(f"node {node.spec.name!r} exited with code {node.process.returncode}")
        return True

    def request_stop(self, signum=None, frame=None) -> None:
        self._stop_requested.set()

    def run(self) -> int:
        """Start every node, supervise, shut down; returns the launcher's exit code."""
        cpus, warning = cpu_assignment(self.specs, os.sched_getaffinity(0))
        if warning:
            self.say(f"warning: {warning}")
        for spec in self.specs:
            try:
                self.nodes.append(RunningNode(spec, self.env, self.out, self.lock, cpus.get(spec.name, ())))
            except (OSError, ValueError) as error:  # FileNotFoundError from resolve_executable included
                self.say(f"cannot start node {spec.name!r}: {error}")
                self.shutdown()
                return 1
            pinned = f" on CPUs {cpus[spec.name]}" if spec.name in cpus else ""
            self.say(f"started {spec.name} (pid {self.nodes[-1].process.pid}): {spec.package}/{spec.executable}"
                     f"{pinned}")
        exit_code = 0
        while not self._stop_requested.is_set():
            running = 0
            for node in self.nodes:
                code = node.process.poll()
                if code is None:
                    running += 1
                    silent = node.silent_for(time.monotonic())
                    if silent > self.heartbeat_timeout and not node.hung_reported:
                        node.hung_reported = True
                        what = "required node" if node.spec.required else "node"
                        self.say(f"{what} {node.spec.name!r} is hung: no heartbeat for {silent:.1f} s"
                                 + (": stopping the graph" if node.spec.required else ""))
                        if node.spec.required:
                            exit_code = 1
                            self._stop_requested.set()
                    continue
                if not self._report_exit(node):
                    continue
                if node.spec.required:
                    if code != 0:
                        self.say(f"required node {node.spec.name!r} failed (exit code {code}): stopping the graph")
                        exit_code = 1
                    else:
                        self.say(f"required node {node.spec.name!r} finished: stopping the graph")
                    self._stop_requested.set()
            if running == 0:
                break
            time.sleep(0.05)
        self.shutdown()
        return exit_code

    def shutdown(self) -> None:
        first = [n for n in self.nodes if not n.spec.stop_last]
        self._stop(first)
        for node in first:
            node.process.wait()
            self._report_exit(node)
        last = [n for n in self.nodes if n.spec.stop_last and n.process.poll() is None]
        if last:   # what the others sent last is still on its way to them (a recorder's final messages)
            time.sleep(LAST_GRACE_S)
            self._stop(last)
        for node in self.nodes:
            node.process.wait()
            node.reader.join(timeout=2.0)
            self._report_exit(node)

    def _stop(self, nodes: Sequence[RunningNode]) -> None:
        for node in nodes:   # a hung node cannot stop cleanly (a stopped one would not even see SIGINT)
            node.signal(signal.SIGKILL if node.hung_reported else signal.SIGINT)
        for escalation in (signal.SIGTERM, signal.SIGKILL):
            deadline = time.monotonic() + self.shutdown_timeout
            while time.monotonic() < deadline and any(n.process.poll() is None for n in nodes):
                time.sleep(0.05)
            stuck = [n for n in nodes if n.process.poll() is None]
            if not stuck:
                break
            self.say(f"sending {escalation.name} to {[n.spec.name for n in stuck]}")
            for node in stuck:
                node.signal(escalation)


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_launch", description=__doc__.split("\n")[0])
    parser.add_argument("graph", help="graph YAML, e.g. config/graphs/talker_listener.yaml; outside the checkout "
                        "the installed one of that path or name (share/groot_common/config/graphs/)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a node parameter (repeatable)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID for every node")
    parser.add_argument("--shutdown-timeout", type=float, default=10.0,
                        help="seconds to wait after SIGINT before escalating (default 10)")
    parser.add_argument("--heartbeat-timeout", type=float, default=30.0,
                        help="seconds without a node's heartbeat before it counts as hung (default 30)")
    parser.add_argument("--dry-run", action="store_true", help="print the node commands and exit")
    args = parser.parse_args(argv)
    die_with_parent()   # under groot_eval: a killed evaluation takes its graph with it
    logging.basicConfig(level=logging.INFO, format="[launch] %(message)s")
    try:
        specs = load_graph(find_config(args.graph), args.param)
        if args.dry_run:
            for spec in specs:
                print(f"{spec.name}: {' '.join(spec.command())}")
            sys.exit(0)
    except (ValueError, FileNotFoundError) as error:
        sys.exit(f"groot_launch: {error}")
    launcher = GraphLauncher(specs, domain_id=args.domain_id, shutdown_timeout=args.shutdown_timeout,
                             heartbeat_timeout=args.heartbeat_timeout)
    signal.signal(signal.SIGINT, launcher.request_stop)
    signal.signal(signal.SIGTERM, launcher.request_stop)
    sys.exit(launcher.run())


if __name__ == "__main__":
    main()
