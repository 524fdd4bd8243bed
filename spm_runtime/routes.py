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

What the local node's callback receives is what the sender hands over: CDR bytes from
:meth:`Route.publish`; from :meth:`Route.send`, the value the bytes would carry (the lockstep's
measurement and command: rclcpp's intra-process delivery hands over the message itself, not
its serialization), so a composed step makes no CDR image, tag or decode for a topic nobody
else reads. :meth:`Route.send` takes both as functions and calls only the one it needs.

A route looks at the graph (the publisher's matched count, a call into rmw) at most every
RECHECK_S, and at once after :meth:`Route.recheck` (the simulator's handshake ends with one,
so a recorder process matched during the handshake gets the run's first message): 108 looks
per step were about 5 % of a composed run's CPU. A subscriber that matches mid-run therefore
gets the topic from at most RECHECK_S after its match, as if it had joined that much later;
one that leaves has the messages of that interval go through DDS, where the local node takes
them: nobody gets a message twice or misses one it was matched for before the last look.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.publisher import Publisher
from rclpy.serialization import serialize_message

TRANSPORT_PARAMETER = "composed_transport"  # a composed process's choice of:
TRANSPORTS = ("direct", "dds")  # routes connected, or everything through DDS
RECHECK_S = 0.05  # how long a route trusts its last look at the graph


class SubscriberLook:
    """A publisher's matched subscriber count as of its last look at the graph (a call into
    rmw), looked up again at most every RECHECK_S and at once after :meth:`recheck`."""

    __slots__ = ("count", "looked_until", "publisher")

    def __init__(self, publisher: Publisher) -> None:
        self.publisher = publisher
        self.count = 0
        self.looked_until = 0.0  # time.monotonic() until which the last look holds

    def subscribers(self) -> int:
        now = time.monotonic()
        if now >= self.looked_until:
            self.count = self.publisher.get_subscription_count()
            self.looked_until = now + RECHECK_S
        return self.count

    def recheck(self) -> None:
        """Look at the graph again at the next question."""
        self.looked_until = 0.0


class Route:
    """A publisher that hands its messages straight to a connected local subscriber."""

    __slots__ = ("local", "look", "publisher")

    def __init__(self, publisher: Publisher) -> None:
        self.publisher = publisher
        self.local: Callable[[bytes], None] | None = None
        self.look = SubscriberLook(publisher)

    def connect(self, callback: Callable[[Any], None]) -> None:
        """callback: what the local subscriber would do with a message: with CDR bytes (what
        its raw subscription would call) for a route its sender publishes, with the value
        for one it sends (:meth:`send`)."""
        self.local = callback

    def recheck(self) -> None:
        """Look at the graph again at the next publish."""
        self.look.recheck()

    def publish(self, message: bytes | Any) -> None:
        """To the local subscriber when it is the topic's only one, else through DDS."""
        local = self.local
        if local is not None and self._only_local():
            local(message if isinstance(message, bytes) else serialize_message(message))
        else:
            self.publisher.publish(message)

    def send(self, value: Callable[[], Any], message: Callable[[], bytes | Any]) -> None:
        """value() to the local subscriber when it is the topic's only one, else message()
        (its CDR bytes or message object) through DDS."""
        local = self.local
        if local is not None and self._only_local():
            local(value())
        else:
            self.publisher.publish(message())

    def _only_local(self) -> bool:
        # the local node's own reader is matched too: one subscriber = that node only
        return self.look.subscribers() <= 1
