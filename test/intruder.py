"""A foreign ROS 2 node on a run's domain (run as its own process by test/test_security.py).

  python intruder.py attack J           follow machine J's traffic and, at every step k it
                                        sees, publish on J's command topic: commands for J and
                                        step k with u = 1 and a tag made with a key of its own
                                        (right run id, sniffed from the wire), another run's
                                        validly tagged command for step k, and the genuine
                                        command it recorded 40 steps earlier (a replay);
                                        prints what it sent when the run is done
  python intruder.py insider KEY J U    answer every machine's measurement as a controller
                                        holding the run's key would: u = 0, and u = U for
                                        machine J; until the run is done
  python intruder.py samples KEY J      send machine J's controller a sample of another run,
                                        then one of the run of KEY; print which were answered
  python intruder.py forge J            follow machine J's samples and, at every step k it
                                        sees, publish on J's measurement topic: a sample of
                                        another run (validly tagged with that run's key), the
                                        genuine sample with v_t changed (a bad tag), a sample of
                                        its own with the right run id and a made-up tag, and
                                        the genuine sample it recorded 40 steps earlier (a
                                        replay); prints what it sent when the run is done

  python intruder.py grid               publish, every 20 ms until the run is done, another
                                        run's /grid/snapshot, /grid/events and /grid/status (a
                                        final one: state DONE) on the domain; prints how many

Prints "ready" on stderr once its node exists.
"""

import copy
import json
import secrets
import sys
import time

import rclpy
from rclpy.node import Node
from spm_msgs.msg import (
    ExcitationCommand,
    MachineMeasurement,
    ScenarioEvent,
    SimulatorStatus,
    SystemSnapshot,
)

from spm_runtime.auth import RunKeys, read_key_file
from spm_runtime.qos import COMMAND_QOS, EVENTS_QOS, MEASUREMENT_QOS, SNAPSHOT_QOS, STATUS_QOS
from spm_runtime.wire import command_message, tag_measurement
from spm_sim import interface
from spm_sim.interface import MachineId

REPLAY_LAG = 40  # steps: far beyond the simulator's replay window
# another run's /grid messages, as often as a run sends them at a real-time factor of a few: a
# flood would be another test (it displaces the genuine statuses in the launcher's reader)
GRID_EVERY_S = 0.02


class Follower:
    """Follows /grid/status until the run is over (not counting the statuses of the run id
    it publishes itself, if any)."""

    def __init__(self, node: Node, own_run_id: bytes | None = None) -> None:
        self.done = False
        self.own_run_id = own_run_id
        node.create_subscription(SimulatorStatus, interface.STATUS, self.on_status, STATUS_QOS)

    def on_status(self, msg: SimulatorStatus) -> None:
        if self.own_run_id is not None and bytes(msg.run_id) == self.own_run_id:
            return
        self.done = self.done or msg.state in interface.TERMINAL_STATES


def forged(machine: MachineId, step: int, u: float, run_id: bytes) -> ExcitationCommand:
    """Right machine, step and run id; the tag of a key that is not the run's."""
    cmd = command_message(RunKeys.fresh(run_id).signer(machine), machine,
                          MachineMeasurement().header.stamp, step, u, 0, "aec",
                          machine.controller_node, 0)
    return cmd


def attack(node: Node, j: int) -> dict:
    machine = MachineId(j)
    follower = Follower(node)
    pub = node.create_publisher(ExcitationCommand, machine.command_topic, COMMAND_QOS)
    genuine: dict[int, ExcitationCommand] = {}
    seen: list[MachineMeasurement] = []
    other_run = RunKeys.fresh()
    node.create_subscription(ExcitationCommand, machine.command_topic,
                             lambda m: genuine.setdefault(m.step, m)
                             if m.controller_kind != "intruder" else None, COMMAND_QOS)
    node.create_subscription(MachineMeasurement, machine.measurement_topic, seen.append,
                             MEASUREMENT_QOS)
    sent = {"forged": 0, "other_run": 0, "replayed": 0, "steps_seen": 0}
    last_step = -1
    give_up = time.monotonic() + 600
    while rclpy.ok() and not follower.done and time.monotonic() < give_up:
        rclpy.spin_once(node, timeout_sec=0.05)
        fresh = [m for m in seen if m.step > last_step]
        seen.clear()
        for m in fresh:
            k, run_id = m.step, bytes(m.run_id)
            last_step = k
            sent["steps_seen"] += 1
            for _ in range(3):
                cmd = forged(machine, k, 1.0, run_id)
                cmd.controller_kind = "intruder"
                pub.publish(cmd)
                sent["forged"] += 1
            cmd = command_message(other_run.signer(machine), machine, m.header.stamp, k, 1.0,
                                  0, "intruder", machine.controller_node, 0)
            pub.publish(cmd)
            sent["other_run"] += 1
            old = genuine.get(k - REPLAY_LAG)
            if old is not None:
                pub.publish(old)  # exactly as the genuine controller sent it
                sent["replayed"] += 1
    sent["captured"] = len(genuine)
    return sent


