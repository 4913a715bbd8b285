"""The virtual bench: the simulated rig behind emulated devices on pseudo-terminals.

A separate process (executable ``virtual_bench``) runs one :class:`SimulatedRig` on the real
monotonic clock and exposes

* one Dynamixel bus (Protocol 1.0 or 2.0) holding the rig's servos, and
* one force display per cable,

each on its own pty, so the unmodified real backends (servo_node with ``backend: dynamixel``,
tension_node with ``backend: serial``) run against it. It prints the port paths, and can
write them to a JSON file and keep stable symlinks (``link_dir``/servo_bus, ``link_dir``/
cable_a, ...) that survive an emulated unplug and replug.

It also runs the simulated camera: frames of the rig's shape handed to a ``camera_sink``
(under ROS, sim_rig_node publishes them on camera/image_raw, as a camera driver would), and
the camera's exact calibration written where camera_node reads it
(``camera_calibration_file``, by default ``link_dir``/camera_calibration.yaml).

    python -m scan_ros.hardware.sim.virtual_bench --config config/sim_rig.yaml

The world is read from the ``sim`` section of the file, the devices from ``virtual_bench``.
This executable has no ROS: it exposes the ptys and writes the calibration, but publishes
no frames (run sim_rig_node with ``virtual_bench: true`` for the whole bench over ROS).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from scan_ros.config import ConfigError, config_path, load_section, setting
from scan_ros.hardware.camera.render import MARKER_BGR
from scan_ros.hardware.camera.sim import SimCameraConfig
from scan_ros.hardware.camera.source import Frame
from scan_ros.hardware.interfaces import TensionSource
from scan_ros.hardware.sim.config import load_sim_config
from scan_ros.hardware.sim.world import SimulatedRig
from scan_ros.stop_signals import StopSignals, say

SECTION = 'virtual_bench'
SERVO_PORT = 'servo_bus'
CALIBRATION_NAME = 'camera_calibration.yaml'   # in link_dir unless camera_calibration_file

FrameSink = Callable[[Frame], None]


@dataclass
class VirtualBenchConfig(SimCameraConfig):
    """The emulated devices of the virtual bench (``virtual_bench`` section).

    The simulated camera is seen like camera_node's ``sim`` source (the ``sim_*`` fields).
    """

    protocol: int = setting(1, 'Dynamixel protocol the servos speak (1 = MX-28 stock, 2)',
                            low=1, high=2)
    baud: int = setting(1000000, 'baud rate of the emulated Dynamixel bus (wire timing)',
                        low=9600, high=4500000)
    return_delay_us: int = setting(0, 'return delay time of every emulated servo [us]',
                                   low=0, high=508)
    loadcell_format: str = setting('ascii_line', 'frame format of the emulated displays',
                                   choices=('ascii_line', 'xk3190_stx', 'xk3190_eq',
                                            'xk3190_eq_reversed'))
    loadcell_rate_hz: float = setting(50.0, 'frames per second of each display',
                                      low=0.1, high=2000.0)
    loadcell_unit: str = setting('kg', 'unit the displays show', choices=('kg', 'N', 'g', 'lb'))
    link_dir: str = setting('', 'folder for stable symlinks <link_dir>/servo_bus, '
                            '<link_dir>/cable_a, ... (they survive an unplug/replug); '
                            'empty = none')
    ports_file: str = setting('', 'write {port name: path} as JSON to this file (removed '
                              'on exit); empty = none')
    camera_width: int = setting(640, 'image width of the simulated camera [px]',
                                low=16, high=8192)
    camera_height: int = setting(480, 'image height of the simulated camera [px]',
                                 low=16, high=8192)
    camera_fps: float = setting(30.0, 'frame rate of the simulated camera [1/s]',
                                low=0.5, high=240.0)
    camera_marker_color: str = setting('red', 'colour of the bead drawn on the tip; none = '
                                       'no bead', choices=('none', *MARKER_BGR))
    camera_marker_diameter_m: float = setting(0.0035, 'diameter of the drawn tip bead [m]',
                                              low=0.0005, high=0.02)
    camera_calibration_file: str = setting(
        '', 'write the simulated camera\'s exact calibration here (for camera_node\'s '
        'calibration_file); empty = <link_dir>/camera_calibration.yaml, or none without '
        'link_dir')


class Device(Protocol):
    """What the bench needs of an emulator: start, stop and the path a driver opens."""

    path: str

    def start(self) -> Any: ...

    def stop(self) -> None: ...


class LoadCellSignal(TensionSource):
    """What a load cell puts out: the rig's tension plus its offset and noise.

    The display emulators read a :class:`TensionSource`; this one gives them the measured
    (noisy) value, so the drivers see the same signal as on the in-process backend.
    """

    def __init__(self, rig: SimulatedRig) -> None:
        self.rig = rig

    def tension_n(self, channel: str, now_s: float) -> float:
        return self.rig.measured_tension_n(channel, now_s)


ServoFactory = Callable[[SimulatedRig, VirtualBenchConfig, str | None], Device]
LoadCellFactory = Callable[[TensionSource, str, VirtualBenchConfig, str | None], Device]


def dynamixel_bus(rig: SimulatedRig, cfg: VirtualBenchConfig, link: str | None) -> Device:
    """The servo helper's Dynamixel emulator, its shafts driven by the rig."""
    from scan_ros.hardware.dynamixel.emulator import DynamixelEmulator

    return DynamixelEmulator(protocol=f'{cfg.protocol}.0', servo_ids=rig.servo_ids, plant=rig,
                             baud_rate=cfg.baud, return_delay_s=cfg.return_delay_us * 1e-6,
                             link_path=link)


