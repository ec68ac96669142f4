"""The ROS environment every groot-ros entry point sets up before ``rclpy.init`` (docs/architecture.md).

One place decides how a process of this project talks DDS:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the user chose a range explicitly (then the range in
  force is logged, so widening it is always deliberate and visible);
* ``FASTRTPS_DEFAULT_PROFILES_FILE`` points at the project's Fast DDS profile (16 MiB shared memory,
  loopback-only UDP, quick discovery) unless the user named another profile file;
* ``ROS_LOG_DIR`` gets a default, because rclpy cannot initialise logging without ``HOME`` or it.

It also decides how a node process runs: :func:`run_node` spins rclpy's EventsExecutor (``GROOT_ROS_EXECUTOR=single``
for the SingleThreadedExecutor; timer and subscription callbacks run on the spinning thread either way) and every
node package limits numpy's BLAS to one thread (:func:`single_threaded_blas`).

Nodes call :func:`run_node`; tools, tests and the launcher call :func:`configure_ros_environment` (for this
process) or :func:`ros_child_environment` (for a process they spawn).
"""

from __future__ import annotations

import gc
import logging
import os
import shutil
import sys
import tempfile
from dataclasses import MISSING, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Mapping, MutableMapping, Optional, Sequence, Type, TypeVar

LOG = logging.getLogger("groot.runtime")

DISCOVERY_RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PROFILE_VAR = "FASTRTPS_DEFAULT_PROFILES_FILE"
#: Set by the project itself on every process it configures; children inherit it, so a nested entry point
#: can tell an inherited setting from one the user chose.
CONFIGURED_MARKER_VAR = "GROOT_ROS_ENV_CONFIGURED"
#: ``GROOT_FASTDDS_PROFILE=default`` runs with Fast DDS' built-in transports (the transport benchmark's
#: baseline); any other value is a profile path used instead of the project's.
PROFILE_OVERRIDE_VAR = "GROOT_FASTDDS_PROFILE"
VALID_DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF")
#: ``GROOT_ROS_EXECUTOR``: the executor every node process spins — ``events`` (the default: rclpy's
#: EventsExecutor, callbacks dispatched from C++ as their events arrive) or ``single`` (rclpy's
#: SingleThreadedExecutor, which rebuilds its wait set in Python on every wake-up: ~1-5 ms more CPU per frame
#: per node, bench/results/latency/latency_events_vs_single.md).
EXECUTOR_VAR = "GROOT_ROS_EXECUTOR"
EXECUTORS = ("events", "single")
DEFAULT_EXECUTOR = "events"
SPIN_SLICE_S = 1.0
#: Set by a supervisor (groot_launch, groot_eval) for its children: its pid. The child dies with it
#: (:func:`die_with_parent`), so a killed supervisor (SIGKILL, the OOM killer) leaves no node running.
PARENT_PID_VAR = "GROOT_PARENT_PID"
#: Set by groot_launch: a pipe's write end; run_node writes a beat to it every HEARTBEAT_PERIOD_S from the node's
#: executor, so the launcher can tell a hung node (stopped, deadlocked, a callback that never returns) from a busy one.
HEARTBEAT_FD_VAR = "GROOT_HEARTBEAT_FD"
HEARTBEAT_PERIOD_S = 0.5
PR_SET_PDEATHSIG = 1
BLAS_THREADS_VAR = "OPENBLAS_NUM_THREADS"


def fastdds_profile_path() -> Path:
    """The project's Fast DDS profile, shipped inside this package (a copy of ``config/fastdds.xml``)."""
    path = Path(str(resources.files("groot_common").joinpath("data", "fastdds.xml")))
    if not path.is_file():
        raise FileNotFoundError(f"groot-ros Fast DDS profile missing: expected {path} (reinstall groot_common)")
    return path


def default_log_dir(env: Mapping[str, str]) -> str:
    if env.get("ROS_HOME"):
        return str(Path(env["ROS_HOME"]) / "log")
    if env.get("HOME"):
        return str(Path(env["HOME"]) / ".ros" / "log")
    return str(Path(tempfile.gettempdir()) / "groot_ros_log")


