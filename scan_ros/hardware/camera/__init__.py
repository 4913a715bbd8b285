"""Camera frame sources (V4L2, replay, pushed frames, simulated) and the capture thread.

Pure OpenCV/numpy; nothing here imports rclpy.
"""

from scan_ros.hardware.camera.source import (
                                             CameraError,
                                             EndOfStreamError,
                                             Frame,
                                             FrameGrabber,
                                             FrameSource,
)

__all__ = ['CameraError', 'EndOfStreamError', 'Frame', 'FrameGrabber', 'FrameSource']
