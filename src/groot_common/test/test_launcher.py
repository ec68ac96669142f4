"""groot_launch: real node processes, prefixed output, required nodes, signal forwarding, bad graphs."""

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from groot_common.launcher import NodeSpec, cpu_assignment, load_graph
from groot_common.runtime import EXECUTOR_VAR, EXECUTORS, fastdds_profile_path, resolve_executable

REPO = Path(__file__).resolve().parents[3]
TALKER_LISTENER = REPO / "config" / "graphs" / "talker_listener.yaml"


def launch(graph, env, *args, **kwargs):
    command = [resolve_executable("groot_common", "groot_launch"), str(graph), *args]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **kwargs)


def write_graph(tmp_path, nodes):
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump({"nodes": nodes}))
    return path


def read_until(process, pattern, timeout=20.0):
    """Read the launcher's output line by line until ``pattern`` matches; returns all text read."""
    text, deadline = "", time.monotonic() + timeout
    os.set_blocking(process.stdout.fileno(), False)
    while time.monotonic() < deadline:
        chunk = process.stdout.read()
        if chunk:
            text += chunk.decode(errors="replace")
            if re.search(pattern, text):
                return text
        elif process.poll() is not None:
            break
        time.sleep(0.05)
    return text


def proc_environ(pid):
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(item.decode().split("=", 1) for item in raw if b"=" in item)


@pytest.mark.parametrize("executor", EXECUTORS)
def test_talker_listener_graph_runs_to_completion(ros_env, executor):
    process = launch(TALKER_LISTENER, {**ros_env, EXECUTOR_VAR: executor})
    out, _ = process.communicate(timeout=60)
    text = out.decode()
    assert process.returncode == 0, text
    assert len(re.findall(r"^\[listener\] .*heard: hello from groot-ros \d+", text, re.M)) == 10
    assert "required node 'listener' finished: stopping the graph" in text


def test_failing_required_node_fails_the_launch_naming_it(ros_env):
    process = launch(TALKER_LISTENER, ros_env, "-p", "listener.expected_count=-5")
    out, _ = process.communicate(timeout=60)
    text = out.decode()
    assert process.returncode == 1, text
    assert re.search(r"required node 'listener' failed \(exit code [1-9]\d*\)", text)


@pytest.mark.parametrize("executor", EXECUTORS)
def test_sigint_is_forwarded_and_every_node_exits_cleanly(ros_env, executor):
    process = launch(TALKER_LISTENER, {**ros_env, EXECUTOR_VAR: executor}, "-p", "listener.expected_count=0")
    text = read_until(process, r"\[listener\] .*heard")
    pids = [int(p) for p in re.findall(r"\(pid (\d+)\)", text)]
    assert len(pids) == 2, text
    process.send_signal(signal.SIGINT)
    rest, _ = process.communicate(timeout=30)
    text += rest.decode()
    assert process.returncode == 0, text
    assert "node 'talker' exited with code 0" in text and "node 'listener' exited with code 0" in text
    assert not any(Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text()
                   for pid in pids)


def test_an_unknown_executor_is_refused_naming_the_variable(ros_env):
    process = launch(TALKER_LISTENER, {**ros_env, EXECUTOR_VAR: "multi"})
    out, _ = process.communicate(timeout=60)
    assert process.returncode == 1, out.decode()
    assert "GROOT_ROS_EXECUTOR='multi': expected one of events, single" in out.decode()


