"""rclpy QoS profiles of the project's topics, made from the plain QoS specs of the topic
table (spm_sim.interface): the profiles are decided there, this module only converts."""

from __future__ import annotations

import dataclasses
from functools import cache

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from spm_sim import interface
from spm_sim.interface import QosSpec


@cache
def profile(spec: QosSpec) -> QoSProfile:
    """The rclpy profile of a QoS spec (keep-last history)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.latched else DurabilityPolicy.VOLATILE)


MEASUREMENT_QOS = profile(interface.MEASUREMENT_QOS)
COMMAND_QOS = profile(interface.COMMAND_QOS)
SNAPSHOT_QOS = profile(interface.SNAPSHOT_QOS)
STATUS_QOS = profile(interface.STATUS_QOS)
STATUS_RECORDING_QOS = profile(interface.STATUS_RECORDING_QOS)
EVENTS_QOS = profile(interface.EVENTS_QOS)
CLOCK_QOS = profile(interface.CLOCK_QOS)


def lockstep_profiles(reliable: bool = False) -> tuple[QoSProfile, QoSProfile]:
    """(measurement, command) profiles: the table's best effort, or DDS reliability (the
    previous design, an option for comparison; both ends must use the same)."""
    if reliable:
        return profile(interface.LOCKSTEP_RELIABLE_QOS), profile(interface.LOCKSTEP_RELIABLE_QOS)
    return MEASUREMENT_QOS, COMMAND_QOS


def controller_measurement_profile(reliable: bool = False) -> QoSProfile:
    """A controller's measurement reader: the lockstep profile keeping the newest sample only
    (interface.CONTROLLER_MEASUREMENT_DEPTH)."""
    spec = interface.LOCKSTEP_RELIABLE_QOS if reliable else interface.MEASUREMENT_QOS
    return profile(dataclasses.replace(spec, depth=interface.CONTROLLER_MEASUREMENT_DEPTH))
