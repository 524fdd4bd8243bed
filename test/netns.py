"""Test "hosts": Linux network namespaces joined by veth pairs on a bridge, private addresses.

Every name carries the test process's pid (spmt-<pid>-<host>), every address is inside the
namespaces created here (10.231.0.0/24), and ``remove`` ends every process left in them (by
pid: only processes of these namespaces) and deletes them, links with them.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess

import pytest

SUBNET = "10.231.0"
BRIDGE = "br0"


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, check=check,
                          timeout=30)


class NetnsHosts:
    """Host names -> a namespace each; the first is the hub (the bridge lives there)."""

    def __init__(self, names: list[str]) -> None:
        self.prefix = f"spmt-{os.getpid()}"
        self.names = names
        self.namespaces = {name: f"{self.prefix}-{name}" for name in names}
        self.addresses = {name: f"{SUBNET}.{i + 1}" for i, name in enumerate(names)}

    def create(self) -> None:
        hub = self.namespaces[self.names[0]]
        for ns in self.namespaces.values():
            ip("netns", "add", ns)
            ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", hub, "link", "add", BRIDGE, "type", "bridge")
        ip("-n", hub, "addr", "add", f"{self.addresses[self.names[0]]}/24", "dev", BRIDGE)
        ip("-n", hub, "link", "set", BRIDGE, "up")
        for name in self.names[1:]:
            ns = self.namespaces[name]
            # both ends created inside the namespaces: no name ever exists outside them
            ip("link", "add", f"to-{name}", "netns", hub, "type", "veth", "peer", "name",
               "eth0", "netns", ns)
            ip("-n", hub, "link", "set", f"to-{name}", "master", BRIDGE, "up")
            ip("-n", ns, "addr", "add", f"{self.addresses[name]}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")

    def command(self, name: str, args: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespaces[name], *args]

    def traffic_bytes(self, name: str) -> tuple[int, int]:
        """(received, sent) bytes on a host's link to the hub."""
        out = json.loads(ip("-n", self.namespaces[name], "-s", "-j", "link", "show",
                            "eth0").stdout)[0]["stats64"]
        return out["rx"]["bytes"], out["tx"]["bytes"]

    def existing(self) -> list[str]:
        listed = ip("netns", "list", check=False).stdout.split()
        return [ns for ns in listed if ns in self.namespaces.values()]

    def remove(self) -> None:
        """End what runs in these namespaces (by pid) and delete them (their links too)."""
        for ns in self.existing():
            pids = ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                with contextlib.suppress(ProcessLookupError, ValueError):
                    os.kill(int(pid), signal.SIGKILL)
            ip("netns", "del", ns, check=False)


def make_hosts(names: list[str]) -> NetnsHosts:
    """The namespaces, or a skip (not root, not CI) / failure (CI) when they cannot be made."""
    under_ci = os.environ.get("CI", "").lower() == "true"
    if os.geteuid() != 0 and not under_ci:
        pytest.skip("network namespaces need root (CI runs as root)")
    net = NetnsHosts(names)
    try:
        net.create()
    except (subprocess.CalledProcessError, FileNotFoundError) as exc:
        net.remove()
        detail = getattr(exc, "stderr", "") or str(exc)
        if under_ci:
            pytest.fail(f"could not create network namespaces: {detail}")
        pytest.skip(f"could not create network namespaces: {detail}")
    return net
