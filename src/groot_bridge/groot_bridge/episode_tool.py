"""``groot_episode``: mark where a teleoperated demonstration starts and ends on ``/groot/episode``.

The stand-in announces its own episodes; on a real robot a person does, so that ``recorder_node`` writes one
bag per demonstration (and ``groot_bag2dataset`` can leave out the failed ones)::

    groot_episode start [--id stack-demo-007] [--task stack]   # before moving the arm
    groot_episode end --success                                 # or --failure
    groot_episode end                                           # no verdict: the demo is kept

Each event carries ``stamp_ns`` (now, on the system clock the camera driver stamps with), which is how the
recorder routes stamped messages into the episode. The tool waits until a subscriber (the recorder) has
matched before it publishes, so an event is never sent into the void: no recorder within ``--wait`` seconds is
an error (exit 1).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Optional, Sequence

from groot_common import topics
from groot_common.runtime import configure_ros_environment

#: The id of the last started episode, so that ``end`` names the same one.
STATE_FILE_NAME = ".groot_episode"


def event_message(event: str, episode_id: str, stamp_ns: int, *, task: str = "", success: Optional[bool] = None) -> dict:
    info = {"event": event, "episode_id": episode_id, "stamp_ns": int(stamp_ns), "source": "groot_episode"}
    if task:
        info["task"] = task
    if success is not None:
        info["success"] = bool(success)
    return info


def publish_event(info: dict, wait_s: float) -> None:
    configure_ros_environment()
    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import String

    rclpy.init()
    node = rclpy.create_node("groot_episode")
    try:
        publisher = node.create_publisher(String, topics.EPISODE.name, topics.EPISODE.qos)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        deadline = time.monotonic() + wait_s
        while publisher.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f"no subscriber on {topics.EPISODE.name} within {wait_s:g} s: is recorder_node "
                                   "running (same ROS_DOMAIN_ID)? Nothing was sent")
            executor.spin_once(timeout_sec=0.05)
        time.sleep(0.2)   # matching is reported before the data path is open (bench/transport_bench.py)
        publisher.publish(String(data=json.dumps(info)))
        # Latched and reliable: keep the writer alive until the subscribers acknowledged it.
        publisher.wait_for_all_acked(Duration(seconds=2.0))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def main(argv: Optional[Sequence[str]] = None) -> None:
    parser = argparse.ArgumentParser(prog="groot_episode", description=__doc__.split("\n")[0])
    parser.add_argument("event", choices=["start", "end"])
    parser.add_argument("--id", default="", help="episode id = bag name (start: default demo-<date>-<time>; "
                                                 "end: the last one started from this folder)")
    parser.add_argument("--task", default="", help="task name written into the event")
    verdict = parser.add_mutually_exclusive_group()
    verdict.add_argument("--success", action="store_true", help="end: the demonstration succeeded")
    verdict.add_argument("--failure", action="store_true", help="end: it failed (groot_bag2dataset leaves it out)")
    parser.add_argument("--wait", type=float, default=10.0, help="seconds to wait for the recorder to match")
    args = parser.parse_args(argv)
    from pathlib import Path
    state = Path.cwd() / STATE_FILE_NAME
    if args.event == "start":
        if args.success or args.failure:
            parser.error("--success / --failure go with 'end'")
        episode_id = args.id or time.strftime("demo-%Y%m%d-%H%M%S")
    else:
        episode_id = args.id or (state.read_text().strip() if state.is_file() else "")
        if not episode_id:
            parser.error(f"end: no --id and no episode started from {Path.cwd()} (no {STATE_FILE_NAME})")
    success = True if args.success else False if args.failure else None
    info = event_message(args.event, episode_id, time.time_ns(), task=args.task, success=success)
    try:
        publish_event(info, args.wait)
    except RuntimeError as error:
        sys.exit(f"groot_episode: {error}")
    if args.event == "start":
        state.write_text(episode_id + "\n")
    elif state.is_file() and state.read_text().strip() == episode_id:
        state.unlink()
    print(f"{args.event} {episode_id}" + ("" if success is None else f" ({'success' if success else 'failure'})"))


if __name__ == "__main__":
    main()
