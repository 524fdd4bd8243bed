"""The host agent of a run across hosts: starts this host's share of the controllers.

    spm_aec host --deployment FILE --name HOST [SCENARIO] [the run's options]

Takes the run's options as the launcher does (spm_aec run: scenario, --controller, --params,
--t-end, ...; the same on every host), checks them and the deployment file before starting
anything, starts one controller process per machine the file puts on HOST (the launcher's
controller command line, spm_runtime.launcher.controller_args) in the run's ROS domain with
the deployment's DDS profile, follows /grid/status, and stops its controllers when the
simulator reports the end of the run, when they have all exited, or on Ctrl-C. Start it
before or after the launcher on the simulator's host: the simulator's handshake waits for
every controller (--handshake-timeout).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

from spm_runtime.auth import KeyFileError, MachineKey, machine_key_path, read_key_file
from spm_runtime.deployment import DeploymentError
from spm_runtime.launcher import (
    Progress,
    RunPlan,
    StatusWatcher,
    machines_here,
    make_plan,
    run_environment,
    start_controllers,
)
from spm_runtime.launcher import build_parser as build_run_parser
from spm_runtime.processes import ProcessSet
from spm_runtime.shm import remove_stale_fastdds_segments
from spm_runtime.spin import StopRequest

LOG = logging.getLogger("spm_aec.host")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="spm_aec host", description=__doc__, add_help=True,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--deployment", type=Path, required=True, metavar="FILE",
                   help="the run's deployment file (docs/network.md)")
    p.add_argument("--name", required=True, metavar="HOST", help="this host's name in FILE")
    p.add_argument("--keys", type=Path, required=True, metavar="DIR",
                   help="this host's machine key files (python -m spm_runtime.auth machines "
                        "RUN_KEY DIR --machines ... on the simulator's host; docs/network.md)")
    p.add_argument("--wait", type=float, default=None, metavar="S",
                   help="give up if the simulator has not reported within S seconds "
                        "(default: wait until Ctrl-C)")
    return p


def host_plan(argv: list[str]) -> tuple[RunPlan, argparse.Namespace]:
    """This host's plan: the run's options checked as the launcher checks them."""
    own, rest = build_parser().parse_known_args(argv)
    args = build_run_parser().parse_args(rest)
    args.deployment = own.deployment
    args.no_record, args.recorder = True, None  # the simulator's host records
    if args.log_dir is None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        args.log_dir = Path("runs") / f"host_{own.name}_{stamp}.logs"
    plan = make_plan(args)
    if own.name not in plan.deployment.hosts:
        raise DeploymentError(f"{own.deployment}: no host named {own.name!r}; hosts are "
                              f"{sorted(plan.deployment.hosts)}")
    if own.name == plan.deployment.simulator:
        raise DeploymentError(f"{own.name} is the simulator's host: start the run there "
                              f"with spm_aec run --deployment {own.deployment}")
    plan.host = own.name
    plan.machine_keys = own.keys
    check_machine_keys(plan)
    return plan, own


def check_machine_keys(plan: RunPlan) -> None:
    """Every controller of this host has its machine's key file (KeyFileError otherwise)."""
    for machine in machines_here(plan):
        path = machine_key_path(plan.machine_keys, machine)
        keys = read_key_file(path)
        if not isinstance(keys, MachineKey):
            raise KeyFileError(f"{path}: the run's key file; a host gets machine key files only")
        keys.signer(machine)  # the file names this machine


def follow(procs: ProcessSet, watcher: StatusWatcher, progress: Progress, stop: StopRequest,
           wait_s: float | None) -> int:
    """Until the run ends (0), every controller here has exited (1), or nothing came from
    the simulator in time (1)."""
    started = time.monotonic()
    while not stop.requested:
        if progress.running_since is None:
            watcher.take_all(0.2)
        else:
            watcher.follow_for(0.2)
        if progress.final is not None:
            return 0
        if not procs.running("controller"):
            LOG.error("every controller here has exited (see %s)", procs.log_dir)
            return 1
        if wait_s is not None and progress.last is None \
                and time.monotonic() - started > wait_s:
            LOG.error("no status from the simulator in %.0f s", wait_s)
            return 1
    return 1


def run_host(plan: RunPlan, own: argparse.Namespace) -> int:
    env = run_environment(plan)
    procs = ProcessSet(env, plan.log_dir)
    progress, stop = Progress(), StopRequest()
    previous = stop.install()
    watcher = StatusWatcher(env, progress)
    code = 1
    try:
        machines = machines_here(plan)
        address = plan.deployment.hosts[plan.host].address
        LOG.info("host %s (%s): controllers of machines %s on ROS_DOMAIN_ID %d; logs in %s",
                 plan.host, address, [int(m) for m in machines], plan.domain_id, plan.log_dir)
        if machines:  # another run's statuses on the domain do not end this host's watch
            watcher.run_id = read_key_file(machine_key_path(plan.machine_keys,
                                                            machines[0])).run_id
            start_controllers(procs, plan, stop)
            code = follow(procs, watcher, progress, stop, own.wait)
        else:
            code = 0
    finally:
        procs.stop(procs.running("controller"))
        procs.close_zygote()
        watcher.close()
        remove_stale_fastdds_segments()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    final = progress.final
    if final is not None:
        LOG.info("run ended: step %d, missed deadlines %d%s", final.step,
                 final.missed_deadlines, f"; {final.message}" if final.message else "")
    return code


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="[host] %(message)s")
    argv = sys.argv[1:] if argv is None else argv
    try:
        plan, own = host_plan(argv)
    except (ValueError, FileNotFoundError) as exc:
        LOG.error("%s", exc)
        return 2
    return run_host(plan, own)


if __name__ == "__main__":
    sys.exit(main())
