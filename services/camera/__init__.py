"""Camera drivers: replay, RealSense, Kinect v1 (freenect)."""

from services.camera.core import CameraSettings, camera_info, frame_messages

__all__ = ["CameraSettings", "camera_info", "frame_messages"]
