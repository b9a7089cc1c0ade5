import pytest

pytest.importorskip("rclpy")

from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

from dadt_ros.nodes.qos import (
    QosConfigError,
    cloud_qos,
    detections_qos,
    model_update_qos,
)


@pytest.mark.parametrize("depth", [1, 3, 5])
def test_model_update_qos_keeps_the_last_checkpoints_for_late_joiners(depth):
    qos = model_update_qos(depth)
    assert qos.reliability == ReliabilityPolicy.RELIABLE
    assert qos.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert qos.history == HistoryPolicy.KEEP_LAST
    assert qos.depth == depth


@pytest.mark.parametrize("depth", [0, 6, -1])
def test_model_update_depth_outside_1_to_5_is_refused(depth):
    with pytest.raises(QosConfigError, match=f"model update depth must be 1..5, got {depth}"):
        model_update_qos(depth)


@pytest.mark.parametrize("depth", [2.0, "3", True])
def test_depth_must_be_an_int(depth):
    with pytest.raises(QosConfigError, match="depth must be an int"):
        model_update_qos(depth)


def test_detections_qos_is_reliable_and_volatile():
    qos = detections_qos()
    assert (qos.reliability, qos.durability) == (
        ReliabilityPolicy.RELIABLE,
        DurabilityPolicy.VOLATILE,
    )
    assert qos.history == HistoryPolicy.KEEP_LAST and qos.depth == 10
    assert detections_qos(50).depth == 50
    with pytest.raises(QosConfigError, match="detections depth must be >= 1, got 0"):
        detections_qos(0)


def test_cloud_sensor_data_matches_the_rmw_preset_but_is_a_fresh_copy():
    qos = cloud_qos("sensor_data")
    assert qos == qos_profile_sensor_data
    assert qos is not qos_profile_sensor_data
    qos.depth = 1  # changing the copy leaves the preset alone
    assert qos_profile_sensor_data.depth == 5


def test_cloud_reliable_keeps_depth_messages():
    qos = cloud_qos("reliable", depth=4)
    assert qos.reliability == ReliabilityPolicy.RELIABLE
    assert qos.durability == DurabilityPolicy.VOLATILE
    assert qos.depth == 4


def test_unknown_cloud_qos_name_is_refused_with_the_choices():
    with pytest.raises(QosConfigError, match="unknown cloud QoS 'best'; choose one of sensor_data"):
        cloud_qos("best")
    assert issubclass(QosConfigError, ValueError)  # the CLI prints ValueErrors as one line
