"""The ROS runtime environment: localhost-only DDS by default, explicit user choices respected."""

import logging
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

from groot_common.runtime import (CONFIGURED_MARKER_VAR, DEFAULT_EXECUTOR, EXECUTOR_VAR, EXECUTORS,
                                      configure_ros_environment, describe, executor_kind, fastdds_profile_path,
                                      format_parameter, ros_child_environment, single_threaded_blas)


def test_defaults_limit_discovery_to_localhost_and_load_the_profile():
    env = configure_ros_environment({"HOME": "/home/robot"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(fastdds_profile_path())
    assert env["ROS_LOG_DIR"] == "/home/robot/.ros/log"


def test_log_dir_default_without_home():
    env = configure_ros_environment({})
    assert env["ROS_LOG_DIR"].endswith("groot_ros_log")


def test_explicit_user_range_is_kept_and_logged(caplog):
    with caplog.at_level(logging.WARNING, logger="groot.runtime"):
        env = configure_ros_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", "HOME": "/h"})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET set by the user" in caplog.text


def test_inherited_settings_are_not_reported_again(caplog):
    with caplog.at_level(logging.INFO, logger="groot.runtime"):
        configure_ros_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", CONFIGURED_MARKER_VAR: "1"})
    assert caplog.text == ""


def test_invalid_range_is_refused():
    with pytest.raises(ValueError, match="ROS_AUTOMATIC_DISCOVERY_RANGE='ANYWHERE': expected one of LOCALHOST"):
        configure_ros_environment({"ROS_AUTOMATIC_DISCOVERY_RANGE": "ANYWHERE"})


def test_user_profile_is_kept(tmp_path):
    profile = tmp_path / "mine.xml"
    profile.write_text("<profiles/>")
    env = configure_ros_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)})
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(profile)


def test_profile_opt_out_for_the_transport_baseline():
    env = configure_ros_environment({"GROOT_FASTDDS_PROFILE": "default", "FASTRTPS_DEFAULT_PROFILES_FILE": "/x"})
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env
    with pytest.raises(FileNotFoundError, match="GROOT_FASTDDS_PROFILE=/nonexistent.xml"):
        configure_ros_environment({"GROOT_FASTDDS_PROFILE": "/nonexistent.xml"})


def test_profile_keeps_udp_on_loopback_with_a_16_mib_segment():
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(fastdds_profile_path()).getroot()
    descriptors = {d.find("f:transport_id", ns).text: d for d in root.iter(f"{{{ns['f']}}}transport_descriptor")}
    udp = [d for d in descriptors.values() if d.find("f:type", ns).text == "UDPv4"]
    assert [a.text for d in udp for a in d.iter(f"{{{ns['f']}}}address")] == ["127.0.0.1"]
    shm = [d for d in descriptors.values() if d.find("f:type", ns).text == "SHM"]
    assert int(shm[0].find("f:segment_size", ns).text) == 16 * 1024 * 1024
    assert root.find(".//f:useBuiltinTransports", ns).text == "false"


def test_child_environment_copies_bootstrap_variables_together():
    env = ros_child_environment(domain_id=33, base={"LD_LIBRARY_PATH": "/x", "_ROS_WHEELS_BOOTSTRAP_COMPLETE": "1"})
    assert env["ROS_DOMAIN_ID"] == "33" and env["LD_LIBRARY_PATH"] == "/x"
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_parameter_descriptor_ranges():
    d = describe("rate", min=1.0, max=100.0)
    assert d.description == "rate" and d.floating_point_range[0].to_value == 100.0
    d = describe("count", min=0, max=5, integer=True)
    assert d.integer_range[0].to_value == 5 and not d.floating_point_range
    with pytest.raises(ValueError, match="expected both min and max"):
        describe("x", min=1.0)


def test_format_parameter_is_yaml_for_rcl():
    assert format_parameter(True) == "true"
    assert format_parameter("a'b") == "'a''b'"
    assert format_parameter([1, 2.5]) == "[1, 2.5]"


def test_executor_is_chosen_by_environment_and_a_typo_is_refused():
    assert executor_kind({}) == DEFAULT_EXECUTOR
    assert [executor_kind({EXECUTOR_VAR: kind}) for kind in EXECUTORS] == list(EXECUTORS)
    with pytest.raises(ValueError, match="GROOT_ROS_EXECUTOR='Events': expected one of events, single"):
        executor_kind({EXECUTOR_VAR: "Events"})


def test_blas_gets_one_thread_unless_the_user_chose_a_count():
    env = {}
    single_threaded_blas(env)
    assert env == {"OPENBLAS_NUM_THREADS": "1"}
    env = {"OPENBLAS_NUM_THREADS": "2"}
    single_threaded_blas(env)
    assert env == {"OPENBLAS_NUM_THREADS": "2"}


NODE_REPORTING_FROZEN_OBJECTS = """
import gc, sys
from rclpy.node import Node
from rclpy.task import Future
from groot_common.runtime import run_node

class Reporter(Node):
    def __init__(self):
        super().__init__("freeze_reporter")
        self.finished = Future()
        self.create_timer(0.01, self.report)

    def report(self):
        if not self.finished.done():
            print("frozen", gc.get_freeze_count(), flush=True)
            self.finished.set_result(0)

sys.exit(run_node(Reporter, []))
"""


def test_a_node_spins_with_its_start_up_objects_frozen_out_of_garbage_collection(ros_env):
    # A full collection over torch's and the node's objects would pause the node's threads for hundreds of ms.
    done = subprocess.run([sys.executable, "-c", NODE_REPORTING_FROZEN_OBJECTS], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    frozen = [int(line.split()[1]) for line in done.stdout.splitlines() if line.startswith("frozen")]
    assert frozen and frozen[0] > 10_000, done.stdout   # rclpy alone brings tens of thousands of objects


NODE_STOPPED_WHILE_STARTING = """
import sys
import rclpy
from rclpy.node import Node
from groot_common.runtime import run_node

def factory():
    rclpy.shutdown()   # what rclpy's SIGINT handler does when the signal comes while a node is being built
    return Node("late")

sys.exit(run_node(factory, []))
"""


def test_a_signal_while_a_node_is_being_built_is_a_clean_stop(ros_env):
    done = subprocess.run([sys.executable, "-c", NODE_STOPPED_WHILE_STARTING], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
