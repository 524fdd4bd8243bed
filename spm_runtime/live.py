"""A run served live over Foxglove's WebSocket protocol (no ROS import): `spm_aec run --live`.

The server is foxglove-sdk's own (``foxglove.start_server``), with a context of its own: a
channel per recorded topic, with the recording's ``ros2msg`` schema and ``cdr`` encoding, so a
Foxglove layout made on a recording works live and back. What it serves are the recording's
messages: the writer (spm_runtime.mcap_format.McapRunWriter) hands every batch it writes to
:meth:`LiveFeed.offer`, the same bytes objects with the same log times.

Costs nothing when nobody looks: the writer asks :attr:`LiveFeed.active` (a subscription
count kept by the server's callbacks) once per batch and offers nothing while it is false.
A slow client never slows the lockstep: ``offer`` only appends the batch to a bounded queue
(QUEUE_MESSAGES) and wakes a forwarder thread that logs it to the server's channels; a full
queue drops its oldest batches, counted in :attr:`LiveFeed.dropped`. The SDK's own outbox per
client is bounded too (BACKLOG_MESSAGES, ``message_backlog_size``): a client whose socket does
not drain loses its oldest messages there, which the SDK does not count, and logging into it
never blocks (foxglove-sdk, ``send_lossy``).
"""

from __future__ import annotations

import logging
import socket
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import foxglove
from foxglove import Channel, Context, Schema
from foxglove.websocket import ServerListener

_LOG = logging.getLogger(__name__)

DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket connection
DEFAULT_HOST = "127.0.0.1"  # loopback unless the user says otherwise (--live-host)
SERVER_NAME = "spm_aec"
QUEUE_MESSAGES = 20_000  # about 170 lockstep steps of every topic: 1.7 s of simulated time
BACKLOG_MESSAGES = 4096  # the SDK's outbox per client
DRAIN_S = 2.0  # on close, what is queued still goes out for this long
STOP_S = 3.0  # on close, how long the server may take to close its clients' connections
OFF = -1  # the nodes' live_port parameter when the run is not served


@dataclass(frozen=True)
class LiveAddress:
    """Where a run is served."""

    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"


