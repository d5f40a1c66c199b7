"""Which cell streams and ROS 2 types the bridge maps, each way (docs/ros2.md).

Kept apart from the conversions so a cell config loads without importing them.
"""

from __future__ import annotations

from bus.keys import stream_key, stream_of

__all__ = ["INBOUND", "OUTBOUND", "pair_of"]

#: ROS -> cell: (stream pattern, ROS type).
INBOUND: frozenset[tuple[str, str]] = frozenset(
    {
        ("robot/joint_state", "sensor_msgs/msg/JointState"),
        ("camera/{camera}/depth", "sensor_msgs/msg/Image"),
        ("camera/{camera}/rgb", "sensor_msgs/msg/Image"),
        ("camera/{camera}/camera_info", "sensor_msgs/msg/CameraInfo"),
    }
)

#: Cell -> ROS: (stream pattern, ROS type). ``static_transforms`` is the bridge's own.
OUTBOUND: frozenset[tuple[str, str]] = frozenset(
    {
        ("safety/speed_override", "std_msgs/msg/Float64"),
        ("safety/speed_override", "diagnostic_msgs/msg/DiagnosticArray"),
        ("human/skeletons", "visualization_msgs/msg/MarkerArray"),
        ("robot/joint_state", "visualization_msgs/msg/MarkerArray"),
        ("robot/joint_state", "tf2_msgs/msg/TFMessage"),
        ("static_transforms", "tf2_msgs/msg/TFMessage"),
    }
)


def pair_of(direction: str, ros_type: str, stream: str) -> tuple[str, str]:
    """The (stream pattern, ROS type) key of a mapping (``static_transforms`` as is)."""
    if stream == "static_transforms":
        return stream, ros_type
    spec = stream_of(stream_key("c", stream))
    return (spec.pattern if spec else stream), ros_type