def configure_ros_environment(env: Optional[MutableMapping[str, str]] = None) -> MutableMapping[str, str]:
    """Apply the project's DDS and logging defaults to ``env`` (``os.environ`` by default) and return it.

    Call before ``rclpy.init``. Values the user set explicitly are kept and logged; values this function set
    earlier in a parent process are recognised through :data:`CONFIGURED_MARKER_VAR` and kept silently.
    """
    env = os.environ if env is None else env
    inherited = env.get(CONFIGURED_MARKER_VAR) == "1"

    chosen_range = env.get(DISCOVERY_RANGE_VAR)
    if not chosen_range:
        env[DISCOVERY_RANGE_VAR] = "LOCALHOST"
    elif chosen_range not in VALID_DISCOVERY_RANGES:
        raise ValueError(
            f"{DISCOVERY_RANGE_VAR}={chosen_range!r}: expected one of {', '.join(VALID_DISCOVERY_RANGES)}")
    elif chosen_range != "LOCALHOST" and not inherited:
        LOG.warning("%s=%s set by the user: DDS discovery is NOT limited to this host",
                    DISCOVERY_RANGE_VAR, chosen_range)

    override = env.get(PROFILE_OVERRIDE_VAR, "")
    if override == "default":
        env.pop(PROFILE_VAR, None)
    elif override:
        if not Path(override).is_file():
            raise FileNotFoundError(f"{PROFILE_OVERRIDE_VAR}={override}: expected an existing Fast DDS XML file")
        env[PROFILE_VAR] = override
    elif not env.get(PROFILE_VAR):
        env[PROFILE_VAR] = str(fastdds_profile_path())
    elif not inherited and Path(env[PROFILE_VAR]) != fastdds_profile_path():
        LOG.info("%s=%s set by the user: using that Fast DDS profile instead of the project's",
                 PROFILE_VAR, env[PROFILE_VAR])

    if not env.get("ROS_LOG_DIR"):
        env["ROS_LOG_DIR"] = default_log_dir(env)
    env[CONFIGURED_MARKER_VAR] = "1"
    return env


def ros_child_environment(domain_id: Optional[int] = None,
                          base: Optional[Mapping[str, str]] = None,
                          **overrides: str) -> dict:
    """Environment for a process this project spawns: a copy of ``base`` configured like this process.

    The wheels' bootstrap variables (``LD_LIBRARY_PATH`` and ``_ROS_WHEELS_BOOTSTRAP_COMPLETE``) travel
    together because ``base`` is copied whole (a child with only the second cannot load rcl).
    """
    env = dict(os.environ if base is None else base)
    env.update(overrides)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(int(domain_id))
    configure_ros_environment(env)
    return env


def resolve_executable(package: str, executable: str) -> str:
    """Path of a node executable: ``<prefix>/lib/<package>/<exe>`` (colcon, as ``ros2 run`` finds it), else a
    console script on ``PATH`` or beside this interpreter (pip install)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_prefix
        candidate = os.path.join(get_package_prefix(package), "lib", package, executable)
        if os.access(candidate, os.X_OK):
            return candidate
    except (ImportError, LookupError, OSError, ValueError):
        pass  # no ament index (AMENT_PREFIX_PATH unset) or package not indexed: fall back to console scripts
    beside_python = Path(sys.executable).parent / executable
    if os.access(beside_python, os.X_OK):
        return str(beside_python)
    found = shutil.which(executable)
    if found:
        return found
    raise FileNotFoundError(
        f"no executable {executable!r} for package {package!r}: expected lib/{package}/{executable} under an "
        f"AMENT_PREFIX_PATH entry or a console script on PATH (run the README's set-up)")


def format_parameter(value: object) -> str:
    """A Python value as a ``-p name:=value`` string (YAML syntax, as rcl parses it)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return "'" + value.replace("'", "''") + "'"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(format_parameter(v) for v in value) + "]"
    return repr(value)


def describe(description: str, *, min: Optional[float] = None, max: Optional[float] = None,
             step: Optional[float] = None, read_only: bool = False, integer: bool = False):
    """A ``ParameterDescriptor`` with a description and, when bounds are given, a range.

    ``integer=True`` gives an ``IntegerRange`` (for int parameters), otherwise a ``FloatingPointRange``.
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if min is not None or max is not None:
        if min is None or max is None:
            raise ValueError(f"parameter range for {description!r}: expected both min and max")
        if integer:
            descriptor.integer_range = [IntegerRange(from_value=int(min), to_value=int(max),
                                                     step=int(step or 0))]
        else:
            descriptor.floating_point_range = [FloatingPointRange(from_value=float(min), to_value=float(max),
                                                                  step=float(step or 0.0))]
    return descriptor


def parameter(default: Any, description: str, *, min: Optional[float] = None, max: Optional[float] = None,
              choices: Sequence[str] = (), read_only: bool = True):
    """A node parameter as a dataclass field: its default, description, range and allowed values, declared by
    :func:`declare_parameters`. A node's parameters are then one typed dataclass (STYLE: declared once)."""
    return field(default=default, metadata={"description": description, "min": min, "max": max,
                                            "choices": tuple(choices), "read_only": read_only})


Parameters = TypeVar("Parameters")


