"""A minimal listener on ``chatter``: exits 0 after ``expected_count`` messages (the launcher's smoke test)."""

from __future__ import annotations

from rclpy.node import Node
from rclpy.task import Future
from std_msgs.msg import String

from groot_common.runtime import describe, node_main


class Listener(Node):
    def __init__(self) -> None:
        super().__init__("listener")
        self.expected = self.declare_parameter(
            "expected_count", 0, describe("exit after this many messages; 0 = run until stopped",
                                          min=0, max=1_000_000, integer=True)).value
        self.received = 0
        self.finished = Future() if self.expected > 0 else None
        self.subscription = self.create_subscription(String, "chatter", self.on_message, 10)

    def on_message(self, msg: String) -> None:
        self.received += 1
        self.get_logger().info(f"heard: {msg.data}")
        if self.finished is not None and self.received >= self.expected and not self.finished.done():
            self.get_logger().info(f"received {self.received} messages, exiting")
            self.finished.set_result(0)


main = node_main(Listener)

if __name__ == "__main__":
    main()
