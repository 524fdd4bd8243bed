"""A run's discovery server, and the environment of tools that observe a run.

With Fast DDS's simple discovery every participant announces itself to every participant port
it probes and exchanges its endpoints with every participant it meets: with 57 participants on
one host the start-up was discovery traffic on two saturated cores. A Discovery Server (eProsima
Fast DDS documentation, "Discovery Server") is a participant that the others announce
themselves to; it tells each client about the participants it shares a topic with. The wheel's
own server binary does not run as installed (docs/network.md), so the server is a participant
of this process, made a SERVER by its profile (spm_runtime.dds.discovery_profile), on the
domain's server port of 127.0.0.1.

``discovery_server`` (the launcher starts it before anything else and stops it last) serves
until SIGINT/SIGTERM. When the port is taken, another run on the same ROS domain has its server
there: this process says so and waits, and this run's participants use that one.

``spm_aec observe DOMAIN [-- COMMAND ...]`` prints the environment a tool needs to watch a run
launched on this host (its domain; through the domain's discovery server as a SUPER_CLIENT,
which sees the whole graph, when it has one, else the shipped profile's peer probing), or runs
COMMAND in it, e.g. ``spm_aec observe 42 -- ros2 topic echo /grid/status``.
"""

from __future__ import annotations

import argparse
import logging
import os
import shlex
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from spm_runtime.dds import (
    LOOPBACK,
    discovery_server_port,
    discovery_server_running,
    observer_environment,
)
from spm_runtime.exit_codes import EXIT_CONFIG
from spm_runtime.spin import StopRequest

LOG = logging.getLogger("spm_aec.discovery")
NODE_NAME = "discovery_server"
OBSERVER_KEYS = ("ROS_DOMAIN_ID", "RMW_IMPLEMENTATION", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                 "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_FASTRTPS_USE_QOS_FROM_XML")


def start_server_participant() -> Node | None:
    """This process's participant (its profile makes it the SERVER); None when it cannot take
    the port (another run's server got there between the probe and now)."""
    rclpy.init(args=["--ros-args", "--disable-stdout-logs"],
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        # the participant is created with the context's first node
        return Node(NODE_NAME, enable_rosout=False, start_parameter_services=False)
    except Exception as exc:  # rclpy raises its own RCLError types from rmw
        LOG.warning("no server participant: %s", exc)
        rclpy.try_shutdown()
        return None


def serve() -> int:
    """The server participant of this process's ROS_DOMAIN_ID until SIGINT/SIGTERM."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    port = discovery_server_port(domain)
    stop = StopRequest()
    stop.install()
    node = None
    if not discovery_server_running(domain):
        node = start_server_participant()
    if node is not None:
        LOG.info("discovery server of ROS_DOMAIN_ID %d on %s:%d", domain, LOOPBACK, port)
    else:
        LOG.warning("%s:%d is taken: another run on ROS_DOMAIN_ID %d serves discovery there; "
                    "this run uses it", LOOPBACK, port, domain)
    while not stop.requested:
        time.sleep(0.2)
    if node is not None:
        node.destroy_node()
        node.context.try_shutdown()
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="spm_aec observe",
        description="The environment to watch a run launched on this host (any ROS 2 tool: "
                    "ros2 topic, Foxglove's bridge), printed as shell exports or given to "
                    "COMMAND.")
    p.add_argument("domain_id", type=int, help="the run's ROS_DOMAIN_ID (the launcher logs it)")
    p.add_argument("command", nargs=argparse.REMAINDER,
                   help="-- COMMAND [ARGS...]: run it in that environment")
    return p


def main(argv: list[str] | None = None) -> int:
    """``spm_aec observe``."""
    args = build_parser().parse_args(argv)
    try:
        env = observer_environment(args.domain_id)
    except ValueError as exc:
        print(f"spm_aec observe: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    if not discovery_server_running(args.domain_id):
        print(f"spm_aec observe: no discovery server on ROS_DOMAIN_ID {args.domain_id} now: "
              "the peer-probing profile (a composed run, or --discovery peers; start this "
              "after the run has started)", file=sys.stderr)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        for key in OBSERVER_KEYS:
            print(f"export {key}={shlex.quote(env[key])}")
        return 0
    try:
        os.execvpe(command[0], command, env)
    except OSError as exc:
        print(f"spm_aec observe: {command[0]}: {exc}", file=sys.stderr)
        return EXIT_CONFIG


if __name__ == "__main__":
    sys.exit(serve())
