"""Topic names of the running system: the one place for them (no ROS import)."""

CLOCK = "/clock"
SNAPSHOT = "/grid/snapshot"
EVENTS = "/grid/events"
STATUS = "/grid/status"
RECORDER_READY = "/recorder/ready"  # std_msgs/Bool, latched: every topic of the run matched


def machine_namespace(machine_index: int) -> str:
    """Namespace of machine j (1-based), e.g. /machine_07."""
    if machine_index < 1:
        raise ValueError(f"machine index is 1-based, got {machine_index}")
    return f"/machine_{machine_index:02d}"


def measurement_topic(machine_index: int) -> str:
    return f"{machine_namespace(machine_index)}/measurement"


def command_topic(machine_index: int) -> str:
    return f"{machine_namespace(machine_index)}/command"


def controller_status_topic(machine_index: int) -> str:
    return f"{machine_namespace(machine_index)}/controller_status"