def declare_parameters(node, cls: Type[Parameters]) -> Parameters:
    """Declare every field of the dataclass ``cls`` (made with :func:`parameter`) on ``node`` and return an
    instance with the values given (``--ros-args -p``, a params file) or the defaults. A value outside ``choices`` is
    refused naming the parameter and what it expected (rclpy checks the ranges)."""
    values = {}
    for f in fields(cls):
        meta = f.metadata
        default = f.default if f.default is not MISSING else f.default_factory()
        text = meta["description"] + (f" ({' | '.join(meta['choices'])})" if meta["choices"] else "")
        descriptor = describe(text, min=meta["min"], max=meta["max"], read_only=meta["read_only"],
                              integer=isinstance(default, int) and not isinstance(default, bool))
        value = node.declare_parameter(f.name, default, descriptor).value
        if meta["choices"] and value not in meta["choices"]:
            raise ValueError(f"parameter {f.name} {value!r}: expected one of {', '.join(meta['choices'])}")
        values[f.name] = value
    return cls(**values)


def single_threaded_blas(env: Optional[MutableMapping[str, str]] = None) -> None:
    """One OpenBLAS thread for this process unless the user chose a count (``OPENBLAS_NUM_THREADS``).

    Must run before numpy loads OpenBLAS: the node packages' ``nodes/__init__.py`` call it. A node's numpy work is
    per-frame arrays of ~50k elements; OpenBLAS's default thread per core then splits each product and its caller
    spins waiting for a worker the other processes of the graph hold the CPU from (``vos_node`` on this 2-core
    machine: 39 ms of CPU per frame against 10 with one thread, bench/latency_bench.py)."""
    (os.environ if env is None else env).setdefault(BLAS_THREADS_VAR, "1")


#: CPython's GIL switch interval in a process whose realtime thread shares the GIL with a busy worker thread: at the
#: default 5 ms the realtime thread could wait that long for the GIL each time it wakes (period jitter).
REALTIME_SWITCH_INTERVAL_S = 0.0005


def raise_thread_priority(logger, priority: int, what: str, thread_id: int = 0) -> bool:
    """Run thread ``thread_id`` (native id; 0 = the calling thread) under SCHED_FIFO at ``priority``, as
    ros2_control's controller manager runs its loop. Needs CAP_SYS_NICE; without it ``logger`` warns and the
    thread stays on the default scheduler (False)."""
    try:
        os.sched_setscheduler(thread_id, os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as error:
        logger.warning(f"{what} thread: SCHED_FIFO priority {priority} refused ({error}); it runs on the default "
                       "scheduler")
        return False
    logger.info(f"{what} thread at SCHED_FIFO priority {priority}")
    return True


def executor_kind(env: Optional[Mapping[str, str]] = None) -> str:
    """The executor a node process spins (:data:`EXECUTOR_VAR`): ``events`` or ``single``."""
    kind = (os.environ if env is None else env).get(EXECUTOR_VAR, DEFAULT_EXECUTOR)
    if kind not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_VAR}={kind!r}: expected one of {', '.join(EXECUTORS)}")
    return kind


def freeze_start_up_objects() -> None:
    """Collect once, then exclude every object alive now (modules, torch, the weights, the node) from later
    collections (``gc.freeze``). Else a full collection, which Python starts every so often, walks all of them
    with the GIL held: 88–380 ms in a policy_node process (~200,000 objects), a pause of every thread of the
    node, its control timer included (frozen: 0.1 ms; docs/benchmarks.md)."""
    gc.collect()
    gc.freeze()


#: Set by :func:`run_node` once ``rclpy.init`` has run: from then on a SIGINT unwinds the node (its cleanup runs).
_rclpy_started = False


def exit_quietly_on_interrupt() -> None:
    """SIGINT before rclpy has installed its own handler (a node still importing torch or loading its checkpoint)
    ends the process with exit code 0 and no traceback, as SIGINT during spinning does. rclpy's handler, installed
    by ``rclpy.init``, calls this one too."""
    import signal

    def stop(signum, frame):
        if not _rclpy_started:
            # Still importing: nothing to clean up, and an exception raised now inside a C extension's import
            # (rclpy's pybind11 module) comes out as "ImportError: initialization failed" and exit code 1.
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            os._exit(0)
        raise SystemExit(0)

    signal.signal(signal.SIGINT, stop)


def die_with_parent(env: Optional[Mapping[str, str]] = None) -> None:
    """When a supervisor started this process (``GROOT_PARENT_PID``), end it with SIGTERM when the supervisor dies
    (Linux ``PR_SET_PDEATHSIG``), and at once if it has died already. A no-op elsewhere."""
    parent = (os.environ if env is None else env).get(PARENT_PID_VAR)
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
        LOG.warning("cannot ask to die with the supervisor (prctl errno %d)", ctypes.get_errno())
    if os.getppid() != int(parent):   # the supervisor died before the request took effect
        LOG.error("supervisor (pid %s) is gone: exiting", parent)
        os._exit(1)