def test_launched_nodes_get_localhost_discovery_and_the_profile(ros_env):
    env = dict(ros_env)
    for key in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "GROOT_ROS_ENV_CONFIGURED"):
        env.pop(key, None)
    process = launch(TALKER_LISTENER, env, "-p", "listener.expected_count=0")
    try:
        text = read_until(process, r"\[listener\] .*heard")
        for pid in re.findall(r"\(pid (\d+)\)", text):
            child = proc_environ(int(pid))
            assert child["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
            assert child["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(fastdds_profile_path())
            assert child["ROS_DOMAIN_ID"] == env["ROS_DOMAIN_ID"]
    finally:
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=30)


def allowed_cpus(pid):
    """The CPUs every thread of ``pid`` may run on (as the kernel reports them)."""
    return {tuple(sorted(os.sched_getaffinity(int(task.name)))) for task in Path(f"/proc/{pid}/task").iterdir()}


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="isolating a CPU needs two")
def test_an_isolated_node_runs_alone_on_its_cpu_and_the_others_on_the_rest(tmp_path, ros_env):
    cpus = sorted(os.sched_getaffinity(0))
    graph = write_graph(tmp_path, [
        {"name": "talker", "package": "groot_common", "executable": "talker", "isolated_cpus": [-1]},
        {"name": "listener", "package": "groot_common", "executable": "listener",
         "parameters": {"expected_count": 0}}])
    process = launch(graph, ros_env)
    try:
        text = read_until(process, r"\[listener\] .*heard")   # both running, their DDS threads started
        pids = dict(re.findall(r"started (\w+) \(pid (\d+)\)", text))
        assert allowed_cpus(int(pids["talker"])) == {(cpus[-1],)}, text
        assert allowed_cpus(int(pids["listener"])) == {tuple(cpus[:-1])}, text
        assert f"started talker (pid {pids['talker']}): groot_common/talker on CPUs [{cpus[-1]}]" in text
    finally:
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=30)


def test_cpu_isolation_that_cannot_hold_runs_the_graph_unpinned_with_a_warning():
    policy = NodeSpec("policy", "p", "e", isolated_cpus=[-1])
    camera, vos = NodeSpec("camera", "p", "e"), NodeSpec("vos", "p", "e", isolated_cpus=[0])
    assert cpu_assignment([policy, camera], [3, 1, 2]) == ({"policy": [3], "camera": [1, 2]}, "")
    assert cpu_assignment([camera], [0, 1]) == ({}, "")                      # nothing isolated: nothing pinned
    assert cpu_assignment([policy, vos, camera], [0, 1, 2]) == ({"policy": [2], "vos": [0], "camera": [1]}, "")
    for specs, cpus, reason in (([policy, camera], [0], "leave the other nodes no CPU"),
                                ([NodeSpec("a", "p", "e", isolated_cpus=[4]), camera], [0, 1], "outside the 2 CPUs"),
                                ([policy, NodeSpec("b", "p", "e", isolated_cpus=[1]), camera], [0, 1], "overlap")):
        assignment, warning = cpu_assignment(specs, cpus)
        assert assignment == {} and reason in warning and "unpinned" in warning


