"""Delivery between nodes of one process (composed mode) without the middleware.

rclcpp's intra-process communication hands a message to subscriptions of the same process
directly and uses the middleware only for the others (ROS 2 design article "Intra-process
Communications in ROS 2"); rclpy has nothing of the kind, so a composed run paid Fast DDS's
whole write and take path, and a wake-up of the wait set, for each of the 108 lockstep
messages of a step although sender and receiver share the process.

A :class:`Route` is a publisher that can be connected to the callback of the one node of this
process that subscribes to its topic. At each publish it chooses one path from the graph: when
that node is the topic's only subscriber, its callback is called with the message; when
anything else subscribes too (`ros2 topic echo`, a recorder process, Foxglove), the message
goes through DDS as it would without the route, and the local node takes it from there. Either
way every subscriber gets every message once. The local node's own DDS subscription stays, so
the graph (`ros2 node info`) is the same as without routes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.publisher import Publisher
from rclpy.serialization import serialize_message

TRANSPORT_PARAMETER = "composed_transport"  # a composed process's choice of:
TRANSPORTS = ("direct", "dds")  # routes connected, or everything through DDS


class Route:
    """A publisher that hands its messages straight to a connected local subscriber."""

    __slots__ = ("local", "publisher")

    def __init__(self, publisher: Publisher) -> None:
        self.publisher = publisher
        self.local: Callable[[bytes], None] | None = None

    def connect(self, callback: Callable[[bytes], None]) -> None:
        """callback: what the local subscriber's raw subscription would call (CDR bytes)."""
        self.local = callback

    def publish(self, message: bytes | Any) -> None:
        """To the local subscriber when it is the topic's only one, else through DDS."""
        local = self.local
        # the local node's own reader is matched too: one subscriber = that node only
        if local is not None and self.publisher.get_subscription_count() <= 1:
            local(message if isinstance(message, bytes) else serialize_message(message))
        else:
            self.publisher.publish(message)