def force_display(source: TensionSource, channel: str, cfg: VirtualBenchConfig,
                  link: str | None) -> Device:
    """The load-cell helper's display emulator for one cable."""
    from scan_ros.hardware.loadcell.emulator import LoadCellEmulator

    return LoadCellEmulator(source, channel, fmt=cfg.loadcell_format,
                            rate_hz=cfg.loadcell_rate_hz, unit=cfg.loadcell_unit,
                            link_path=link)


class SimulatedCameraStream:
    """The rig's simulated camera, each frame handed to ``sink`` from a capture thread."""

    def __init__(self, rig: SimulatedRig, cfg: VirtualBenchConfig, sink: FrameSink) -> None:
        from scan_ros.hardware.camera.sim import SimulatedCamera, sim_camera_model, sim_style
        from scan_ros.hardware.camera.source import FrameGrabber

        self.model = sim_camera_model(cfg.camera_width, cfg.camera_height, cfg)
        diameter = 2 * max(t.outer_radius_m for t in rig.model.params.tubes)
        style = sim_style(cfg, cfg.camera_marker_color, diameter, cfg.camera_marker_diameter_m)
        self.camera = SimulatedCamera(rig.shape, self.model, style, cfg.camera_fps, cfg.sim_seed)
        self._sink = sink
        self.grabber = FrameGrabber(self.camera, on_frame=self._hand_on)
        self.sent = 0

    def _hand_on(self) -> None:
        frame = self.grabber.take()
        if frame is not None:
            self._sink(frame)
            self.sent += 1

    def start(self) -> None:
        self.grabber.start()

    def stop(self) -> None:
        self.grabber.stop()


class VirtualBench:
    """The rig's emulated devices; :meth:`start` returns {port name: path}.

    With a ``camera_sink`` the simulated camera streams frames to it while the bench runs.
    """

    def __init__(self, rig: SimulatedRig, config: VirtualBenchConfig | None = None,
                 servo_factory: ServoFactory = dynamixel_bus,
                 loadcell_factory: LoadCellFactory = force_display,
                 camera_sink: FrameSink | None = None) -> None:
        self.rig = rig
        self.config = config or VirtualBenchConfig()
        self._servo_factory = servo_factory
        self._loadcell_factory = loadcell_factory
        self._camera_sink = camera_sink
        self.camera: SimulatedCameraStream | None = None
        self.devices: dict[str, Device] = {}

    def _link(self, name: str) -> str | None:
        if not self.config.link_dir:
            return None
        folder = Path(self.config.link_dir)
        folder.mkdir(parents=True, exist_ok=True)
        return str(folder / name)

    def start(self) -> dict[str, str]:
        try:
            self.devices[SERVO_PORT] = self._servo_factory(self.rig, self.config,
                                                           self._link(SERVO_PORT))
            signal_source = LoadCellSignal(self.rig)
            for cable in self.rig.cables:
                self.devices[cable] = self._loadcell_factory(signal_source, cable,
                                                             self.config, self._link(cable))
            for device in self.devices.values():
                device.start()
            self._start_camera()
        except BaseException:
            self.stop()
            raise
        self._ensure_links()
        ports = self.ports
        if self.config.ports_file:
            _write_atomically(Path(self.config.ports_file), json.dumps(ports, indent=2) + '\n')
        return ports

    @property
    def calibration_file(self) -> str:
        """Where the simulated camera's calibration is written ('' = nowhere)."""
        if self.config.camera_calibration_file:
            return self.config.camera_calibration_file
        link = self._link(CALIBRATION_NAME)
        return link or ''

    def _start_camera(self) -> None:
        from scan_ros.hardware.camera.sim import sim_camera_model
        from scan_ros.tracking.calibration import PlaneCalibration

        cfg = self.config
        path = self.calibration_file
        if path:
            calibration = PlaneCalibration.from_camera_model(
                sim_camera_model(cfg.camera_width, cfg.camera_height, cfg))
            calibration.info['source'] = 'virtual bench (exact)'
            Path(path).parent.mkdir(parents=True, exist_ok=True)
            tmp = Path(path + '.tmp')
            calibration.save(tmp)
            os.replace(tmp, path)       # a camera_node polling for it never reads half a file
        if self._camera_sink is not None:
            self.camera = SimulatedCameraStream(self.rig, cfg, self._camera_sink)
            self.camera.start()

    def _ensure_links(self) -> None:
        """Emulators that keep no stable link of their own get a symlink to their pty."""
        for name, device in self.devices.items():
            link = self._link(name)
            if link is None or device.path == link:
                continue
            tmp = link + '.tmp'
            if os.path.lexists(tmp):
                os.unlink(tmp)
            os.symlink(device.path, tmp)
            os.replace(tmp, link)

    @property
    def ports(self) -> dict[str, str]:
        """Port name -> the path a driver should open (stable link when there is one)."""
        out = {}
        for name, device in self.devices.items():
            link = self._link(name)
            out[name] = link if link is not None else device.path
        return out

    def stop(self) -> None:
        if self.camera is not None:
            self.camera.stop()
            self.camera = None
        for name, device in list(self.devices.items()):
            try:
                device.stop()
            except Exception as exc:  # keep stopping the others
                print(f'virtual_bench: stopping {name}: {exc}', file=sys.stderr)
            link = self._link(name)
            if link is not None and os.path.islink(link):
                os.unlink(link)
        self.devices.clear()
        for path in (self.config.ports_file, self.calibration_file):
            if path and os.path.exists(path):
                os.unlink(path)

    def __enter__(self) -> VirtualBench:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(text, encoding='utf-8')
    os.replace(tmp, path)  # readers never see a half-written file


