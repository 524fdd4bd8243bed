"""The simulator's listener of the controllers' status topics and reports, for its in-process
recording."""

from __future__ import annotations

import struct
import threading
import time
from collections import deque
from collections.abc import Callable

import rclpy
from rclpy.node import Node
from spm_msgs.msg import ControllerStatus, ScenarioEvent

from spm_runtime.cdr import compile_decoder
from spm_runtime.lockstep import RunRecording
from spm_runtime.qos import EVENTS_QOS, STATUS_RECORDING_QOS
from spm_runtime.spin import TakeLoop
from spm_runtime.wire import RunFilter, definitions
from spm_sim import interface
from spm_sim.interface import CONTROLLER_STATUS_TYPE, EVENT_TYPE, MachineId

GATHER_S = 0.05  # the listener's pause after each pass: statuses gather, one wake-up for many


class StatusListener:
    """The controllers' status topics for the in-process recording, taken on a thread of its
    own (its own wait set): 54 of them every 10 steps (each machine at its own phase) would
    otherwise lengthen every wait of the lockstep loop. After each pass the thread pauses
    (GATHER_S) so that one wake-up, and one turn at the GIL, takes the statuses that came
    meanwhile instead of one each. The bytes wait in a queue that the loop writes to the file
    once per step."""

    def __init__(self, node: Node, machines: list[MachineId], run_id: bytes) -> None:
        self.queue: deque[tuple[str, bytes, int]] = deque()
        self.loop = TakeLoop(sigint=False)
        self.run_filter = RunFilter(run_id)  # another run's statuses are counted, not recorded
        for machine in machines:
            topic = machine.controller_status_topic
            sub = node.create_subscription(ControllerStatus, topic, self.receiver(topic),
                                           STATUS_RECORDING_QOS, raw=True)
            self.loop.add(sub, sub.callback)
        # the controllers' reports (refused samples) on /grid/events; the simulator records
        # its own events as it publishes them, so only the controllers' kind is taken here
        self._event = compile_decoder(EVENT_TYPE, definitions(EVENT_TYPE))
        events = node.create_subscription(ScenarioEvent, interface.EVENTS, self.on_event,
                                          EVENTS_QOS, raw=True)
        self.loop.add(events, events.callback)
        self.stopping = False
        self.thread = threading.Thread(target=self._run, name="status_listener", daemon=True)
        self.thread.start()

    def receiver(self, topic: str) -> Callable[[bytes], None]:
        """What takes topic's status bytes (its subscription's callback; a composed
        controller's status route calls it directly)."""
        def take(data: bytes) -> None:
            if self.run_filter.admits(topic, CONTROLLER_STATUS_TYPE, data):
                self.queue.append((topic, data, time.time_ns()))

        return take

    def on_event(self, data: bytes) -> None:
        if not self.run_filter.admits(interface.EVENTS, EVENT_TYPE, data):
            return
        try:
            kind = self._event(data).kind
        except (ValueError, IndexError, struct.error):
            return
        if kind == interface.EVENT_MEASUREMENT_INTRUSION:
            self.queue.append((interface.EVENTS, data, time.time_ns()))

    def _run(self) -> None:
        while not self.stopping and rclpy.ok():
            self.loop.spin_once(timeout_sec=0.1)
            time.sleep(GATHER_S)

    def drain(self, recording: RunRecording) -> None:
        while self.queue:
            recording.write(*self.queue.popleft())

    def stop(self) -> None:
        self.stopping = True
        self.thread.join(timeout=2.0)
        self.loop.shutdown()
