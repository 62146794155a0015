"""The QoS profiles the nodes share (sim state, policy exchange), defined once for both ends."""

from __future__ import annotations

from typing import Final

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

RELIABLE_QOS: Final[QoSProfile] = QoSProfile(
    depth=10,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Streams every message matters in: sim state, policy requests and replies."""

LATCHED_QOS: Final[QoSProfile] = QoSProfile(
    depth=1,
    history=HistoryPolicy.KEEP_LAST,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""One message a late subscriber still gets (the policy server's info)."""


def sensor_qos(depth: int = 5) -> QoSProfile:
    """Sensor data (best effort, volatile) keeping the newest ``depth`` messages: depth 5 is rclpy's
    ``qos_profile_sensor_data``; a consumer that must keep every frame of a burst asks for more."""
    if depth < 1:
        raise ValueError(f"a QoS depth must be >= 1, got {depth}")
    return QoSProfile(
        depth=depth,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )
