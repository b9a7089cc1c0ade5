"""Two emulated machines for DDS tests: network namespaces joined by one veth pair.

Each namespace sees only ``lo`` and its end of the veth (no route, bridge or NAT to anything
else), so whatever a process inside sends can only reach the other namespace. What the
namespaces still share with the host is the file system, ``/dev/shm`` included; see
docs/networking.md for what that means to Fast DDS's shared-memory transport.

Use :func:`two_hosts` as a context manager; it skips the calling test when namespaces cannot be
made here (no ``ip`` command, no CAP_NET_ADMIN/CAP_SYS_ADMIN).
"""

from __future__ import annotations

import itertools
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import ExitStack, contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]
SHM_PROFILE = REPO_ROOT / "config" / "fastdds_shm.xml"
PROBE = Path(__file__).with_name("dds_probe.py")
IP_TIMEOUT_S = 10.0
# A /24 of the private 10/8 block used on our veths only; the third octet varies per pair so
# concurrent harnesses are easy to tell apart in `ip` output (each pair is isolated anyway).
SUBNET_PREFIX = "10.213"

# How a process in an emulated host is configured (docs/networking.md, "Configurations").
# LOCALHOST + ROS_STATIC_PEERS=<peer veth address>, the repository's SHM + UDPv4 profile.
MODE_STATIC_PEER = "static_peer"
# SYSTEM_DEFAULT + a generated profile: UDPv4 only, initial peers 127.0.0.1 and the peer.
MODE_UDP_ONLY = "udp_only"
# LOCALHOST alone, repository profile: must not find the other host.
MODE_LOCALHOST = "localhost"
# SUBNET, repository profile: multicast discovery, which here can only go out on the veth.
MODE_SUBNET = "subnet"
MODES = (MODE_STATIC_PEER, MODE_UDP_ONLY, MODE_LOCALHOST, MODE_SUBNET)

_pair_numbers = itertools.count()
_OUR_NAMESPACE = re.compile(r"^dadt(\d+)n\d+[ab]$")
_DISABLE_IPV6 = (
    "for f in /proc/sys/net/ipv6/conf/default/disable_ipv6 /proc/sys/net/ipv6/conf/all/disable_ipv6;"
    ' do [ -w "$f" ] && echo 1 > "$f"; done; true'
)


class NetnsUnavailable(RuntimeError):
    """Network namespaces or veth pairs cannot be created in this environment."""


