"""The validation gate: a run is published only when it is not worse than the current model."""

from dadt_ros.runtime.adaptation.gate import validation_gate


def test_gate_accepts_within_tolerance_and_rejects_worse_or_unvalidated():
    assert validation_gate(55.0, 50.0, 1.0, 10).accepted
    assert validation_gate(49.5, 50.0, 1.0, 10).accepted  # within the tolerance
    worse = validation_gate(48.0, 50.0, 1.0, 10)
    assert not worse.accepted and "worse by more than 1" in worse.reason
    assert not validation_gate(float("nan"), 0.0, 1.0, 10).accepted
    empty = validation_gate(90.0, 0.0, 1.0, 0)
    assert not empty.accepted and "no labelled objects" in empty.reason
