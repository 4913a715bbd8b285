"""Frames handed in from outside (the camera node's sensor_msgs/Image subscription).

:func:`image_from_fields` turns the fields of a sensor_msgs/Image into a numpy image
without cv_bridge (whose OpenCV may differ from ours); :class:`PushSource` holds the
newest pushed frame for the capture thread.
"""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np

from scan_ros.hardware.camera.source import CameraError, Frame, FrameSource

# encoding -> (channels, dtype, conversion to BGR or None)
ENCODINGS = {
    'bgr8': (3, np.uint8, None),
    'rgb8': (3, np.uint8, cv2.COLOR_RGB2BGR),
    'bgra8': (4, np.uint8, cv2.COLOR_BGRA2BGR),
    'rgba8': (4, np.uint8, cv2.COLOR_RGBA2BGR),
    'mono8': (1, np.uint8, None),
    '8uc1': (1, np.uint8, None),
    '8uc3': (3, np.uint8, None),
    'mono16': (1, np.uint16, None),
    'yuv422_yuy2': (2, np.uint8, cv2.COLOR_YUV2BGR_YUY2),
    'yuyv': (2, np.uint8, cv2.COLOR_YUV2BGR_YUY2),
}


def image_from_fields(encoding: str, height: int, width: int, step: int, data: bytes,
                      is_bigendian: bool = False) -> np.ndarray:
    """A uint8 BGR (or grey) image from sensor_msgs/Image fields; CameraError if malformed."""
    enc = encoding.lower()
    if enc not in ENCODINGS:
        raise CameraError(f'image encoding {encoding!r} not supported '
                          f'({", ".join(sorted(ENCODINGS))})')
    channels, dtype, conversion = ENCODINGS[enc]
    item = np.dtype(dtype).itemsize
    row = width * channels * item
    if height <= 0 or width <= 0 or step < row:
        raise CameraError(f'malformed image: {width}x{height} {encoding} with step {step}')
    try:
        buf = np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        buf = np.asarray(data, dtype=np.uint8).ravel()
    if buf.size < step * height:
        raise CameraError(f'malformed image: {buf.size} bytes, {width}x{height} {encoding} '
                          f'needs {step * height}')
    rows = np.ascontiguousarray(buf[:step * height].reshape(height, step)[:, :row])
    if item > 1:
        wide = rows.view('>u2' if is_bigendian else '<u2').reshape(height, width)
        return (wide >> 8).astype(np.uint8)
    img = rows
    img = img.reshape(height, width, channels) if channels > 1 else img.reshape(height, width)
    if conversion is not None:
        img = cv2.cvtColor(img, conversion)
    return img


class PushSource(FrameSource):
    """Keeps the newest pushed frame; ``read`` waits for the next one."""

    def __init__(self, name: str = 'image topic') -> None:
        self.name = name
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._seq = 0
        self._open = False
        self.rejected = 0
        self.last_problem = ''

    def open(self) -> None:
        with self._cond:
            self._open = True

    def close(self) -> None:
        with self._cond:
            self._open = False
            self._frame = None
            self._cond.notify_all()

    def push(self, image: np.ndarray, stamp_s: float | None = None) -> None:
        """Hand in one frame (any thread). The previous one is replaced if not read yet."""
        with self._cond:
            self._seq += 1
            self._frame = Frame(image, time.time() if stamp_s is None else float(stamp_s),
                                self._seq)
            self._cond.notify_all()

    def reject(self, problem: str) -> None:
        """Count a message that could not be turned into a frame."""
        with self._cond:
            self.rejected += 1
            self.last_problem = problem

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        with self._cond:
            if not self._open:
                raise CameraError(f'{self.name}: not open')
            if self._frame is None:
                self._cond.wait(timeout_s)
            frame, self._frame = self._frame, None
            return frame

    def info(self) -> dict[str, str]:
        out = {'source': self.name, 'rejected_messages': str(self.rejected)}
        if self.last_problem:
            out['last_problem'] = self.last_problem
        return out
