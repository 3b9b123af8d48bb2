"""One home for the stack's QoS (issue 12): the rclpy profiles of the nodes and the
offered profiles a bag records are both made from ``dataio.topics``' QosSpec, so they
agree (a bag replayed with ``ros2 bag play`` offers what the nodes offered)."""

import pytest
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from rosbags.interfaces import QosDurability, QosReliability

from r2r_control.dataio import bagio, topics
from r2r_control.ros import node_runtime


@pytest.mark.parametrize("spec, node_qos, bag_qos", [
    (topics.SIGNAL_PUBLISH_QOS, node_runtime.QOS_PUBLISH, bagio.QOS_CONTROL),
    (topics.LATCHED_QOS, node_runtime.QOS_LATCHED, bagio.QOS_LATCHED),
], ids=["signals", "latched"])
def test_node_and_bag_profiles_come_from_one_spec(spec, node_qos, bag_qos):
    assert node_qos.depth == bag_qos.depth == spec.depth
    assert (node_qos.reliability == ReliabilityPolicy.RELIABLE) == spec.reliable
    assert (bag_qos.reliability == QosReliability.RELIABLE) == spec.reliable
    assert (node_qos.durability == DurabilityPolicy.TRANSIENT_LOCAL) == spec.transient_local
    assert (bag_qos.durability == QosDurability.TRANSIENT_LOCAL) == spec.transient_local


def test_a_best_effort_spec_gives_best_effort_profiles():
    spec = topics.QosSpec(reliable=False, transient_local=False, depth=5)
    assert node_runtime.rclpy_qos(spec).reliability == ReliabilityPolicy.BEST_EFFORT
    assert bagio.conventions._bag_qos(spec).reliability == QosReliability.BEST_EFFORT
