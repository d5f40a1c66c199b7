"""The ROS 2 bridge service: ROS 2 topics over rmw_zenoh's wire format on the cell's
zenoh bus, mapped to and from cell streams (docs/ros2.md)."""

from services.ros2_bridge.settings import Ros2BridgeSettings, Ros2Topic, StaticTransform

__all__ = ["Ros2BridgeSettings", "Ros2Topic", "StaticTransform"]
