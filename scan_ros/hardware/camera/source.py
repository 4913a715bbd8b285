"""The frame-source interface every camera backend implements, and the capture thread.

A :class:`FrameSource` delivers BGR (or grey) uint8 frames with a wall-clock stamp:
a V4L2 camera (:mod:`.v4l2`), a recorded video or image folder (:mod:`.replay`), frames
pushed in from a ROS image topic (:mod:`.pushed`) or the simulated camera (:mod:`.sim`).
:class:`FrameGrabber` runs one source in its own thread and keeps only the newest frame,
so whoever processes frames always gets the latest one and never a queue of old ones.
Nothing here imports rclpy.
"""

from __future__ import annotations

import abc
import collections
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from scan_ros.hardware.interfaces import DeviceError


def quiet_opencv() -> None:
    """Keep OpenCV's own warnings (missing file, camera gone) off stderr: we report them."""
    if hasattr(cv2, 'setLogLevel'):
        cv2.setLogLevel(2)   # errors only


class CameraError(DeviceError):
    """A camera or frame source failed (one line, names the source and the problem)."""


class EndOfStreamError(CameraError):
    """A replayed recording has no more frames."""


@dataclass
class Frame:
    """One image and when it was captured."""

    image: np.ndarray
    stamp_s: float                     # time.time() at capture (or the message's stamp)
    seq: int                           # the source's frame counter
    meta: dict = field(default_factory=dict)


class FrameSource(abc.ABC):
    """A camera-like producer of frames.

    ``lossless`` sources (a replayed recording) must have every frame processed, in
    order: the capture thread waits for each frame to be taken before reading the next,
    instead of replacing it, so that a replay gives the same answer however busy the
    machine is. A live camera is not lossless: the newest frame wins.
    """

    name: str = 'camera'
    lossless: bool = False

    @abc.abstractmethod
    def open(self) -> None:
        """Start delivering frames (raises CameraError)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Stop; safe to call twice or after a failed open."""

    @abc.abstractmethod
    def read(self, timeout_s: float = 1.0) -> Frame | None:
        """The next frame; None if none came within ``timeout_s`` (raises CameraError)."""

    def info(self) -> dict[str, str]:
        """What the source is running at (accepted format, file, ...), for diagnostics."""
        return {}

    @property
    def warnings(self) -> list[str]:
        """Things that differ from what was asked (e.g. the driver chose another size)."""
        return []

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FrameGrabber:
    """Reads a source in a background thread, keeping only the newest frame.

    A frame replaced before anyone took it counts as dropped; gaps in the source's own
    frame counter count too. A ``lossless`` source is not read ahead of the consumer: the
    thread waits until the last frame was taken (nothing is dropped). A failing source is
    closed and reopened every ``reconnect_interval_s``; a replay that ended stops the
    thread (``finished``).
    ``on_frame`` is called from the thread after each new frame (e.g. to wake an executor).
    """

    def __init__(self, source: FrameSource, reconnect_interval_s: float = 1.0,
                 on_frame: Callable[[], None] | None = None) -> None:
        self.source = source
        self.reconnect_interval_s = reconnect_interval_s
        self.on_frame = on_frame
        self._lock = threading.Lock()
        self._taken_cond = threading.Condition(self._lock)
        self._latest: Frame | None = None
        self._taken = True
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened = False
        self.captured = 0
        self.dropped = 0
        self.errors = 0
        self.last_error = ''
        self.finished = False
        self._last_seq: int | None = None
        self._stamps: collections.deque[float] = collections.deque(maxlen=60)

    # --- thread -------------------------------------------------------------------------
    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f'grab-{self.source.name}',
                                        daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        with self._taken_cond:
            self._taken_cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None
        self._close()

    def _close(self) -> None:
        try:
            self.source.close()
        except Exception:  # closing a broken device must not raise from cleanup
            pass
        self._opened = False

    def _fail(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = str(exc) or type(exc).__name__
        self._close()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._opened:
                try:
                    self.source.open()
                    self._opened = True
                    self.last_error = ''
                except CameraError as exc:
                    self._fail(exc)
                    self._stop.wait(self.reconnect_interval_s)
                    continue
            if self.source.lossless and not self._wait_taken(0.2):
                continue
            try:
                frame = self.source.read(timeout_s=0.2)
            except EndOfStreamError as exc:
                self.last_error = str(exc)
                self.finished = True
                self._close()
                return
            except CameraError as exc:
                self._fail(exc)
                self._stop.wait(self.reconnect_interval_s)
                continue
            except Exception as exc:  # a backend bug must not kill capture silently
                self._fail(CameraError(f'{self.source.name}: {type(exc).__name__}: {exc}'))
                self._stop.wait(self.reconnect_interval_s)
                continue
            if frame is not None:
                self._store(frame)

    def _wait_taken(self, timeout_s: float) -> bool:
        """Wait until the last frame was taken (a lossless replay); False on timeout."""
        with self._taken_cond:
            return self._taken_cond.wait_for(lambda: self._taken or self._stop.is_set(),
                                             timeout_s) and not self._stop.is_set()

    def _store(self, frame: Frame) -> None:
        with self._lock:
            if not self._taken:
                self.dropped += 1
            if self._last_seq is not None and frame.seq > self._last_seq + 1:
                self.dropped += frame.seq - self._last_seq - 1
            self._last_seq = frame.seq
            self._latest, self._taken = frame, False
            self.captured += 1
            self._stamps.append(time.monotonic())
        if self.on_frame is not None:
            try:
                self.on_frame()
            except Exception:  # the consumer is gone (node destroyed, context shut down)
                pass

    # --- consumer side ------------------------------------------------------------------
    def take(self) -> Frame | None:
        """The newest frame if it has not been taken yet, else None."""
        with self._lock:
            if self._taken or self._latest is None:
                return None
            self._taken = True
            self._taken_cond.notify_all()
            return self._latest

    def wait(self, timeout_s: float) -> Frame | None:
        """Block until a new frame is there (for scripts and tests)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            frame = self.take()
            if frame is not None:
                return frame
            if self.finished:
                return None
            time.sleep(0.002)
        return None

    @property
    def opened(self) -> bool:
        return self._opened

    def rate_hz(self) -> float:
        """Capture rate over the last frames (0 if fewer than two in the last 2 s)."""
        with self._lock:
            stamps = list(self._stamps)
        now = time.monotonic()
        stamps = [s for s in stamps if now - s < 2.0]
        if len(stamps) < 2 or stamps[-1] <= stamps[0]:
            return 0.0
        return (len(stamps) - 1) / (stamps[-1] - stamps[0])
