"""The virtual bench's wiring: devices on ptys, port file, stable links, the executable."""

from __future__ import annotations

import json
import os
import select
import threading

import pytest
import serial
from sim_fakes import FakeModel

from scan_ros.hardware.pty_pair import PtyPair
from scan_ros.hardware.sim.config import SimRigConfig
from scan_ros.hardware.sim.virtual_bench import LoadCellSignal, VirtualBench, VirtualBenchConfig
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig


class LineDevice:
    """A minimal pty device: answers each received byte with one value line."""

    def __init__(self, read_value) -> None:
        self.read_value = read_value
        self.pty: PtyPair | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def path(self) -> str:
        return self.pty.path

    def start(self):
        self.pty = PtyPair()
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([self.pty.master_fd], [], [], 0.05)
            if ready and os.read(self.pty.master_fd, 64):
                os.write(self.pty.master_fd, f'{self.read_value():.6f}\n'.encode())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.pty.close()


def fake_servo_bus(rig, cfg, link):
    return LineDevice(lambda: rig.servo_state(rig.servo_ids[0]).position_rad)


def fake_display(source, channel, cfg, link):
    return LineDevice(lambda: source.tension_n(channel, rig_time(source)))


def rig_time(source: LoadCellSignal) -> float:
    return source.rig.now()


def ask(path: str) -> float:
    with serial.Serial(path, 115200, timeout=1.0) as port:
        port.write(b'?')
        return float(port.readline())


def test_bench_exposes_the_rig_on_ptys_with_links_and_port_file(tmp_path):
    clock = ManualClock()
    rig = SimulatedRig(SimRigConfig(tension_noise_n=0.0, tension_offset_n=[0.25, 0.0]),
                       model=FakeModel(), clock=clock)
    cfg = VirtualBenchConfig(link_dir=str(tmp_path / 'links'),
                             ports_file=str(tmp_path / 'ports.json'))
    bench = VirtualBench(rig, cfg, servo_factory=fake_servo_bus, loadcell_factory=fake_display)
    ports = bench.start()
    try:
        assert set(ports) == {'servo_bus', 'cable_a', 'cable_b'}
        assert json.loads((tmp_path / 'ports.json').read_text()) == ports
        for name, path in ports.items():
            assert path == str(tmp_path / 'links' / name)
            assert os.path.realpath(path).startswith('/dev/pts/')
        # the display reads the load cell's signal: truth + offset (noise off here)
        assert ask(ports['cable_a']) == pytest.approx(0.25)
        rig.set_torque(1, True)
        rig.set_goal_rad(1, 0.2)
        clock.advance(1.0)
        assert ask(ports['servo_bus']) == pytest.approx(0.2, abs=1e-5)
        assert ask(ports['cable_a']) == pytest.approx(rig.tension_n('cable_a') + 0.25)
    finally:
        bench.stop()
    assert not (tmp_path / 'ports.json').exists()
    assert not os.path.lexists(tmp_path / 'links' / 'cable_a')


def test_a_failing_device_stops_the_ones_already_made():
    rig = SimulatedRig(SimRigConfig(), model=FakeModel(), clock=ManualClock())
    made = []

    def display(source, channel, cfg, link):
        if channel == 'cable_b':
            raise OSError('no more ptys')
        made.append(LineDevice(lambda: 0.0))
        return made[-1]

    bench = VirtualBench(rig, VirtualBenchConfig(), servo_factory=fake_servo_bus,
                         loadcell_factory=display)
    with pytest.raises(OSError, match='no more ptys'):
        bench.start()
    assert bench.devices == {}


def test_real_serial_backend_reads_the_rig_through_the_emulated_displays(tmp_path):
    """The load-cell emulators on the bench, read by SerialTensionSensor (pyserial)."""
    from scan_ros.hardware.loadcell.config import SerialTensionConfig
    from scan_ros.hardware.loadcell.serial_sensor import SerialTensionSensor

    rig = SimulatedRig(SimRigConfig(cable_slack_m=[0.0, 0.02], tension_noise_n=0.002),
                       model=FakeModel())
    cfg = VirtualBenchConfig(link_dir=str(tmp_path), loadcell_rate_hz=100.0)
    bench = VirtualBench(rig, cfg, servo_factory=fake_servo_bus)
    ports = bench.start()
    sensor = SerialTensionSensor(SerialTensionConfig(ports=[ports['cable_a'], ports['cable_b']],
                                                     unit='kg'))
    try:
        sensor.open()

        def latest(channel: str, seconds: float = 0.5) -> float:
            values = []
            deadline = rig.now() + seconds
            while rig.now() < deadline:
                values += [r.tension_n for r in sensor.poll(0.05) if r.channel == channel]
            assert values, f'no reading from {channel}'
            return values[-1]

        assert latest('cable_a') == pytest.approx(0.0, abs=0.05)
        rig.set_torque(1, True)
        rig.set_goal_rad(1, 0.25)
        pulled = latest('cable_a', 1.0)
        assert pulled > 1.0
        # the display shows kg with 3 decimals: 0.01 N resolution, plus the cell's noise
        assert pulled == pytest.approx(rig.tension_n('cable_a'), abs=0.03)
        assert latest('cable_b') == pytest.approx(0.0, abs=0.05)
    finally:
        sensor.close()
        bench.stop()


@pytest.mark.parametrize('text, expected', [
    (None, 'no such file'),
    ('sim:\n  ros__parameters:\n    spool_radius_m: -1.0\n', 'spool_radius_m'),
    ('virtual_bench:\n  ros__parameters:\n    protocol: 3\n', 'protocol'),
])
def test_cli_bad_config_is_one_line(tmp_path, text, expected):
    import subprocess
    import sys

    path = tmp_path / 'bench.yaml'
    if text is not None:
        path.write_text(text)
    proc = subprocess.run([sys.executable, '-m', 'scan_ros.hardware.sim.virtual_bench',
                           '--config', str(path)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('virtual_bench: ') and expected in lines[0]