def retagged(msg: MachineMeasurement, keys: RunKeys) -> MachineMeasurement:
    """msg as a sample of the run of keys, validly tagged with that run's machine key."""
    return tag_measurement(copy.deepcopy(msg), keys.signer(msg.machine_index))


def forge(node: Node, j: int) -> dict:
    """One forged sample per genuine one it sees, the four kinds in turn: a controller's
    reader keeps only the newest sample, so a burst would hide all but its last."""
    machine = MachineId(j)
    follower = Follower(node)
    pub = node.create_publisher(MachineMeasurement, machine.measurement_topic, MEASUREMENT_QOS)
    seen: list[MachineMeasurement] = []
    genuine: dict[int, MachineMeasurement] = {}
    node.create_subscription(MachineMeasurement, machine.measurement_topic, seen.append,
                             MEASUREMENT_QOS)
    other_run = RunKeys.fresh()
    kinds = ("other_run", "bad_tag", "made_up_tag", "replayed")
    sent = dict.fromkeys(kinds, 0) | {"steps_seen": 0}
    last_step, turn = -1, 0
    give_up = time.monotonic() + 600
    while rclpy.ok() and not follower.done and time.monotonic() < give_up:
        rclpy.spin_once(node, timeout_sec=0.05)
        # its own samples come back too: only the simulator's count
        fresh = [m for m in seen if m.step > last_step and m.header.frame_id != "intruder"]
        seen.clear()
        for m in fresh:
            last_step = m.step
            genuine.setdefault(m.step, m)
            sent["steps_seen"] += 1
            old = genuine.get(m.step - REPLAY_LAG)
            kind = kinds[turn % len(kinds)]
            turn += 1
            if kind == "replayed" and old is None:
                kind = "bad_tag"
            pub.publish(forged_sample(kind, m, old, other_run))
            sent[kind] += 1
    return sent


def forged_sample(kind: str, m: MachineMeasurement, old: MachineMeasurement | None,
                  other_run: RunKeys) -> MachineMeasurement:
    """A forged sample of this kind, made from the genuine sample m of its step."""
    if kind == "replayed":
        return old  # exactly as the simulator sent it, 40 steps before
    out = marked(m)
    if kind == "other_run":
        out.v_t = 0.5
        return retagged(out, other_run)  # validly tagged, for the other run
    if kind == "bad_tag":
        out.v_t = 0.5  # the genuine tag over other values
        return out
    out.omega, out.auth_tag = 3.0, list(secrets.token_bytes(32))  # right run id, made-up tag
    return out


def marked(msg: MachineMeasurement) -> MachineMeasurement:
    """A copy marked (its frame id, which no tag covers) so that the intruder tells its own
    samples from the simulator's when they come back."""
    out = copy.deepcopy(msg)
    out.header.frame_id = "intruder"
    return out


