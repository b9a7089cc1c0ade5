"""The rules that turn what a node knows into diagnostics levels (no graph needed)."""

from __future__ import annotations

import dataclasses

import pytest

pytest.importorskip("diagnostic_msgs")

from dadt_ros.nodes.diagnostics import (
    ERROR,
    OK,
    WARN,
    ArrivalClock,
    Finding,
    InferenceFacts,
    adaptation_findings,
    diagnostic_array,
    inference_findings,
)

HEALTHY = InferenceFacts(
    model_loaded=True,
    active=True,
    silence_s=0.1,
    rate_hz=10.0,
    expected_rate_hz=9.0,
    latency_p95_ms=40.0,
    latency_budget_ms=50.0,
    new_inference_errors=0,
    last_error="",
    refused_update="",
)


def levels(**changes) -> list[bytes]:
    return [f.level for f in inference_findings(dataclasses.replace(HEALTHY, **changes))]


def test_a_healthy_detector_has_no_findings():
    assert inference_findings(HEALTHY) == []
    # Off switches and an inactive node: no input expected, nothing to warn about.
    assert (
        levels(expected_rate_hz=0.0, rate_hz=0.5, latency_budget_ms=0.0, latency_p95_ms=1e4) == []
    )
    assert levels(active=False, silence_s=100.0, rate_hz=0.0) == []
    assert levels(rate_hz=None) == []  # a window not yet watched whole


@pytest.mark.parametrize(
    "changes, level, words",
    [
        ({"model_loaded": False}, ERROR, "no model loaded"),
        (
            {"new_inference_errors": 2, "last_error": "RuntimeError: boom"},
            ERROR,
            "RuntimeError: boom",
        ),
        ({"silence_s": 1.5}, WARN, "no cloud for 1.5 s"),
        ({"rate_hz": 4.0}, WARN, "input rate 4.0 Hz below expected_rate_hz 9"),
        ({"latency_p95_ms": 51.0}, WARN, "p95 latency 51.0 ms over latency_budget_ms 50"),
        ({"refused_update": "'v2' (unreadable)"}, WARN, "refused model update: 'v2' (unreadable)"),
    ],
)
def test_each_rule_gives_its_level(changes, level, words):
    (finding,) = inference_findings(dataclasses.replace(HEALTHY, **changes))
    assert finding.level == level and words in finding.message


def test_the_worst_finding_sets_the_level_and_the_message():
    findings = [Finding(WARN, "slow"), Finding(ERROR, "broken"), Finding(WARN, "late")]
    (status,) = diagnostic_array(None, "n: detector", "/n", findings, "fine", {"k": "v"}).status
    assert status.level == ERROR and status.message == "broken"
    assert (status.name, status.hardware_id) == ("n: detector", "/n")
    assert [(kv.key, kv.value) for kv in status.values] == [("k", "v")]
    (status,) = diagnostic_array(None, "n", "/n", findings[::2], "fine", {}).status
    assert status.level == WARN and status.message == "slow; late"
    (status,) = diagnostic_array(None, "n", "/n", [], "fine", {}).status
    assert status.level == OK and status.message == "fine"


def test_adaptation_levels():
    assert adaptation_findings(True, "accepted") == [] and adaptation_findings(True, None) == []
    assert [f.level for f in adaptation_findings(False, None)] == [ERROR]
    assert [f.level for f in adaptation_findings(True, "failed")] == [ERROR]
    assert [f.level for f in adaptation_findings(True, "diverged")] == [WARN]
    assert [f.level for f in adaptation_findings(True, "rejected")] == [WARN]


def test_arrival_clock_rate_and_silence():
    clock = ArrivalClock(window_s=2.0)
    start = clock.since
    assert clock.rate_hz(start + 1.0) is None  # not a whole window yet
    assert clock.silence_s(start + 1.5) == pytest.approx(1.5)
    for i in range(6):
        clock.add(start + 0.5 + 0.25 * i)
    assert clock.silence_s(start + 2.0) == pytest.approx(0.25)
    assert clock.rate_hz(start + 2.0) == pytest.approx(3.0)  # 6 in the last 2 s
    assert clock.rate_hz(start + 3.2) == pytest.approx(1.5)  # 3 left in the window