def address_problem(address: LiveAddress) -> str | None:
    """None when a server could listen at the address now (bound and let go at once), else
    why not: checked before a run starts, so that a port in use is said there."""
    if not 1 <= address.port <= 65535:
        return f"port must be in 1..65535, got {address.port}"
    try:
        infos = socket.getaddrinfo(address.host, address.port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        return f"{address.host}: {exc.strerror}"
    family, kind, proto, _, sockaddr = infos[0]
    with socket.socket(family, kind, proto) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(sockaddr)
        except OSError as exc:
            return f"cannot listen at {address.url}: {exc.strerror}"
    return None


def start_feed(host: str, port: int) -> LiveFeed | None:
    """The nodes' live_host and live_port parameters: a feed, or None when port is OFF; a
    port that cannot be served is a ValueError (a configuration error) naming it."""
    if port == OFF:
        return None
    if not 0 <= port <= 65535:
        raise ValueError(f"live_port must be in 0..65535, got {port}")
    try:
        return LiveFeed(LiveAddress(host, port))
    except RuntimeError as exc:  # the SDK's error: address in use, host unknown
        raise ValueError(f"cannot serve the run live at {LiveAddress(host, port).url}: {exc}"
                         ) from exc


class Subscriptions(ServerListener):
    """The server's subscribe and unsubscribe callbacks (the SDK calls them from its own
    threads, and on_unsubscribe for every subscription of a client that goes away)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._live: set[tuple[int, int]] = set()  # (client id, channel id)
        self.clients: set[int] = set()  # every client that subscribed, for the summary
        self.count = 0
        self.channels: frozenset[int] = frozenset()  # the server's channel ids someone reads

    def _changed(self) -> None:
        self.count = len(self._live)
        self.channels = frozenset(channel for _, channel in self._live)

    def on_subscribe(self, client, channel) -> None:
        with self._lock:
            self._live.add((client.id, channel.id))
            self.clients.add(client.id)
            self._changed()

    def on_unsubscribe(self, client, channel) -> None:
        with self._lock:
            self._live.discard((client.id, channel.id))
            self._changed()


Batch = tuple[Sequence[int], Sequence[bytes], Sequence[int]]  # channel keys, bytes, log times


class BoundedBatches:
    """The queue between the run and the forwarder (no lock: LiveFeed holds its own): at most
    ``bound`` messages; past it the oldest batches are dropped and counted (the newest one
    always stays, so a client that catches up sees the run's present)."""

    def __init__(self, bound: int) -> None:
        self.bound = bound
        self._batches: deque[Batch] = deque()
        self.queued = 0
        self.offered = 0
        self.dropped = 0

    def put(self, batch: Batch) -> None:
        self._batches.append(batch)
        self.queued += len(batch[1])
        self.offered += len(batch[1])
        while self.queued > self.bound and len(self._batches) > 1:
            _, old, _ = self._batches.popleft()
            self.queued -= len(old)
            self.dropped += len(old)

    def take(self) -> Batch | None:
        if not self._batches:
            return None
        batch = self._batches.popleft()
        self.queued -= len(batch[1])
        return batch

    def __len__(self) -> int:
        return len(self._batches)


class LiveFeed:
    """A Foxglove WebSocket server serving a run's messages (see the module's text)."""

    def __init__(self, address: LiveAddress, listener: Subscriptions | None = None,
                 playback_time_range: tuple[int, int] | None = None,
                 queue_messages: int = QUEUE_MESSAGES) -> None:
        """listener: the server's callbacks (a player's answers playback requests too);
        playback_time_range: a recording's first and last log times, for a player."""
        self.address = address
        self._context = Context()  # the server's channels only (the SDK's default is global)
        self._subscriptions = listener or Subscriptions()
        self.server = foxglove.start_server(
            name=SERVER_NAME, host=address.host, port=address.port, context=self._context,
            server_listener=self._subscriptions, playback_time_range=playback_time_range,
            message_backlog_size=BACKLOG_MESSAGES)
        # the writer's channel key -> the server's channel and its id
        self._channels: dict[int, tuple[Channel, int]] = {}
        self._queue = BoundedBatches(queue_messages)
        self._wake = threading.Condition()
        self._closing = False
        self.forwarded = 0  # messages logged to the server
        self._thread = threading.Thread(target=self._forward, name="live-feed", daemon=True)
        self._thread.start()
        _LOG.info("serving the run live at %s", address.url)

    @property
    def active(self) -> bool:
        """Whether any client subscribes to any channel (read without a lock: an int)."""
        return self._subscriptions.count > 0

    @property
    def clients(self) -> int:
        return len(self._subscriptions.clients)

    def add_channel(self, key: int, topic: str, schema: Schema) -> Channel:
        """The server's channel of a recorded topic (key: the writer's channel id)."""
        channel = Channel(topic, message_encoding="cdr", schema=schema, context=self._context)
        self._channels[key] = (channel, channel.id())
        return channel

    def log(self, key: int, data: bytes, log_time_ns: int) -> None:
        """Log one message now, from the caller's thread (a player: no lockstep to keep)."""
        channel, channel_id = self._channels[key]
        if channel_id in self._subscriptions.channels:
            channel.base.log(data, log_time_ns)
            self.forwarded += 1

    def offer(self, keys: Sequence[int], data: Sequence[bytes], log_times_ns: Sequence[int]
              ) -> None:
        """Queue a batch (the writer's channel ids, the bytes, the log times) for the
        clients; a full queue drops its oldest batches (counted). Never waits for them."""
        with self._wake:
            self._queue.put((keys, data, log_times_ns))
            self._wake.notify()

    @property
    def offered(self) -> int:
        return self._queue.offered

    @property
    def dropped(self) -> int:
        return self._queue.dropped

    def _forward(self) -> None:
        while True:
            with self._wake:
                while not self._queue and not self._closing:
                    self._wake.wait()
                batch = self._queue.take()
            if batch is None:
                return
            self._forward_batch(*batch)

    def _forward_batch(self, keys: Sequence[int], data: Sequence[bytes],
                       times: Sequence[int]) -> None:
        """Log a batch to the server's channels that someone reads, and only those: the
        SDK's log holds the GIL (about 1.5 µs a message to a subscribed client, 0.3 µs to
        one nobody reads), time the lockstep's thread cannot run, so a client of the
        layout's three topics costs the forwarder a few messages a step, not 116."""
        channels, read = self._channels, self._subscriptions.channels
        for key, message, log_time_ns in zip(keys, data, times, strict=True):
            channel, channel_id = channels[key]
            if channel_id in read:
                channel.base.log(message, log_time_ns)
                self.forwarded += 1

    def summary(self) -> str:
        return (f"live at {self.address.url}: {self.clients} client(s), {self.forwarded} "
                f"messages forwarded, {self.dropped} dropped (queue full)")

    def close(self, drain_s: float = DRAIN_S) -> None:
        """Forward what is queued (for at most drain_s), then stop the server."""
        with self._wake:
            self._closing = True
            self._wake.notify()
        self._thread.join(drain_s)
        # The SDK's stop waits for every client's connection to close, and a client that
        # reads nothing never lets it (its socket full, the close frame cannot go): seen
        # holding a finished run's simulator for good. So it waits STOP_S at most; the
        # server's tasks then end with the process (the SDK's runtime is dropped at exit).
        stopping = threading.Thread(target=self.server.stop, name="live-stop", daemon=True)
        stopping.start()
        stopping.join(STOP_S)
        if stopping.is_alive():
            _LOG.warning("live: a client did not close its connection within %g s", STOP_S)
        _LOG.info(self.summary())
