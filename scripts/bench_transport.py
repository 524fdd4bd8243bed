"""Benchmark: what one lockstep round costs with N peer processes, with and without ROS.

The same exchange twice on this machine, side by side: a driver sends a ~200-byte message to
each of N peer processes, each answers with one, and the driver waits for all N answers
before the next round (the simulator's lockstep with its N controllers, and nothing else).

- ``udp``: plain UDP sockets on loopback (Python's socket module, blocking reads): what the
  kernel and the interpreter cost.
- ``rclpy``: rclpy publishers and raw subscriptions (CDR bytes, best effort, keep last 1),
  each side spun by the project's wait-set loop (spm_runtime.spin.TakeLoop), every process in
  its own DDS participant with the launcher's DDS profile: what rclpy, rcl, rmw_fastrtps and
  Fast DDS add.
- ``rclpy-callback``: the same, the peers answering in the DDS thread that received each
  message (spm_runtime.spin.CallbackLoop, as the launched controllers do).

Printed per transport: rounds/s, the driver's CPU per message sent and received, the peers'
CPU per answer (from /proc schedstat, the whole process: every thread), over the measured
rounds only.
The difference is the middleware's share of the runtime's CPU account (docs/design.md,
"Where the CPU of a step goes"; figures: docs/performance.md).

    .venv/bin/python scripts/bench_transport.py [--peers 54] [--rounds 1000]
        [--transports udp,rclpy,rclpy-callback]  (in this order; a name twice runs it twice)
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

PAYLOAD = bytes(200)
TOPIC = "/bench_transport/{}_{}"  # direction, peer


def cpu_s(pid: int) -> float:
    """CPU time of a process, every thread, s: /proc/PID/task/*/schedstat (ns, exact; a
    peer's share of a short run is below the clock tick that /proc/PID/stat counts in)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (OSError, IndexError, ValueError):
            continue  # a thread that ended meanwhile
    return total * 1e-9


# ----------------------------------------------------------------------------- plain UDP
def udp_round_trips(peers: int, rounds: int) -> dict[str, float]:
    driver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    driver.bind(("127.0.0.1", 0))
    sockets, pids = [], []
    for _ in range(peers):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        sockets.append(s)
    back = driver.getsockname()
    for s in sockets:
        pid = os.fork()
        if pid == 0:  # the peer: answer every message (a warm-up round, the measured
            # ones, and a last one after the measurement: alive when its CPU is read)
            for _ in range(rounds + 2):
                s.recv(512)
                s.sendto(PAYLOAD, back)
            os._exit(0)
        pids.append(pid)
    addresses = [s.getsockname() for s in sockets]

    def one_round() -> None:
        for address in addresses:
            driver.sendto(PAYLOAD, address)
        for _ in addresses:
            driver.recv(512)

    def finish() -> None:
        one_round()
        for pid in pids:
            os.waitpid(pid, 0)

    one_round()  # every peer started
    return measure(one_round, rounds, pids, finish)


# ----------------------------------------------------------------------------- rclpy
PEER_LOOPS = {"rclpy": "waitset", "rclpy-callback": "callback"}  # transport -> peers' loop


def rclpy_peer(index: int, loop_kind: str) -> None:
    """One peer process: answer each message on /bench_transport/m/<index>."""
    import rclpy
    from spm_msgs.msg import ExcitationCommand, MachineMeasurement

    from spm_runtime.qos import lockstep_profiles
    from spm_runtime.spin import CallbackLoop, TakeLoop

    rclpy.init()
    node = rclpy.create_node(f"bench_peer_{index}")
    qos, _ = lockstep_profiles(False)
    pub = node.create_publisher(ExcitationCommand, TOPIC.format("c", index), qos)
    node.create_subscription(MachineMeasurement, TOPIC.format("m", index), pub.publish, qos,
                             raw=True)
    loop = CallbackLoop() if loop_kind == "callback" else TakeLoop()
    loop.add_node(node)
    while rclpy.ok():
        loop.spin_once(timeout_sec=0.1)
    # no teardown of the DDS entities: Fast DDS 3.2.3 can deadlock destroying a publisher
    # while the other participants leave (seen here: a peer stuck in removeEndpoint after
    # SIGTERM), as the launched controllers do (spm_runtime.controller_node)
    os._exit(0)


def rclpy_round_trips(peers: int, rounds: int, loop_kind: str) -> dict[str, float]:
    import rclpy
    from spm_msgs.msg import ExcitationCommand, MachineMeasurement

    from spm_runtime.qos import lockstep_profiles
    from spm_runtime.spin import TakeLoop

    procs = [subprocess.Popen([sys.executable, __file__, "--peer", str(k), "--peer-loop",
                               loop_kind]) for k in range(peers)]
    rclpy.init()
    node = rclpy.create_node("bench_driver")
    qos, _ = lockstep_profiles(False)
    answered = [0]
    pubs = [node.create_publisher(MachineMeasurement, TOPIC.format("m", k), qos)
            for k in range(peers)]
    subs = [node.create_subscription(ExcitationCommand, TOPIC.format("c", k),
                                     lambda _: answered.__setitem__(0, answered[0] + 1), qos,
                                     raw=True) for k in range(peers)]
    loop = TakeLoop()
    loop.add_node(node)

    stopped = []

    def stop() -> None:
        """Every peer ended (killed if it does not end on SIGTERM), whatever happened."""
        if stopped:
            return
        stopped.append(True)
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        node.destroy_node()
        rclpy.try_shutdown()

    deadline = time.monotonic() + 120
    while not all(p.get_subscription_count() and s.get_publisher_count()
                  for p, s in zip(pubs, subs, strict=True)):
        loop.spin_once(timeout_sec=0.1)
        if time.monotonic() > deadline:
            stop()
            raise SystemExit("rclpy: the peers were not all discovered in 120 s")

    def one_round() -> None:
        answered[0] = 0
        for pub in pubs:
            pub.publish(PAYLOAD)
        give_up = time.monotonic() + 1.0  # best effort: a lost message ends the round
        while answered[0] < peers and time.monotonic() < give_up:
            loop.spin_once(timeout_sec=0.05)

    try:
        for _ in range(20):
            one_round()
        return measure(one_round, rounds, [p.pid for p in procs], stop)
    except BaseException:  # Ctrl-C or an error mid-run: no peer left behind
        stop()
        raise


# ----------------------------------------------------------------------------- common
def measure(one_round, rounds: int, peer_pids: list[int], finish) -> dict[str, float]:
    me = os.getpid()
    peers_before = sum(cpu_s(p) for p in peer_pids)
    driver_before, start = cpu_s(me), time.perf_counter()
    for _ in range(rounds):
        one_round()
    wall = time.perf_counter() - start
    driver = cpu_s(me) - driver_before
    peers = sum(cpu_s(p) for p in peer_pids) - peers_before
    finish()
    n = len(peer_pids)
    return {"rounds_per_s": rounds / wall, "driver_us_per_peer": driver / rounds / n * 1e6,
            "peer_us_per_answer": peers / rounds / n * 1e6,
            "total_ms_per_round": (driver + peers) / rounds * 1e3}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--peers", type=int, default=54)
    parser.add_argument("--rounds", type=int, default=1000)
    parser.add_argument("--transports", default="udp,rclpy,rclpy-callback",
                        help=f"comma-separated, of: udp, {', '.join(PEER_LOOPS)}")
    parser.add_argument("--json", type=Path, default=None, help="also write the figures here")
    parser.add_argument("--peer", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--peer-loop", default="waitset", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.peer is not None:
        rclpy_peer(args.peer, args.peer_loop)
        return 0
    transports = args.transports.split(",")
    unknown = set(transports) - {"udp", *PEER_LOOPS}
    if unknown:
        parser.error(f"--transports: unknown {', '.join(sorted(unknown))}")
    if "ROS_DOMAIN_ID" not in os.environ:  # a run of its own, as the launcher's
        from spm_runtime.dds import free_domain_id, ros_environment
        from spm_runtime.launcher import find_this_prefix
        find_this_prefix()  # the venv's ament index, without `activate`
        env = ros_environment(free_domain_id(), many_participants=True)
        os.execvpe(sys.executable, [sys.executable, *sys.argv], {**os.environ, **env})
    print(f"lockstep rounds: 1 driver, {args.peers} peer processes, {args.rounds} rounds, "
          f"~200-byte messages each way; CPU from /proc schedstat (every thread)")
    print(f"{'transport':<15} {'rounds/s':>9} {'driver µs/peer':>14} {'peer µs/answer':>15} "
          f"{'total ms/round':>15}")
    figures = []
    for name in transports:
        if name == "udp":
            r = udp_round_trips(args.peers, args.rounds)
        else:
            r = rclpy_round_trips(args.peers, args.rounds, PEER_LOOPS[name])
        print(f"{name:<15} {r['rounds_per_s']:>9.0f} {r['driver_us_per_peer']:>14.1f} "
              f"{r['peer_us_per_answer']:>15.1f} {r['total_ms_per_round']:>15.2f}", flush=True)
        figures.append({"transport": name, "peers": args.peers, **r})
    if args.json:
        args.json.write_text(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