def start_heartbeat(node, env: Optional[Mapping[str, str]] = None):
    """A timer on ``node`` that writes a beat to the supervisor's pipe (``GROOT_HEARTBEAT_FD``); None without one.
    It runs in the node's executor, so it stops when the executor is stuck."""
    fd = (os.environ if env is None else env).get(HEARTBEAT_FD_VAR)
    if not fd:
        return None
    fd = int(fd)
    os.set_blocking(fd, False)

    def beat() -> None:
        try:
            os.write(fd, b".")
        except (BlockingIOError, BrokenPipeError, OSError):   # a full pipe or a gone supervisor: nothing to do
            pass

    beat()
    return node.create_timer(HEARTBEAT_PERIOD_S, beat)


#: Set in a node's environment when :func:`run_node` moved it to another Python (so that one cannot move it again).
MOVED_FROM_VAR = "GROOT_MOVED_FROM"


class RunInInterpreter(Exception):
    """Raised while a node is built: it must run in another Python (a simulator with a venv of its own).
    :func:`run_node` then shuts rclpy down and replaces the process with ``python -m module`` and the same
    arguments (same pid, so the launcher's supervision and heartbeat pipe carry over)."""

    def __init__(self, python: os.PathLike, module: str, why: str) -> None:
        super().__init__(f"{why}: continuing in {python}")
        self.python, self.module = str(python), module


def run_node(node_factory: Callable[[], "object"], args: Optional[Sequence[str]] = None) -> int:
    """Configure the environment, init rclpy, build the node, spin until shutdown, clean up.

    A node that should end by itself exposes ``finished`` (an ``rclpy.task.Future``); its result, when an
    int, becomes the exit code. SIGINT and SIGTERM end the spin cleanly (exit code 0).
    """
    configure_ros_environment()
    die_with_parent()
    events = executor_kind() == "events"
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.task import Future

    rclpy.init(args=list(args) if args is not None else None)
    global _rclpy_started
    _rclpy_started = True
    node = None
    exit_code = 0
    elsewhere: Optional[RunInInterpreter] = None
    try:
        try:
            node = node_factory()
        except RunInInterpreter as moved:
            elsewhere = moved
            return 0
        if events:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        start_heartbeat(node)
        freeze_start_up_objects()
        finished = getattr(node, "finished", None)
        until = finished if finished is not None else Future()   # never done: spin until shutdown
        # In slices: this rclpy's EventsExecutor (7.1.5) runs no callback at all in spin() (which busy-loops a core)
        # or in an untimed spin_until_future_complete.
        while not until.done() and rclpy.ok():
            executor.spin_until_future_complete(until, timeout_sec=SPIN_SLICE_S)
        result = finished.result() if finished is not None and finished.done() else None
        exit_code = result if isinstance(result, int) else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as error:  # noqa: BLE001 - re-raised unless a signal ended the start-up
        # SIGINT/SIGTERM between rclpy.init and the end of the node's construction makes rclpy shut the context
        # down, and whatever the node does next with it fails: a requested stop, not a failure.
        if rclpy.ok():
            raise
        LOG.info("stopped while starting (%s: %s)", type(error).__name__, error)
    finally:
        # After SIGINT rclpy may already have shut the context down: a cleanup step failing then is logged, and
        # does not turn a clean stop into a failed exit.
        if node is not None:
            close = getattr(node, "close", None)
            for step, action in (("close", close), ("destroy", node.destroy_node)):
                if not callable(action):
                    continue
                try:
                    action()
                except Exception as error:  # noqa: BLE001 - shutdown must finish
                    LOG.warning("node %s during shutdown: %s: %s", step, type(error).__name__, error)
        rclpy.try_shutdown()
        if elsewhere is not None:
            LOG.info("%s", elsewhere)
            argv = list(args)[1:] if args is not None else sys.argv[1:]   # rclpy's args: argv with the program
            os.environ[MOVED_FROM_VAR] = sys.executable
            sys.stdout.flush()
            sys.stderr.flush()
            os.execv(elsewhere.python, [elsewhere.python, "-m", elsewhere.module, *argv])
    return exit_code


def node_main(node_factory: Callable[[], "object"]) -> Callable[[Optional[Sequence[str]]], None]:
    """A console-script ``main(args=None)`` that runs ``node_factory`` and exits with its code."""
    def main(args: Optional[Sequence[str]] = None) -> None:
        logging.basicConfig(level=logging.INFO, format="[%(levelname)s] [%(name)s]: %(message)s")
        sys.exit(run_node(node_factory, args))
    return main
