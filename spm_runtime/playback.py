"""A recorded run played back through the live server (no ROS import): `spm_aec replay RUN.mcap
--live [PORT]`.

The recording's messages, each with its recorded log time and its file's schema, go to the
clients of a LiveFeed (spm_runtime.live) at the pace they were recorded at, times ``speed``:
the same channels, schemas and bytes as `spm_aec run --live` serves, so a layout works on
either. The server announces the recording's time range and answers the Foxglove app's
playback controls (play, pause, speed, seek), so a user can scrub through the run. Playback
starts when the first client subscribes, from the recording's start.
"""

from __future__ import annotations

import argparse
import bisect
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from foxglove import Schema
from foxglove.websocket import (
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
)
from mcap.exceptions import McapError
from mcap.reader import make_reader

from spm_runtime.live import LiveAddress, LiveFeed, Subscriptions, address_problem

_LOG = logging.getLogger("spm_aec.replay")

TICK_S = 0.01  # the player's step: messages due by now go out, then the server's time
WAIT_S = 0.05  # while paused or before the first subscription


@dataclass(frozen=True)
class RecordedMessages:
    """A recording's messages in log-time order (keys index ``topics``)."""

    topics: list[tuple[str, Schema]]
    keys: list[int]
    data: list[bytes]
    log_times: list[int]


class PlaybackError(ValueError):
    """The recording or the options cannot be played."""


def serve_recording(args: argparse.Namespace) -> int:
    """`spm_aec replay RUN --live`: the recording to Foxglove clients until it ends (--once)
    or Ctrl-C / SIGTERM; 0. The options of the controllers' replay are refused."""
    given = [name for name in ("machine", "params", "kind") if getattr(args, name) is not None]
    if given:
        raise PlaybackError(f"--live plays the recording back, no controllers: not with "
                            f"--{', --'.join(given)}")
    if not (math.isfinite(args.speed) and args.speed > 0):
        raise PlaybackError(f"--speed must be > 0, got {args.speed}")
    address = LiveAddress(args.live_host, args.live)
    problem = address_problem(address)
    if problem:
        raise PlaybackError(f"--live: {problem}")
    messages = read_messages(args.run)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    _LOG.info("open %s in Foxglove (layout config/foxglove/layout.json); Ctrl-C ends",
              address.url)
    try:
        feed = play(messages, address, args.speed, args.once, stop)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    _LOG.info("%s", feed.summary())
    return 0


def read_messages(path: Path) -> RecordedMessages:
    """Every message of an MCAP file with its channel's topic and schema (PlaybackError when
    the file cannot be read or holds none)."""
    topics: list[tuple[str, Schema]] = []
    key_of: dict[int, int] = {}
    keys, data, log_times = [], [], []
    try:
        with path.open("rb") as stream:
            for schema, channel, message in make_reader(stream).iter_messages(
                    log_time_order=True):
                if channel.id not in key_of:
                    key_of[channel.id] = len(topics)
                    topics.append((channel.topic, Schema(
                        name=schema.name if schema else "", data=schema.data if schema else b"",
                        encoding=schema.encoding if schema else "")))
                keys.append(key_of[channel.id])
                data.append(message.data)
                log_times.append(message.log_time)
    except (OSError, McapError, EOFError) as exc:
        raise PlaybackError(f"{path}: cannot be read as MCAP ({exc})") from exc
    if not data:
        raise PlaybackError(f"{path}: holds no messages")
    return RecordedMessages(topics, keys, data, log_times)


class Player(Subscriptions):
    """The playback's state, changed by the app's requests (the server's threads) and read by
    the playing loop."""

    def __init__(self, start_ns: int, end_ns: int, speed: float) -> None:
        super().__init__()
        self._state_lock = threading.Lock()
        self.start_ns, self.end_ns = start_ns, end_ns
        self.speed = speed
        self.playing = True
        self.position_ns = start_ns  # log time played up to
        self.seek_to: int | None = None  # a seek the loop has not done yet

    def on_playback_control_request(self, playback_control_request: PlaybackControlRequest
                                    ) -> PlaybackState | None:
        request = playback_control_request
        with self._state_lock:
            self.playing = request.playback_command == PlaybackCommand.Play
            if request.playback_speed > 0:
                self.speed = request.playback_speed
            if request.seek_time is not None:
                self.seek_to = min(max(request.seek_time, self.start_ns), self.end_ns)
                self.position_ns = self.seek_to
            return self.state(did_seek=request.seek_time is not None,
                              request_id=request.request_id)

    def state(self, did_seek: bool = False, request_id: str | None = None) -> PlaybackState:
        if self.position_ns >= self.end_ns:
            status = PlaybackStatus.Ended
        else:
            status = PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused
        return PlaybackState(status=status, current_time=self.position_ns,
                             playback_speed=self.speed, did_seek=did_seek,
                             request_id=request_id)


def play(messages: RecordedMessages, address: LiveAddress, speed: float = 1.0,
         once: bool = False, stop: threading.Event | None = None) -> LiveFeed:
    """Serve the messages until ``stop`` is set, or, with ``once``, until they have all been
    played; the feed (closed) for its account."""
    stop = stop or threading.Event()
    times = messages.log_times
    player = Player(times[0], times[-1], speed)
    feed = LiveFeed(address, listener=player, playback_time_range=(times[0], times[-1]))
    for key, (topic, schema) in enumerate(messages.topics):
        feed.add_channel(key, topic, schema)
    _LOG.info("playing %d messages (%.1f s) at %s", len(times), (times[-1] - times[0]) * 1e-9,
              address.url)
    try:
        _loop(messages, feed, player, once, stop)
    finally:
        feed.close()
    return feed


def _loop(messages: RecordedMessages, feed: LiveFeed, player: Player, once: bool,
          stop: threading.Event) -> None:
    times = messages.log_times
    index = 0
    while not stop.is_set() and not feed.active:  # from the start for the first viewer
        time.sleep(WAIT_S)
    anchor_wall, anchor_ns = time.monotonic(), times[0]
    was_playing, speed = player.playing, player.speed
    while not stop.is_set():
        with player._state_lock:
            if player.seek_to is not None:
                index = bisect.bisect_left(times, player.seek_to)
                anchor_ns, player.seek_to = player.position_ns, None
                anchor_wall = time.monotonic()
            if (player.playing, player.speed) != (was_playing, speed):
                anchor_ns, anchor_wall = player.position_ns, time.monotonic()
                was_playing, speed = player.playing, player.speed
            playing = player.playing
        if not playing:
            time.sleep(WAIT_S)
            continue
        due = min(anchor_ns + int((time.monotonic() - anchor_wall) * speed * 1e9), times[-1])
        while index < len(times) and times[index] <= due:
            feed.log(messages.keys[index], messages.data[index], times[index])
            index += 1
        player.position_ns = due
        feed.server.broadcast_time(due)
        if index >= len(times):
            feed.server.broadcast_playback_state(player.state())
            if once:
                return
            with player._state_lock:
                player.playing = False  # at the end: paused, a seek plays again
            continue
        time.sleep(TICK_S)
