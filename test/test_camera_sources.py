"""Frame sources and the capture thread, through real OpenCV code paths."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from scan_ros.hardware.camera.pushed import PushSource, image_from_fields
from scan_ros.hardware.camera.render import ArcShape
from scan_ros.hardware.camera.replay import FileSource
from scan_ros.hardware.camera.sim import SimCameraConfig, SimulatedCamera, sim_camera_model
from scan_ros.hardware.camera.source import (
    CameraError,
    EndOfStreamError,
    Frame,
    FrameGrabber,
    FrameSource,
)
from scan_ros.hardware.camera.v4l2 import V4L2Source, fourcc_text


def _frames(n: int, w: int = 160, h: int = 120) -> list[np.ndarray]:
    out = []
    for i in range(n):
        img = np.full((h, w, 3), 40 + 20 * i, np.uint8)
        cv2.putText(img, str(i), (10, 60), cv2.FONT_HERSHEY_SIMPLEX, 1.5, (255, 255, 255), 3)
        out.append(img)
    return out


def _video(path, frames, fps=25.0) -> None:
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), fps, (w, h))
    assert writer.isOpened()
    for f in frames:
        writer.write(f)
    writer.release()


def test_image_folder_replay_in_order_then_end(tmp_path):
    frames = _frames(4)
    for i, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f'frame_{i:03d}.png'), f)
    (tmp_path / 'notes.txt').write_text('not an image')
    src = FileSource(tmp_path, rate_hz=500.0)
    with src:
        got = [src.read(1.0) for _ in range(4)]
        assert [g.meta['file'] for g in got] == [f'frame_{i:03d}.png' for i in range(4)]
        assert np.array_equal(got[2].image, frames[2])
        with pytest.raises(EndOfStreamError, match='finished after 4'):
            src.read(1.0)
    looped = FileSource(tmp_path, rate_hz=500.0, loop=True)
    with looped:
        names = [looped.read(1.0).meta['file'] for _ in range(6)]
    assert names[4] == 'frame_000.png'


def test_video_replay_paced_and_looped(tmp_path):
    path = tmp_path / 'run.avi'
    _video(path, _frames(5))
    src = FileSource(path, rate_hz=100.0, loop=True)
    with src:
        start = time.monotonic()
        got = [src.read(1.0) for _ in range(8)]
        took = time.monotonic() - start
    assert all(g is not None and g.image.shape == (120, 160, 3) for g in got)
    assert got[5].meta['file'] == 'run.avi#0'        # looped after 5 frames
    assert took > 0.05                                # paced at 100/s, not as fast as possible
    assert float(np.mean(got[1].image)) > float(np.mean(got[0].image))


def test_replay_errors(tmp_path):
    with pytest.raises(CameraError, match='no such file'):
        FileSource(tmp_path / 'missing.avi').open()
    with pytest.raises(CameraError, match='no images'):
        FileSource(tmp_path).open()
    junk = tmp_path / 'junk.avi'
    junk.write_bytes(b'not a video at all')
    with pytest.raises(CameraError, match='decode'):
        FileSource(junk).open()
    folder = tmp_path / 'broken'
    folder.mkdir()
    (folder / 'a.png').write_bytes(b'garbage')
    src = FileSource(folder, rate_hz=100.0)
    src.open()
    with pytest.raises(CameraError, match='a.png'):
        src.read(1.0)


def test_v4l2_missing_device_is_one_line():
    with pytest.raises(CameraError) as info:
        V4L2Source('/dev/video_missing').open()
    assert '/dev/video_missing' in str(info.value) and '\n' not in str(info.value)


def test_v4l2_reports_what_the_driver_accepted(tmp_path):
    """A capture that refuses the requested mode: the read-back values are reported."""
    path = tmp_path / 'cam.avi'
    _video(path, _frames(3), fps=25.0)
    # a real OpenCV capture (on a file, since this machine has no camera) in place of V4L2
    src = V4L2Source('cam', 1920, 1080, 60.0, capture_factory=lambda _: cv2.VideoCapture(
        str(path)))
    src.open()
    try:
        assert src.accepted['width'] == 160 and src.accepted['height'] == 120
        text = '; '.join(src.warnings)
        assert 'asked 1920x1080, driver gave 160x120' in text
        assert 'asked 60 fps, driver gave 25 fps' in text
        assert src.read().image.shape == (120, 160, 3)
        assert '160x120' in src.info()['mode']
    finally:
        src.close()
    assert fourcc_text(cv2.VideoWriter_fourcc(*'MJPG')) == 'MJPG'


def test_image_message_fields():
    bgr = np.random.default_rng(0).integers(0, 255, (6, 5, 3), dtype=np.uint8)
    padded = np.zeros((6, 20), np.uint8)
    padded[:, :15] = bgr.reshape(6, 15)
    assert np.array_equal(image_from_fields('bgr8', 6, 5, 20, padded.tobytes()), bgr)
    rgb = bgr[:, :, ::-1].copy()
    assert np.array_equal(image_from_fields('rgb8', 6, 5, 15, rgb.tobytes()), bgr)
    mono = bgr[:, :, 0].copy()
    assert np.array_equal(image_from_fields('mono8', 6, 5, 5, mono.tobytes()), mono)
    wide = (mono.astype(np.uint16) << 8) | 0x7F
    assert np.array_equal(image_from_fields('mono16', 6, 5, 10, wide.astype('<u2').tobytes()),
                          mono)
    assert np.array_equal(image_from_fields('mono16', 6, 5, 10, wide.astype('>u2').tobytes(),
                                            is_bigendian=True), mono)
    with pytest.raises(CameraError, match='needs 90'):
        image_from_fields('bgr8', 6, 5, 15, bgr.tobytes()[:50])
    with pytest.raises(CameraError, match='not supported'):
        image_from_fields('bayer_rggb8', 6, 5, 5, mono.tobytes())
    with pytest.raises(CameraError, match='step'):
        image_from_fields('bgr8', 6, 5, 10, bgr.tobytes())


class SteppedSource(FrameSource):
    """Delivers one frame per :meth:`release`, so a test knows exactly what was captured."""

    name = 'stepped'

    def __init__(self) -> None:
        self._ready = threading.Semaphore(0)
        self._seq = 0

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def release(self, n: int = 1) -> None:
        for _ in range(n):
            self._ready.release()

    def read(self, timeout_s: float = 1.0) -> Frame | None:
        if not self._ready.acquire(timeout=timeout_s):
            return None
        self._seq += 1
        return Frame(np.full((4, 4), self._seq, np.uint8), time.time(), self._seq)


def _wait_for(predicate, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.002)
    return predicate()


def test_grabber_keeps_only_the_newest_frame():
    source = SteppedSource()
    grabber = FrameGrabber(source)
    grabber.start()
    try:
        started = time.monotonic()
        source.release()
        first = grabber.wait(10.0)
        assert first is not None and first.seq == 1
        assert grabber.take() is None                    # nothing new yet
        source.release(6)                                # a consumer too slow for six
        assert _wait_for(lambda: grabber.captured == 7)
        latest = grabber.take()
        assert latest.seq == 7 and int(latest.image[0, 0]) == 7      # the newest one ...
        assert grabber.take() is None                    # ... once
        assert grabber.dropped == 5                      # 2..6 were replaced, never taken
        rate, elapsed = grabber.rate_hz(), time.monotonic() - started
        if elapsed < 2.0:    # rate_hz looks back 2 s: every capture fell in [started, now]
            assert rate >= 6 / elapsed
    finally:
        grabber.stop()


def test_grabber_on_the_simulated_camera_hands_a_slow_consumer_the_newest_frame():
    cfg = SimCameraConfig()
    cam = SimulatedCamera(lambda: ArcShape(1.0), sim_camera_model(320, 240, cfg), fps=200.0)
    grabber = FrameGrabber(cam)
    grabber.start()
    try:
        first = grabber.wait(10.0)
        assert first is not None and first.meta['tip_m'][0] > 0
        assert _wait_for(lambda: grabber.captured >= first.seq + 6)   # a slow consumer
        latest = grabber.take()
        assert latest.seq >= first.seq + 6 and latest.meta['tip_m'][0] > 0
        assert grabber.dropped >= latest.seq - first.seq - 1
    finally:
        grabber.stop()


def test_push_source_and_grabber_wakeup():
    src = PushSource()
    woken = []
    grabber = FrameGrabber(src, on_frame=lambda: woken.append(1))
    grabber.start()
    try:
        assert _wait_for(lambda: grabber.opened)
        for i in range(3):
            src.push(np.full((4, 4), i, np.uint8), stamp_s=100.0 + i)
            time.sleep(0.05)
        frame = grabber.wait(10.0)
        while frame is not None and frame.stamp_s < 102.0:   # the capture thread lagged
            frame = grabber.wait(10.0)
        assert frame is not None and frame.stamp_s == 102.0 and woken
    finally:
        grabber.stop()


def test_grabber_reports_a_failing_camera_and_keeps_retrying():
    grabber = FrameGrabber(V4L2Source('/dev/video_missing'), reconnect_interval_s=0.05)
    grabber.start()
    try:
        assert _wait_for(lambda: grabber.errors >= 2)
        assert grabber.errors >= 2 and not grabber.opened
        assert '/dev/video_missing' in grabber.last_error
    finally:
        grabber.stop()


def test_sim_shape_source_failure_is_a_camera_error():
    def broken():
        raise RuntimeError('world not ready')
    cam = SimulatedCamera(broken, sim_camera_model(64, 48, SimCameraConfig()), fps=0.0)
    cam.open()
    with pytest.raises(CameraError, match='shape source failed: world not ready'):
        cam.read()
