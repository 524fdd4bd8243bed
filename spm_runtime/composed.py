"""The simulator and all controllers as nodes of one process (`ros2 run spm_aec composed`).

The launcher's --composed mode, for fast batch runs; the numbers are those of separate
processes. The lockstep's messages between the simulator and its controller nodes take the
direct routes of spm_runtime.routes (parameter ``composed_transport``: direct, default; dds:
everything through Fast DDS's in-process delivery, the previous design); a topic with an
observer outside the process goes through DDS either way. Takes the simulator's parameters
and the controllers' (machines, kind, ...) together; the exit code is the simulator's.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.node import Node

from spm_runtime.controller_node import ControllerNode, composed_controllers
from spm_runtime.exit_codes import EXIT_CONFIG
from spm_runtime.routes import TRANSPORT_PARAMETER, TRANSPORTS
from spm_runtime.simulator_node import CONFIG_ERRORS, SimulatorNode, run_to_end
from spm_runtime.spin import install_sigterm_as_shutdown


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    install_sigterm_as_shutdown()
    nodes: list[Node] = []  # every node built so far, destroyed on a bad configuration
    try:
        controllers = composed_controllers(args)
        nodes += controllers
        simulator = SimulatorNode()
        nodes.append(simulator)
        direct = transport(simulator) == "direct"
    except (*CONFIG_ERRORS, TypeError) as exc:
        rclpy.logging.get_logger("composed").error(f"bad configuration: {exc}")
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()
        return EXIT_CONFIG
    simulator.host(controllers)
    if direct:
        connect_routes(simulator, controllers)
    try:
        return run_to_end(simulator)
    finally:
        for node in nodes:
            node.destroy_node()
        rclpy.try_shutdown()


def transport(simulator: SimulatorNode) -> str:
    value = simulator.declare_parameter(TRANSPORT_PARAMETER, "direct").value
    if value not in TRANSPORTS:
        raise ValueError(f"parameter {TRANSPORT_PARAMETER} must be one of {TRANSPORTS}, "
                         f"got {value!r}")
    return value


def connect_routes(simulator: SimulatorNode, controllers: list[ControllerNode]) -> None:
    """Each machine's measurement straight to its controller node, its command straight to
    the simulator's gate (through the link filters, as from DDS), both as values; its status
    as CDR bytes to the simulator's recording; only where both ends speak CDR bytes (wire
    "bytes")."""
    if simulator.wire != "bytes":
        return
    listener = simulator.status_listener
    for node in controllers:
        if node.wire != "bytes":
            continue
        machine = node.machine
        simulator.measurement_routes[machine.position].connect(node.on_sample)
        node.command_route.connect(
            lambda command, m=machine: simulator.on_own_command(m, command))
        simulator.routes.append(node.command_route)
        if listener is not None:
            node.status_route.connect(listener.receiver(machine.controller_status_topic))
            simulator.routes.append(node.status_route)


if __name__ == "__main__":
    sys.exit(main())