def grid(node: Node) -> dict:
    """Another run's /grid messages, as a second run on the domain would send them: a
    recorder or launcher that took them would record a foreign snapshot, or end its watch on
    a foreign final status."""
    other = RunKeys.fresh().run_id
    follower = Follower(node, own_run_id=other)
    pubs = {topic: node.create_publisher(msg_type, topic, qos) for topic, msg_type, qos in (
        (interface.SNAPSHOT, SystemSnapshot, SNAPSHOT_QOS),
        (interface.EVENTS, ScenarioEvent, EVENTS_QOS),
        (interface.STATUS, SimulatorStatus, STATUS_QOS))}
    snapshot = SystemSnapshot(run_id=list(other), step=7, bus_v=[0.5] * 118)
    event = ScenarioEvent(run_id=list(other), kind="bus_fault", bus=1, description="foreign")
    status = SimulatorStatus(run_id=list(other), state=interface.STATE_DONE, step=7,
                             message="another run's final status")
    sent = {"messages": 0}
    give_up = time.monotonic() + 600
    next_send = time.monotonic()
    while rclpy.ok() and not follower.done and time.monotonic() < give_up:
        rclpy.spin_once(node, timeout_sec=GRID_EVERY_S)
        if time.monotonic() < next_send:  # the run's statuses wake it up far more often
            continue
        next_send += GRID_EVERY_S
        for topic, msg in ((interface.SNAPSHOT, snapshot), (interface.EVENTS, event),
                           (interface.STATUS, status)):
            pubs[topic].publish(msg)
            sent["messages"] += 1
    return sent


def insider(node: Node, key_file: str, j: int, u: float) -> dict:
    """Answers every machine with the run's key (the plant must still clamp u)."""
    keys = read_key_file(key_file)
    follower = Follower(node)
    n = 54
    answered = {"commands": 0}
    pubs = {}
    for machine in MachineId.all(n):
        pubs[machine] = node.create_publisher(ExcitationCommand, machine.command_topic,
                                              COMMAND_QOS)
        signer = keys.signer(machine)

        def answer(m: MachineMeasurement, machine=machine, signer=signer) -> None:
            value = u if machine == j else 0.0
            pubs[machine].publish(command_message(signer, machine, m.header.stamp, m.step,
                                                  value, 0, "aec", machine.controller_node, 0))
            answered["commands"] += 1

        node.create_subscription(MachineMeasurement, machine.measurement_topic, answer,
                                 MEASUREMENT_QOS)
    give_up = time.monotonic() + 300
    while rclpy.ok() and not follower.done and time.monotonic() < give_up:
        rclpy.spin_once(node, timeout_sec=0.05)
    return answered


def samples(node: Node, key_file: str, j: int) -> dict:
    """A sample of another run (step 0), then one of this run (step 1): which were answered."""
    keys = read_key_file(key_file)
    machine = MachineId(j)
    answers: dict[int, ExcitationCommand] = {}
    node.create_subscription(ExcitationCommand, machine.command_topic,
                             lambda m: answers.setdefault(m.step, m), COMMAND_QOS)
    pub = node.create_publisher(MachineMeasurement, machine.measurement_topic, MEASUREMENT_QOS)
    values = dict(machine_index=j, v_t=1.0, delta_rel=0.3, omega=0.0, p_e=1.0, q_e=0.2,
                  e_q_prime=1.05, e_fd=1.8)
    # each validly tagged for its own run (the simulator of the run of KEY would send own)
    foreign = retagged(MachineMeasurement(step=0, **values), RunKeys.fresh())
    own = retagged(MachineMeasurement(step=1, **values), keys)
    deadline = time.monotonic() + 60
    while 1 not in answers and time.monotonic() < deadline:
        pub.publish(foreign)
        pub.publish(own)  # re-sent until answered: the controller answers repeats from cache
        rclpy.spin_once(node, timeout_sec=0.2)
    for _ in range(10):  # and a little longer: an answer to the foreign sample would show
        pub.publish(foreign)
        rclpy.spin_once(node, timeout_sec=0.1)
    return {str(k): {"valid_tag": keys.signer(j).valid(j, v.step, v.u, v.status,
                                                        bytes(v.auth_tag)),
                     "run_id": bytes(v.run_id).hex()} for k, v in answers.items()}


def main() -> None:
    rclpy.init()
    node = Node("intruder")
    print("ready", file=sys.stderr, flush=True)
    mode, args = sys.argv[1], sys.argv[2:]
    if mode == "attack":
        result = attack(node, int(args[0]))
    elif mode == "grid":
        result = grid(node)
    elif mode == "forge":
        result = forge(node, int(args[0]))
    elif mode == "insider":
        result = insider(node, args[0], int(args[1]), float(args[2]))
    else:
        result = samples(node, args[0], int(args[1]))
    print(json.dumps(result), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
