"""A minimal talker (std_msgs/String on ``chatter``): the launcher's smoke-test graph, as in ros2/demos."""

from __future__ import annotations

from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String

from groot_common.runtime import describe, node_main


class Talker(Node):
    def __init__(self) -> None:
        super().__init__("talker")
        rate_hz = self.declare_parameter(
            "rate_hz", 20.0, describe("publish rate", min=0.1, max=1000.0)).value
        self.count = self.declare_parameter(
            "count", 0, describe("messages to publish before exiting; 0 = run until stopped",
                                 min=0, max=1_000_000, integer=True)).value
        self.text = self.declare_parameter("text", "hello", describe("message text prefix")).value
        self.publisher = self.create_publisher(String, "chatter", 10)
        self.sent = 0
        self.finished = Future() if self.count > 0 else None
        self.timer = self.create_timer(1.0 / rate_hz, self.on_timer)

    def on_timer(self) -> None:
        if self.finished is not None and self.sent >= self.count:
            self.finished.set_result(0)
            return
        self.publisher.publish(String(data=f"{self.text} {self.sent}"))
        self.sent += 1


main = node_main(Talker)

if __name__ == "__main__":
    main()
