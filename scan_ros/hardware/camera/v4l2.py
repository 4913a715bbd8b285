"""A UVC camera through OpenCV's V4L2 backend (the bench's MOKOSE UC30).

OpenCV's V4L2 backend re-initialises the stream on every format change and applies width
and height only once both are set, so the order is: pixel format (MJPG must be asked for
explicitly; the backend no longer picks it by itself), width, height, frame rate, a
one-frame buffer. Then everything is read back: a UVC driver silently picks the nearest
mode it has, and the differences are reported in :attr:`V4L2Source.warnings`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from scan_ros.hardware.camera.source import CameraError, Frame, FrameSource

PIXEL_FORMATS = ('MJPG', 'YUYV')


def fourcc_text(value: float) -> str:
    """The four characters of an OpenCV FOURCC property value."""
    code = int(value)
    chars = ''.join(chr((code >> (8 * i)) & 0xFF) for i in range(4))
    return chars if chars.isprintable() and code else f'0x{code:08x}'


def device_argument(device: str) -> int | str:
    """'/dev/video2' stays a path, '2' becomes the index 2."""
    text = str(device).strip()
    return int(text) if text.isdigit() else text


def open_v4l2(device: str) -> Any:
    return cv2.VideoCapture(device_argument(device), cv2.CAP_V4L2)


class V4L2Source(FrameSource):
    """Frames from a V4L2 device, with the negotiated mode read back."""

    def __init__(self, device: str = '/dev/video0', width: int = 1280, height: int = 720,
                 fps: float = 30.0, pixel_format: str = 'MJPG', buffer_size: int = 1,
                 capture_factory: Callable[[str], Any] = open_v4l2) -> None:
        if pixel_format not in PIXEL_FORMATS:
            raise CameraError(f'camera {device}: pixel format {pixel_format!r} is not one of '
                              f'{", ".join(PIXEL_FORMATS)}')
        self.device = str(device)
        self.name = f'v4l2 {self.device}'
        self.requested = {'width': int(width), 'height': int(height), 'fps': float(fps),
                          'pixel_format': pixel_format, 'buffer_size': int(buffer_size)}
        self._factory = capture_factory
        self._cap: Any = None
        self._seq = 0
        self.accepted: dict[str, Any] = {}
        self._warnings: list[str] = []

    def open(self) -> None:
        self.close()
        cap = self._factory(self.device)
        if cap is None or not cap.isOpened():
            raise CameraError(f'camera {self.device}: cannot open (missing, busy or no '
                              'permission: is the user in group video?)')
        req = self.requested
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*req['pixel_format']))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, req['width'])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, req['height'])
        cap.set(cv2.CAP_PROP_FPS, req['fps'])
        cap.set(cv2.CAP_PROP_BUFFERSIZE, req['buffer_size'])
        self._cap = cap
        self._read_back()

    def _read_back(self) -> None:
        cap, req = self._cap, self.requested
        got = {
            'width': int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH))),
            'height': int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))),
            'fps': float(cap.get(cv2.CAP_PROP_FPS)),
            'pixel_format': fourcc_text(cap.get(cv2.CAP_PROP_FOURCC)),
            'buffer_size': int(round(cap.get(cv2.CAP_PROP_BUFFERSIZE))),
            'backend': cap.getBackendName() if hasattr(cap, 'getBackendName') else '',
        }
        self.accepted = got
        warn = []
        if (got['width'], got['height']) != (req['width'], req['height']):
            warn.append(f"asked {req['width']}x{req['height']}, driver gave "
                        f"{got['width']}x{got['height']}")
        if abs(got['fps'] - req['fps']) > 0.5:
            warn.append(f"asked {req['fps']:g} fps, driver gave {got['fps']:g} fps")
        if got['pixel_format'] != req['pixel_format']:
            warn.append(f"asked {req['pixel_format']}, driver gave {got['pixel_format']}")
        if got['buffer_size'] != req['buffer_size']:
            warn.append(f"asked a {req['buffer_size']}-frame buffer, driver gave "
                        f"{got['buffer_size']}")
        self._warnings = warn

    def close(self) -> None:
        if self._cap is not None:
            try:
                self._cap.release()
            finally:
                self._cap = None

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        if self._cap is None:
            raise CameraError(f'camera {self.device}: not open')
        ok, image = self._cap.read()
        stamp = time.time()
        if not ok or image is None:
            raise CameraError(f'camera {self.device}: no frame (unplugged or stalled)')
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3):
            raise CameraError(f'camera {self.device}: malformed frame')
        self._seq += 1
        return Frame(image, stamp, self._seq)

    def info(self) -> dict[str, str]:
        a = self.accepted
        if not a:
            return {'device': self.device}
        return {'device': self.device, 'mode': f"{a['width']}x{a['height']} "
                f"{a['pixel_format']} {a['fps']:g} fps, buffer {a['buffer_size']}"}

    @property
    def warnings(self) -> list[str]:
        return list(self._warnings)