def _status_line(rig: SimulatedRig) -> str:
    tensions = rig.tensions_n()
    shape = rig.shape()
    parts = [f'{c}={t:.3f} N' for c, t in tensions.items()]
    parts.append(f'bend={shape.bending_angle_rad * 57.29578:.1f} deg')
    status = rig.solver_status
    if status.last_error:
        parts.append(f'model: {status.last_error}')
    return 'virtual_bench: ' + ', '.join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='virtual_bench',
        description='Run the simulated rig behind emulated Dynamixel and load-cell devices '
                    'on pseudo-terminals.')
    parser.add_argument('--config', default=None,
                        help='ROS parameter file with sim and virtual_bench sections '
                             '(default: the shipped config/sim_rig.yaml)')
    parser.add_argument('--link-dir', default=None, help='override virtual_bench.link_dir')
    parser.add_argument('--ports-file', default=None, help='override virtual_bench.ports_file')
    parser.add_argument('--protocol', type=int, choices=(1, 2), default=None,
                        help='override virtual_bench.protocol')
    parser.add_argument('--status-period', type=float, default=0.0,
                        help='print the tensions every this many seconds (0 = never)')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='exit after this many seconds (0 = run until SIGINT/SIGTERM)')
    args = parser.parse_args(argv)
    try:
        path = args.config or str(config_path('sim_rig.yaml'))
        if args.config or Path(path).exists():  # a named file must exist
            sim_cfg = load_sim_config(path)
            bench_cfg = load_section(VirtualBenchConfig, path, SECTION)
        else:
            sim_cfg, bench_cfg = load_sim_config(None), VirtualBenchConfig()
        if args.link_dir is not None:
            bench_cfg.link_dir = args.link_dir
        if args.ports_file is not None:
            bench_cfg.ports_file = args.ports_file
        if args.protocol is not None:
            bench_cfg.protocol = args.protocol
        rig = SimulatedRig(sim_cfg)
        bench = VirtualBench(rig, bench_cfg)
        ports = bench.start()
    except (ConfigError, OSError, RuntimeError, ValueError, ImportError) as exc:
        print(f'virtual_bench: {str(exc).splitlines()[0]}', file=sys.stderr)
        return 1
    stop = threading.Event()
    # SIGINT, SIGTERM, SIGHUP and every other signal that would end the process stop the
    # bench through bench.stop() (the pty links removed), not on the spot
    with StopSignals(on_stop=lambda _signum: stop.set()):
        return _serve(args, rig, bench, bench_cfg, ports, stop)


def _serve(args: argparse.Namespace, rig: SimulatedRig, bench: VirtualBench,
           bench_cfg: VirtualBenchConfig, ports: dict, stop: threading.Event) -> int:
    say(json.dumps({'ports': ports, 'protocol': bench_cfg.protocol,
                    'servo_ids': rig.servo_ids}), sys.stdout)
    deadline = time.monotonic() + args.duration if args.duration > 0 else None
    try:
        while not stop.is_set():
            wait = args.status_period if args.status_period > 0 else 0.5
            if deadline is not None:
                wait = min(wait, max(0.0, deadline - time.monotonic()))
            if stop.wait(wait):
                break
            if deadline is not None and time.monotonic() >= deadline:
                break
            if args.status_period > 0:
                say(_status_line(rig), sys.stdout)
    finally:
        bench.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())
