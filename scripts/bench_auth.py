"""What authenticating the commands costs per step: the controller's tag, the simulator's check.

Side by side, in one process, interleaved repetitions (medians): a command encoded and taken
with the HMAC-SHA256 tag and the gate (spm_runtime.auth, spm_runtime.lockstep.CommandGate)
against the same bytes with the tag left constant and only the checks the simulator made
before (machine index, finite u, current step); and the tag itself, computed from the key's
SHA-256 states (spm_runtime.auth.Sha256Mac) against the standard library's ``hmac.digest``
(the previous design). Prints µs per command and the CPU per lockstep step of 54 machines.

    .venv/bin/python scripts/bench_auth.py [--repeat 5] [--number 20000]
"""

from __future__ import annotations

import argparse
import hmac
import math
import statistics
import timeit

import numpy as np

from spm_runtime.auth import NO_TAG, RunKeys, command_bytes
from spm_runtime.lockstep import CommandGate
from spm_runtime.wire import CommandDecoder, CommandEncoder
from spm_sim.interface import MachineId

MACHINES = 54


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--number", type=int, default=20000)
    args = parser.parse_args()
    keys = RunKeys.fresh()
    machine = MachineId(7)
    encoder = CommandEncoder(machine, "aec", machine.controller_node, keys.signer(machine))
    decoder = CommandDecoder()
    gate = CommandGate(keys, np.full(MACHINES, 0.1))
    fields = {"sec": 1, "nanosec": 0, "step": 5, "u": 0.01, "status": 0, "rejected_inputs": 0}
    data = encoder.encode(**fields)
    untagged = encoder.layout.encode(*(
        {"header.stamp.sec": 1, "header.stamp.nanosec": 0, "auth_tag": NO_TAG, **fields}[s]
        for s in encoder.layout.slots))

    def previous_checks(j: int, current: int, index: int, step: int, u: float) -> bool:
        return index == j + 1 and math.isfinite(u) and step == current

    signer = keys.signer(machine)
    tagged = command_bytes(machine, 5, 0.01, 0, keys.run_id)
    cases = {
        "tag: the key's SHA-256 states": lambda: signer.tag(machine, 5, 0.01, 0),
        "tag: hmac.digest (previous design)": lambda: hmac.digest(
            signer.key, command_bytes(machine, 5, 0.01, 0, keys.run_id), "sha256"),
        "controller: encode, tagged": lambda: encoder.encode(**fields),
        "controller: encode, constant tag": lambda: encoder.layout.encode(
            1, 0, 5, 0.01, 0, 0, NO_TAG),
        "simulator: decode + gate": lambda: gate.admit(6, 5, *decoder.decode(data)),
        "simulator: decode + previous checks": lambda: previous_checks(
            6, 5, *decoder.decode(untagged)[:3]),
    }
    assert encoder.layout.slots[-1] == "auth_tag"
    assert signer.tag(machine, 5, 0.01, 0) == hmac.digest(signer.key, tagged, "sha256")
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeat):  # interleaved: the machine's load hits every case alike
        for name, fn in cases.items():
            times[name].append(timeit.timeit(fn, number=args.number) / args.number * 1e6)
    print(f"µs per command, median of {args.repeat} x {args.number}:")
    for name, values in times.items():
        print(f"  {name:38s} {statistics.median(values):7.2f}")
    added = (statistics.median(times["controller: encode, tagged"])
             - statistics.median(times["controller: encode, constant tag"])
             + statistics.median(times["simulator: decode + gate"])
             - statistics.median(times["simulator: decode + previous checks"]))
    print(f"added CPU per lockstep step, {MACHINES} machines: {added * MACHINES / 1e3:.3f} ms")
    saved = (statistics.median(times["tag: hmac.digest (previous design)"])
             - statistics.median(times["tag: the key's SHA-256 states"]))
    print(f"saved against hmac.digest per lockstep step (two tags per machine: controller and "
          f"simulator): {2 * saved * MACHINES / 1e3:.3f} ms")


if __name__ == "__main__":
    main()
