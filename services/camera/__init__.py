"""Camera drivers: replay, RealSense, Kinect v1 (freenect)."""

from services.camera.core import CameraSettings, frame_messages

__all__ = ["CameraSettings", "frame_messages"]