class ProbeTimeout(AssertionError):
    """A process in an emulated host did not report the expected event in time."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(
        ["ip", *args], capture_output=True, text=True, timeout=IP_TIMEOUT_S, check=False
    )
    if check and result.returncode != 0:
        raise NetnsUnavailable(f"`ip {' '.join(args)}` failed: {result.stderr.strip()}")
    return result


def udp_only_profile(peer_address: str) -> str:
    """A Fast DDS profile with UDPv4 as its only transport and discovery by unicast to
    127.0.0.1 and ``peer_address``, for ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``.

    Under LOCALHOST or SUBNET rmw_fastrtps appends its own shared-memory and UDPv4 transports to
    those of the profile, so only SYSTEM_DEFAULT leaves the profile in charge. The explicit
    metatraffic unicast locator keeps Fast DDS from adding its default multicast one. Element
    names per the Fast DDS 2.x XML reference, "DomainParticipant profiles" and "Transport
    descriptors" (https://fast-dds.docs.eprosima.com/en/2.14.x/fastdds/xml_configuration/).
    """
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>dadt_udp_only</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="dadt_udp_only" is_default_profile="true">
    <rtps>
      <builtin>
        <metatrafficUnicastLocatorList><locator><udpv4/></locator></metatrafficUnicastLocatorList>
        <initialPeersList>
          <locator><udpv4><address>127.0.0.1</address></udpv4></locator>
          <locator><udpv4><address>{peer_address}</address></udpv4></locator>
        </initialPeersList>
      </builtin>
      <userTransports><transport_id>dadt_udp_only</transport_id></userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""


@dataclass
class HostProcess:
    """A process inside an emulated host whose stdout+stderr lines are collected by a thread.

    Lines that are JSON objects with an ``event`` key are events (see dds_probe.py); all lines
    are kept for failure messages.
    """

    argv: list[str]
    popen: subprocess.Popen[str]
    lines: list[str] = field(default_factory=list)
    _events: queue.Queue[dict | None] = field(default_factory=queue.Queue)

    def __post_init__(self) -> None:
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        assert self.popen.stdout is not None
        for line in self.popen.stdout:
            self.lines.append(line.rstrip("\n"))
            try:
                event = json.loads(line)
            except ValueError:
                continue
            if isinstance(event, dict) and "event" in event:
                self._events.put(event)
        self._events.put(None)  # end of output

    def log(self) -> str:
        return "\n".join(self.lines[-40:])

    def expect(self, *names: str, timeout: float) -> dict:
        """The next event whose name is one of ``names``; ProbeTimeout after ``timeout`` s."""
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            try:
                event = self._events.get(timeout=max(left, 0.0))
            except queue.Empty:
                raise ProbeTimeout(
                    f"no {'/'.join(names)} event within {timeout} s from {self.argv}:\n{self.log()}"
                ) from None
            if event is None:
                self._events.put(None)  # keep the end marker for later calls
                raise ProbeTimeout(
                    f"process exited (rc={self.popen.wait()}) before {'/'.join(names)}:\n"
                    f"{self.log()}"
                )
            if event["event"] in names:
                return event

    def stop(self, timeout: float = 5.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout`` s; the exit status."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
        return self.popen.wait()


@dataclass(frozen=True)
class Host:
    """One emulated machine: a namespace, its veth end and its address on the pair."""

    namespace: str
    interface: str
    address: str
    peer_address: str
    domain_id: int
    workdir: Path

    def udp_profile_path(self) -> Path:
        path = self.workdir / f"{self.namespace}_udp_only.xml"
        if not path.exists():
            path.write_text(udp_only_profile(self.peer_address))
        return path

    def env(self, mode: str = MODE_STATIC_PEER) -> dict:
        """Environment of a ROS process in this host: our domain, Fast DDS, the discovery and
        transports of ``mode`` (one of MODES), nothing ROS-related inherited from the caller."""
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of {', '.join(MODES)}")
        env = {
            k: v
            for k, v in os.environ.items()
            if not k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_", "CYCLONEDDS_"))
        }
        env.update(
            ROS_DOMAIN_ID=str(self.domain_id),
            RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
            PYTHONUNBUFFERED="1",
            # Fast DDS otherwise also loads DEFAULT_FASTRTPS_PROFILES.xml from the cwd.
            SKIP_DEFAULT_XML_FILE="1",
            FASTRTPS_DEFAULT_PROFILES_FILE=str(SHM_PROFILE),
            ROS_AUTOMATIC_DISCOVERY_RANGE={
                MODE_STATIC_PEER: "LOCALHOST",
                MODE_UDP_ONLY: "SYSTEM_DEFAULT",
                MODE_LOCALHOST: "LOCALHOST",
                MODE_SUBNET: "SUBNET",
            }[mode],
        )
        if mode == MODE_STATIC_PEER:
            env["ROS_STATIC_PEERS"] = self.peer_address
        if mode == MODE_UDP_ONLY:
            env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(self.udp_profile_path())
        return env

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        return ["ip", "netns", "exec", self.namespace, *argv]

    def run(self, argv: Sequence[str], timeout: float = IP_TIMEOUT_S) -> str:
        """Run a short command inside the host; its stdout (raises on failure)."""
        result = subprocess.run(
            self.exec_argv(argv), capture_output=True, text=True, timeout=timeout, check=False
        )
        if result.returncode != 0:
            raise NetnsUnavailable(f"{argv} in {self.namespace} failed: {result.stderr.strip()}")
        return result.stdout

    def start_probe(self, *args: str, env: dict) -> HostProcess:
        """``dds_probe.py *args`` inside this host, with ``env`` (see :meth:`env`)."""
        argv = self.exec_argv([sys.executable, str(PROBE), *args])
        popen = subprocess.Popen(
            argv,
            env=env,
            cwd=self.workdir,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        return HostProcess(argv, popen)

    def link_stats(self) -> dict:
        """Kernel counters of this host's veth end (``ip -s``: rx/tx bytes, packets, multicast)."""
        out = _ip("-n", self.namespace, "-j", "-s", "link", "show", self.interface).stdout
        return json.loads(out)[0]["stats64"]

    def tx_bytes(self) -> int:
        """Bytes sent so far on this host's veth end."""
        return int(self.link_stats()["tx"]["bytes"])

    def multicast_packets_sent(self) -> int:
        """IPv4 multicast datagrams sent from this namespace on any interface (``IpExt:
        OutMcastPkts`` of its /proc/net/netstat). The veth's own multicast counter is no use:
        the veth driver leaves it at 0."""
        lines = self.run(["cat", "/proc/net/netstat"]).splitlines()
        for names, values in zip(lines[::2], lines[1::2], strict=False):
            if names.startswith("IpExt:"):
                counters = dict(zip(names.split(), values.split(), strict=True))
                return int(counters["OutMcastPkts"])
        raise NetnsUnavailable(f"no IpExt counters in /proc/net/netstat of {self.namespace}")

    def kill_all(self) -> None:
        """SIGTERM every process still in the namespace, then SIGKILL what survives 2 s."""
        for sig, grace in ((signal.SIGTERM, 2.0), (signal.SIGKILL, 0.0)):
            pids = self.pids()
            for pid in pids:
                with suppress(ProcessLookupError):
                    os.kill(pid, sig)
            deadline = time.monotonic() + grace
            while pids and self.pids() and time.monotonic() < deadline:
                time.sleep(0.05)

    def pids(self) -> list[int]:
        result = _ip("netns", "pids", self.namespace, check=False)
        return [int(p) for p in result.stdout.split()]


