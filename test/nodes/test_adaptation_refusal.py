"""The adaptation node takes run requests exactly while it is active (in this process, fast):
``~/adapt`` and ``Adapt`` goals share :meth:`AdaptationNode._refusal`."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("rclpy")

import rclpy
from rclpy.context import Context
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from dadt_ros.nodes.adaptation_node import INACTIVE_REASON, AdaptationNode
from dadt_ros.train.synthetic import save_tiny_checkpoint


def test_runs_are_refused_unless_the_node_is_active(ros_domain, tmp_path: Path):
    checkpoint = save_tiny_checkpoint(tmp_path / "v0.pt", 1, version="v0")
    context = Context()
    rclpy.init(context=context)
    overrides = [
        Parameter("autostart", value=False),
        Parameter("checkpoint", value=str(checkpoint)),
        Parameter("buffer_dir", value=str(tmp_path / "buffer")),
        Parameter("device", value="cpu"),
    ]
    node = AdaptationNode(context=context, parameter_overrides=overrides)
    try:
        assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
        assert node._refusal() == INACTIVE_REASON
        assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
        assert node.active and node._refusal() is None
        assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
        assert node._refusal() == INACTIVE_REASON
    finally:
        node.close()
        node.destroy_node()
        rclpy.shutdown(context=context)
