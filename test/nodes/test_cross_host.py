"""DDS between two emulated machines (network namespaces joined by a veth, see netns.py).

The probes (dds_probe.py) run inside the namespaces with the QoS of dadt_ros.nodes.qos; the
tests check what arrives, and count the bytes on the veth to be sure the data went over the
"network" and not through the /dev/shm that the namespaces share.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import time

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("dadt_interfaces.msg")
pytest.importorskip("vision_msgs.msg")

import netns
from netns import (
    MODE_LOCALHOST,
    MODE_STATIC_PEER,
    MODE_UDP_ONLY,
    NetnsUnavailable,
    two_hosts,
)

MODEL_BYTES = 10 * 1024 * 1024
MODEL_SEED = 7
DETECTION_COUNT = 20
DETECTION_RATE_HZ = 10.0
START_TIMEOUT_S = 20.0  # process start, discovery and a 10 MB transfer on 2 loaded cores


@pytest.fixture
def hosts(ros_domain: int):
    with two_hosts(ros_domain) as pair:
        yield pair


def host_id(gid_hex: str) -> str:
    """Fast DDS puts its 16-bit host id right after the 2-byte vendor id of a GUID prefix."""
    return gid_hex[4:8]


def assert_no_multicast_sent(hosts) -> None:
    """Discovery is unicast only: to 127.0.0.1 and to the static peer."""
    for host in (hosts.a, hosts.b):
        assert host.multicast_packets_sent() == 0, f"{host.namespace} sent multicast"


@pytest.mark.parametrize("mode", [MODE_STATIC_PEER, MODE_UDP_ONLY])
def test_model_update_reaches_a_late_joiner_on_the_other_host(hosts, mode):
    sent_before = hosts.a.tx_bytes()
    publisher = hosts.a.start_probe(
        "publish-model", "--size", str(MODEL_BYTES), "--seed", str(MODEL_SEED),
        "--linger", "45", env=hosts.a.env(mode),
    )  # fmt: skip
    published = publisher.expect("published", timeout=START_TIMEOUT_S)
    # Host B's subscriber only exists from here on: the sample can only come from the
    # transient-local history of A's writer.
    receiver = hosts.b.start_probe(
        "receive-model", "--timeout", str(START_TIMEOUT_S), env=hosts.b.env(mode)
    )
    received = receiver.expect("received", "timeout", timeout=START_TIMEOUT_S + 10)
    publisher.stop()
    assert received["event"] == "received", receiver.log()
    expected = hashlib.sha256(np.random.default_rng(MODEL_SEED).bytes(MODEL_BYTES)).hexdigest()
    assert published["sha256"] == expected
    assert received["size"] == MODEL_BYTES
    assert received["sha256"] == received["declared_sha256"] == expected
    # Different addresses give the two hosts different Fast DDS host ids, so even where
    # shared memory is on (static_peer) the 10 MB had to cross the veth.
    [publisher_gid] = received["publisher_gids"]
    [subscriber_gid] = received["subscriber_gids"]
    assert host_id(publisher_gid) != host_id(subscriber_gid)
    assert hosts.a.tx_bytes() - sent_before >= MODEL_BYTES
    assert_no_multicast_sent(hosts)


def test_detections_stream_arrives_complete_and_in_order(hosts):
    # LOCALHOST + static peer with the repository's profile, as the nodes run.
    env_a, env_b = hosts.a.env(MODE_STATIC_PEER), hosts.b.env(MODE_STATIC_PEER)
    receiver = hosts.b.start_probe(
        "receive-detections", "--count", str(DETECTION_COUNT), "--timeout", "30", env=env_b
    )
    receiver.expect("ready", timeout=START_TIMEOUT_S)
    publisher = hosts.a.start_probe(
        "publish-detections", "--count", str(DETECTION_COUNT),
        "--rate", str(DETECTION_RATE_HZ), "--timeout", str(START_TIMEOUT_S), env=env_a,
    )  # fmt: skip
    done = publisher.expect("done", "timeout", timeout=START_TIMEOUT_S + 15)
    received = receiver.expect("received", "timeout", timeout=15)
    assert done == {"event": "done", "sent": DETECTION_COUNT, "acked": True}, publisher.log()
    assert received["event"] == "received", receiver.log()
    assert received["seqs"] == list(range(DETECTION_COUNT))
    assert received["intact"], "detections differ from what host A published"
    assert_no_multicast_sent(hosts)


@pytest.mark.parametrize(
    ("mode", "expected"),
    [(MODE_STATIC_PEER, "discovered"), (MODE_LOCALHOST, "not_discovered")],
)
def test_other_host_is_found_only_through_its_static_peer_address(hosts, mode, expected):
    advertiser = hosts.a.start_probe("advertise", "--linger", "30", env=hosts.a.env(mode))
    advertiser.expect("ready", timeout=START_TIMEOUT_S)
    # Longer than Fast DDS's 3 s participant announcement period (ParticipantAnnouncement
    # defaults, Fast DDS 2.x "Discovery settings" XML reference).
    finder = hosts.b.start_probe("discover", "--timeout", "8", env=hosts.b.env(mode))
    outcome = finder.expect("discovered", "not_discovered", timeout=START_TIMEOUT_S + 8)
    assert outcome["event"] == expected, finder.log()
    assert_no_multicast_sent(hosts)
    if mode == MODE_LOCALHOST:
        # Not one DDS packet left either host: LOCALHOST alone never talks to the veth.
        assert hosts.a.tx_bytes() == hosts.b.tx_bytes() == 0


def _netns_names() -> set[str]:
    out = subprocess.run(["ip", "-j", "netns", "list"], capture_output=True, text=True, check=True)
    return {entry["name"] for entry in json.loads(out.stdout or "[]")}


def test_each_host_sees_only_loopback_and_its_veth(hosts):
    for host in (hosts.a, hosts.b):
        links = json.loads(host.run(["ip", "-j", "link", "show"]))
        assert sorted(link["ifname"] for link in links) == sorted(["lo", host.interface])
        routes = json.loads(host.run(["ip", "-j", "route", "show"]))
        prefix = host.address.rsplit(".", 1)[0]
        assert [route["dst"] for route in routes] == [f"{prefix}.0/24"]  # no default route


def test_two_hosts_removes_namespaces_and_their_processes_after_a_failure(ros_domain):
    with pytest.raises(RuntimeError, match="test body failed"), two_hosts(ros_domain) as hosts:
        names = {hosts.a.namespace, hosts.b.namespace}
        assert names <= _netns_names()
        sleeper = subprocess.Popen(hosts.b.exec_argv(["sleep", "60"]))
        deadline = time.monotonic() + 5
        while sleeper.pid not in hosts.b.pids() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sleeper.pid in hosts.b.pids()
        raise RuntimeError("test body failed")
    assert sleeper.wait(timeout=5) != 0  # killed by the teardown, not finished
    assert not names & _netns_names()


def test_namespaces_left_by_a_killed_run_are_removed(ros_domain):
    finished = subprocess.Popen(["true"])
    finished.wait()  # its pid now belongs to no process, like that of a SIGKILLed pytest
    stale = f"dadt{finished.pid}n0a"
    subprocess.run(["ip", "netns", "add", stale], check=True, capture_output=True)
    try:
        with two_hosts(ros_domain) as hosts:
            assert stale not in _netns_names()
            assert hosts.a.namespace in _netns_names()  # live runs' namespaces stay
    finally:
        subprocess.run(["ip", "netns", "del", stale], capture_output=True)


def test_two_hosts_skips_without_the_ip_command(monkeypatch, ros_domain):
    monkeypatch.setattr(netns.shutil, "which", lambda name: None)
    with pytest.raises(pytest.skip.Exception, match="iproute2"), two_hosts(ros_domain):
        pytest.fail("body must not run")


def test_two_hosts_skips_when_namespaces_are_not_permitted(monkeypatch, ros_domain):
    def refuse(*args, check=True):
        raise NetnsUnavailable("`ip netns add` failed: Operation not permitted")

    monkeypatch.setattr(netns, "_ip", refuse)
    with pytest.raises(pytest.skip.Exception, match="Operation not permitted"):
        with two_hosts(ros_domain):
            pytest.fail("body must not run")


def test_host_env_sets_discovery_per_mode_and_rejects_unknown_modes(tmp_path, monkeypatch):
    monkeypatch.setenv("ROS_STATIC_PEERS", "192.0.2.1")  # the caller's must not leak in
    host = netns.Host("ns", "veth", "10.213.1.1", "10.213.1.2", domain_id=5, workdir=tmp_path)
    static = host.env(MODE_STATIC_PEER)
    assert (static["ROS_AUTOMATIC_DISCOVERY_RANGE"], static["ROS_STATIC_PEERS"]) == (
        "LOCALHOST",
        "10.213.1.2",
    )
    assert "ROS_STATIC_PEERS" not in host.env(MODE_LOCALHOST)
    udp = host.env(MODE_UDP_ONLY)
    assert udp["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    profile = (tmp_path / "ns_udp_only.xml").read_text()
    assert udp["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(tmp_path / "ns_udp_only.xml")
    assert "<address>10.213.1.2</address>" in profile and "SHM" not in profile
    with pytest.raises(ValueError, match="unknown mode 'multicast'"):
        host.env("multicast")