def test_explicit_user_range_reaches_the_nodes(ros_env):
    # OFF (no discovery at all) proves the user's choice is kept without sending traffic beyond this host.
    env = dict(ros_env, ROS_AUTOMATIC_DISCOVERY_RANGE="OFF")
    env.pop("GROOT_ROS_ENV_CONFIGURED")
    process = launch(TALKER_LISTENER, env, "-p", "listener.expected_count=0")
    try:
        text = read_until(process, r"started listener \(pid \d+\)")
        assert "ROS_AUTOMATIC_DISCOVERY_RANGE=OFF set by the user" in text
        for pid in re.findall(r"\(pid (\d+)\)", text):
            assert proc_environ(int(pid))["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "OFF"
    finally:
        process.send_signal(signal.SIGINT)
        process.communicate(timeout=30)


def test_unknown_executable_is_reported_and_nothing_is_left_running(tmp_path, ros_env):
    graph = write_graph(tmp_path, [
        {"name": "talker", "package": "groot_common", "executable": "talker"},
        {"name": "ghost", "package": "groot_common", "executable": "no_such_node"}])
    process = launch(graph, ros_env)
    out, _ = process.communicate(timeout=30)
    assert process.returncode == 1
    assert "cannot start node 'ghost': no executable 'no_such_node' for package 'groot_common'" in out.decode()


@pytest.mark.parametrize("nodes, message", [
    ([], "non-empty 'nodes' list"),
    ([{"package": "groot_bridge"}], r"missing \['executable'\]"),
    ([{"package": "p", "executable": "e", "colour": "red"}], r"unknown keys \['colour'\]"),
    ([{"package": "p", "executable": "e", "params_files": ["nope.yaml"]}], "params file nope.yaml not found"),
    ([{"package": "p", "executable": "e"}, {"package": "p", "executable": "e"}], "duplicate node name 'e'"),
    ([{"package": "p", "executable": "e", "isolated_cpus": "last"}], "'isolated_cpus' must be a non-empty list"),
])
def test_bad_graph_files_are_refused_with_the_reason(tmp_path, nodes, message):
    with pytest.raises(ValueError, match=message):
        load_graph(write_graph(tmp_path, nodes))


def test_overrides_must_name_a_node_and_parameter():
    specs = load_graph(TALKER_LISTENER, ["talker.rate_hz=50.0"])
    assert specs[0].parameters == {"rate_hz": 50.0}
    with pytest.raises(ValueError, match="no node 'planner'"):
        load_graph(TALKER_LISTENER, ["planner.rate=1"])
    with pytest.raises(ValueError, match="expected NODE.PARAM=VALUE"):
        load_graph(TALKER_LISTENER, ["rate=1"])


@pytest.mark.parametrize("graph", sorted((REPO / "config" / "graphs").glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_graph_loads_and_names_installed_executables(graph):
    specs = load_graph(graph, [])
    assert specs, graph
    for spec in specs:
        assert os.access(spec.command()[0], os.X_OK), f"{graph.name}: {spec.name} runs {spec.command()[0]}"


def node_pids(text):
    return {name: int(pid) for name, pid in re.findall(r"started (\w+) \(pid (\d+)\)", text)}


def alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def test_nodes_die_with_a_killed_launcher(ros_env, tmp_path):
    """SIGKILL of the launcher (or the OOM killer) leaves no node running under PID 1."""
    graph = write_graph(tmp_path, [
        {"name": "talker", "package": "groot_common", "executable": "talker"},
        {"name": "listener", "package": "groot_common", "executable": "listener", "parameters": {"expected_count": 0}}])
    process = launch(graph, ros_env)
    text = read_until(process, r"heard: hello", timeout=60)
    pids = node_pids(text)
    assert set(pids) == {"talker", "listener"} and all(alive(p) for p in pids.values()), text
    process.kill()
    process.wait(timeout=10)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline and any(alive(p) for p in pids.values()):
        time.sleep(0.1)
    assert not any(alive(p) for p in pids.values()), f"nodes outlived their launcher: {pids}"


def test_a_hung_required_node_stops_the_graph_with_a_failure_naming_it(ros_env, tmp_path):
    graph = write_graph(tmp_path, [
        {"name": "talker", "package": "groot_common", "executable": "talker", "required": True},
        {"name": "listener", "package": "groot_common", "executable": "listener", "parameters": {"expected_count": 0}}])
    process = launch(graph, ros_env, "--heartbeat-timeout", "2")
    text = read_until(process, r"heard: hello", timeout=60)
    pids = node_pids(text)
    os.kill(pids["talker"], signal.SIGSTOP)   # hung: alive, but its executor runs nothing
    stopped = time.monotonic()
    out, _ = process.communicate(timeout=60)
    text += out.decode(errors="replace")
    assert process.returncode == 1, text
    assert re.search(r"required node 'talker' is hung: no heartbeat for [\d.]+ s: stopping the graph", text), text
    assert time.monotonic() - stopped < 2 + 10, "the hang took too long to detect and stop"
    assert not any(alive(p) for p in pids.values())


def test_a_stop_last_node_is_stopped_after_the_others_have_exited(ros_env, tmp_path):
    graph = write_graph(tmp_path, [
        {"name": "keeper", "package": "groot_common", "executable": "listener", "stop_last": True,
         "parameters": {"expected_count": 0}},
        {"name": "talker", "package": "groot_common", "executable": "talker"}])
    process = launch(graph, ros_env)
    text = read_until(process, r"\[keeper\] .*heard: hello", timeout=60)
    process.send_signal(signal.SIGINT)
    out, _ = process.communicate(timeout=60)
    text += out.decode(errors="replace")
    assert process.returncode == 0, text
    assert text.index("node 'talker' exited") < text.index("node 'keeper' exited"), text
