"""A small client of Foxglove's WebSocket protocol, on the `websockets` package (test-only).

What the Foxglove app does when it opens a connection, written from the protocol's
specification (foxglove/ws-protocol, docs/spec.md; the SDK's server speaks it as subprotocol
``foxglove.sdk.v1``): read the server's ``serverInfo`` and ``advertise`` text messages, send a
``subscribe`` with a subscription id per channel, then read binary ``Message Data`` frames
(opcode 0x01, subscription id u32 LE, log time u64 LE ns, the message's bytes). It does not
use the SDK, so a test that decodes what it receives checks the server independently.
"""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass, field

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
_HEAD = struct.Struct("<BIQ")  # opcode, subscription id, log time


@dataclass
class AdvertisedChannel:
    id: int
    topic: str
    encoding: str
    schema_name: str
    schema_encoding: str
    schema: str


@dataclass
class Received:
    topic: str
    log_time_ns: int
    data: bytes


@dataclass
class FoxgloveClient:
    """One connection: the channels the server advertised, the subscriptions made."""

    url: str
    timeout_s: float = 30.0
    keepalive: bool = True  # websockets' pings; a client that reads nothing must turn them off
    server_info: dict = field(default_factory=dict)
    channels: dict[str, AdvertisedChannel] = field(default_factory=dict)
    _socket: ClientConnection | None = None
    _connecting: connect | None = None
    _topic_of: dict[int, str] = field(default_factory=dict)  # subscription id -> topic

    def open(self) -> FoxgloveClient:
        self._connecting = connect(self.url, subprotocols=[SUBPROTOCOL],
                                   open_timeout=self.timeout_s, max_size=None,
                                   ping_interval=20 if self.keepalive else None,
                                   close_timeout=2)
        self._socket = self._connecting.__enter__()  # websockets' context manager, held open
        return self

    def close(self) -> None:
        if self._socket is not None:
            self._connecting.__exit__(None, None, None)
            self._socket = None

    def __enter__(self) -> FoxgloveClient:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def _text(self, message: str) -> None:
        body = json.loads(message)
        if body.get("op") == "serverInfo":
            self.server_info = body
        elif body.get("op") == "advertise":
            for ch in body["channels"]:
                self.channels[ch["topic"]] = AdvertisedChannel(
                    ch["id"], ch["topic"], ch["encoding"], ch["schemaName"],
                    ch.get("schemaEncoding", ""), ch["schema"])
        elif body.get("op") == "unadvertise":
            gone = set(body["channelIds"])
            self.channels = {t: c for t, c in self.channels.items() if c.id not in gone}

    def wait_for_channels(self, topics: list[str]) -> None:
        """Read the server's text messages until every topic is advertised."""
        deadline = time.monotonic() + self.timeout_s
        while not all(t in self.channels for t in topics):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"not advertised: {sorted(set(topics) - set(self.channels))}"
                                   f" (advertised: {sorted(self.channels)})")
            message = self._socket.recv(timeout=remaining)
            if isinstance(message, str):
                self._text(message)

    def subscribe(self, topics: list[str]) -> None:
        subscriptions = []
        for topic in topics:
            sub_id = len(self._topic_of) + 1
            self._topic_of[sub_id] = topic
            subscriptions.append({"id": sub_id, "channelId": self.channels[topic].id})
        self._socket.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))

    def receive(self, timeout_s: float | None = None) -> Received | None:
        """The next message data frame (text messages are taken in passing); None when the
        server closed the connection or nothing came within the timeout."""
        deadline = time.monotonic() + (self.timeout_s if timeout_s is None else timeout_s)
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                message = self._socket.recv(timeout=remaining)
            except (TimeoutError, ConnectionClosed):
                return None
            if isinstance(message, str):
                self._text(message)
                continue
            opcode, sub_id, log_time = _HEAD.unpack_from(message)
            if opcode == MESSAGE_DATA and sub_id in self._topic_of:
                return Received(self._topic_of[sub_id], log_time, bytes(message[_HEAD.size:]))