@dataclass(frozen=True)
class TwoHosts:
    a: Host
    b: Host


def _wait_running(host: Host, timeout: float = 5.0) -> None:
    """Wait for carrier on the veth: Fast DDS derives its host id from the IPv4 addresses of
    interfaces that are running *when a process starts* (docs/networking.md)."""
    deadline = time.monotonic() + timeout
    while True:
        state = host.run(["cat", f"/sys/class/net/{host.interface}/operstate"]).strip()
        if state == "up":
            return
        if time.monotonic() > deadline:
            raise NetnsUnavailable(f"{host.interface} in {host.namespace} stays {state!r}")
        time.sleep(0.05)


def _create(hosts: TwoHosts, created: list[str]) -> None:
    remove_stale_namespaces()
    for host in (hosts.a, hosts.b):
        _ip("netns", "add", host.namespace)
        created.append(host.namespace)
        # No IPv6 on the veth: the kernel's own router solicitations and MLD reports would
        # otherwise cross it, and the tests count the bytes on it to see what DDS sent.
        host.run(["sh", "-c", _DISABLE_IPV6])
    _ip(
        "link", "add", hosts.a.interface, "netns", hosts.a.namespace, "type", "veth",
        "peer", "name", hosts.b.interface, "netns", hosts.b.namespace,
    )  # fmt: skip
    for host in (hosts.a, hosts.b):
        _ip("-n", host.namespace, "link", "set", "lo", "up")
        _ip("-n", host.namespace, "addr", "add", f"{host.address}/24", "dev", host.interface)
        _ip("-n", host.namespace, "link", "set", host.interface, "up")
    for host in (hosts.a, hosts.b):
        _wait_running(host)


def _destroy(hosts: TwoHosts, created: list[str]) -> list[str]:
    problems = []
    for host in (hosts.a, hosts.b):
        if host.namespace not in created:
            continue
        host.kill_all()
        # Deleting a namespace destroys the veth end inside it, and with it the whole pair.
        result = _ip("netns", "del", host.namespace, check=False)
        if result.returncode != 0:
            problems.append(f"ip netns del {host.namespace}: {result.stderr.strip()}")
    return problems


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_namespaces() -> list[str]:
    """Delete namespaces this harness made in runs that were killed before their teardown
    (their names carry the pid of a process that no longer exists); the names removed."""
    result = _ip("-j", "netns", "list", check=False)
    if result.returncode != 0 or not result.stdout.strip():
        return []
    removed = []
    for entry in json.loads(result.stdout):
        match = _OUR_NAMESPACE.match(entry.get("name", ""))
        if match and not _pid_alive(int(match.group(1))):
            for pid in _ip("netns", "pids", entry["name"], check=False).stdout.split():
                with suppress(ProcessLookupError):
                    os.kill(int(pid), signal.SIGKILL)
            if _ip("netns", "del", entry["name"], check=False).returncode == 0:
                removed.append(entry["name"])
    return removed


@contextmanager
def two_hosts(domain_id: int) -> Iterator[TwoHosts]:
    """Two namespaces ``dadt<pid>n<k>a``/``...b`` joined by a veth pair (10.213.<k>.1/.2),
    ``lo`` and the veth up in each, removed again (processes inside killed) on exit.

    Skips the test when this machine does not let us create them.
    """
    if shutil.which("ip") is None:
        pytest.skip("`ip` (iproute2) not found: install it (apt-get install -y iproute2)")
    number = next(_pair_numbers)
    tag = f"{os.getpid()}n{number}"
    octet = (os.getpid() + number) % 250 + 1
    with ExitStack() as stack:
        workdir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="dadt_netns_")))
        addresses = (f"{SUBNET_PREFIX}.{octet}.1", f"{SUBNET_PREFIX}.{octet}.2")
        a, b = (
            Host(
                namespace=f"dadt{tag}{side}",
                interface=f"dv{tag}{side}",  # <= 15 characters (IFNAMSIZ)
                address=addresses[i],
                peer_address=addresses[1 - i],
                domain_id=domain_id,
                workdir=workdir,
            )
            for i, side in enumerate("ab")
        )
        hosts = TwoHosts(a, b)
        created: list[str] = []
        try:
            try:
                _create(hosts, created)
            except (NetnsUnavailable, OSError, subprocess.TimeoutExpired) as exc:
                pytest.skip(f"cannot emulate two hosts with network namespaces here: {exc}")
            yield hosts
        finally:
            problems = _destroy(hosts, created)
        if problems:
            raise NetnsUnavailable("; ".join(problems))
