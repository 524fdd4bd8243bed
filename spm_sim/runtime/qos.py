"""QoS of the project's topics: the one place for them.

Lockstep traffic is reliable (a lost sample would stall the run). A controller answers a
sample before the next is sent; the depth of 100 is for the recorder, which takes every
topic and may fall a few steps behind on a loaded host. Status and events
are transient-local so that a late joiner (launcher, recorder) still gets the latest.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _profile(depth: int, reliability: ReliabilityPolicy,
             durability: DurabilityPolicy) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


RELIABLE, BEST_EFFORT = ReliabilityPolicy.RELIABLE, ReliabilityPolicy.BEST_EFFORT
VOLATILE, LATCHED = DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL

MEASUREMENT_QOS = _profile(100, RELIABLE, VOLATILE)
COMMAND_QOS = MEASUREMENT_QOS
SNAPSHOT_QOS = _profile(100, RELIABLE, VOLATILE)
STATUS_QOS = _profile(10, RELIABLE, LATCHED)
EVENTS_QOS = _profile(100, RELIABLE, LATCHED)
CLOCK_QOS = _profile(1, BEST_EFFORT, VOLATILE)
