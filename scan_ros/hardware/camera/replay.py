"""Replay a recorded experiment: a video file or a folder of images (sorted by name)."""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2

from scan_ros.hardware.camera.source import CameraError, EndOfStreamError, Frame, FrameSource

IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.bmp', '.tif', '.tiff')


class FileSource(FrameSource):
    """Frames of a video file or an image folder, paced at ``rate_hz``.

    ``rate_hz`` 0 replays a video at its recorded rate and a folder at 30 frames/s;
    ``loop`` starts again at the end, otherwise the end raises :class:`EndOfStreamError`.

    A replay gives the same answer on every run: it is lossless (every frame is tracked,
    in order; a slow consumer slows the replay down instead of skipping frames) and each
    frame is stamped on the recording's own clock (open time + frame number / rate), not
    when a busy machine happened to read it, so the tracker's jump and speed checks see
    the recording's timing.
    """

    lossless = True

    def __init__(self, path: str | os.PathLike, rate_hz: float = 0.0, loop: bool = False
                 ) -> None:
        self.path = Path(path)
        self.name = f'replay {self.path.name}'
        self.rate_hz = float(rate_hz)
        self.loop = loop
        self._files: list[Path] = []
        self._cap = None
        self._index = 0
        self._seq = 0
        self._next_due = 0.0
        self._period = 1 / 30.0
        self._clock0 = 0.0

    def open(self) -> None:
        self.close()
        if self.path.is_dir():
            self._files = sorted(p for p in self.path.iterdir()
                                 if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self._files:
                raise CameraError(f'{self.path}: folder holds no images '
                                  f'({", ".join(IMAGE_SUFFIXES)})')
            recorded = 30.0
        elif self.path.is_file():
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise CameraError(f'{self.path}: not a video OpenCV can decode')
            self._cap = cap
            recorded = float(cap.get(cv2.CAP_PROP_FPS)) or 30.0
        else:
            raise CameraError(f'{self.path}: no such file or folder')
        rate = self.rate_hz if self.rate_hz > 0 else recorded
        self._period = 1.0 / rate
        self._index = 0
        self._next_due = time.monotonic()
        if self._seq == 0:
            self._clock0 = time.time()      # the recording's clock starts at the first open

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._files = []

    def _next_image(self):
        if self._cap is not None:
            ok, image = self._cap.read()
            if not ok and self.loop and self._index > 0:
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self._index = 0
                ok, image = self._cap.read()
            if not ok:
                raise EndOfStreamError(f'{self.path}: replay finished after {self._index} frames')
            name = f'{self.path.name}#{self._index}'
        else:
            if self._index >= len(self._files):
                if not self.loop:
                    raise EndOfStreamError(f'{self.path}: replay finished after {self._index} '
                                      'images')
                self._index = 0
            file = self._files[self._index]
            image = cv2.imread(str(file), cv2.IMREAD_COLOR)
            if image is None:
                raise CameraError(f'{file}: not an image OpenCV can read')
            name = file.name
        self._index += 1
        return image, name

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        if self._cap is None and not self._files:
            raise CameraError(f'{self.path}: not open')
        wait = self._next_due - time.monotonic()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return None
        if wait > 0:
            time.sleep(wait)
        image, name = self._next_image()
        self._next_due = max(self._next_due + self._period, time.monotonic() - self._period)
        stamp = self._clock0 + self._seq * self._period
        self._seq += 1
        return Frame(image, stamp, self._seq, {'file': name})

    def info(self) -> dict[str, str]:
        return {'file': str(self.path), 'rate_hz': f'{1.0 / self._period:g}',
                'loop': str(self.loop)}
