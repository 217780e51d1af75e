"""The QoS profiles of the project's topics (one definition for every node)."""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["LATCHED_QOS"]

#: Latched topics (the value grid, the kernel slice): reliable, transient local, depth 1 - a subscriber
#: that joins late still gets the last message.
LATCHED_QOS = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
