"""Control under CPU load: the free-bending protocol on the simulated rig, both cores busy.

    python bench/bench_control_load.py                # a quiet run, then a loaded one
    python bench/bench_control_load.py --loaded-only

The demo's protocol (0 -> 4 N by 0.5 N and back, three times, 49 steps) through bringup on
the simulated rig, once on the machine as it is and once with ``cpu_count + 1`` other
processes spinning (``while True: pass``; started before the protocol, stopped after it in
every case, and each ends by itself if this process dies). Figures, ``<run>`` = quiet or
loaded:

* ``tension_overshoot_<run>_n``: the largest overshoot of a step's setpoint, over the 49
  steps and both cables, as the experiment runner measures it (target loaded: <= 0.1 N);
* ``tension_max_<run>_n``: the highest tension recorded on ``cable/tension``;
  ``tension_ceiling_reached_<run>``: 1 if that reached servo_node's ``tension_limit_n`` or
  servo_node backed off over it (target: 0);
* ``run_completed_<run>``: 1 if all 49 steps ran; ``run_<run>_s``: how long it took;
* ``servo_cycle_p50_<run>_ms``, ``..._p99_...``, ``..._max_...``: the servo loop's cycle
  period over the whole run, ``servo_late_cycles_<run>``: cycles that started more than
  twice the period late (servo_node's diagnostics, as recorded at the end of the run).
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

STEPS = 49
# spins, and looks up every ~0.1 s whether its parent (this bench) is still there
SPINNER = ('import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n'
           '    for _ in range(1000000):\n        pass\n')


def start_load(workers: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, '-c', SPINNER]) for _ in range(workers)]


def stop_load(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
    for proc in procs:
        proc.wait()


def _values(status: Any) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def recorded_figures(run_dir: Path, namespace: str = 'scan') -> dict[str, float]:
    """Highest recorded tension, and servo_node's last diagnostics of the run."""
    from scan_ros import names
    from scan_ros.recording.reader import iter_decoded

    tension_topic = f'/{namespace}/{names.TENSION}'
    peak, bus, servos = 0.0, None, {}
    for topic, _t, msg in iter_decoded(run_dir, [tension_topic, names.DIAGNOSTICS]):
        if topic == tension_topic:
            peak = max([peak, *(float(v) for v in msg.effort)])
            continue
        for status in msg.status:
            if not status.hardware_id.startswith('sim'):
                continue        # another servo_node on this ROS domain (/diagnostics is global)
            if status.name.startswith('servo_node: bus'):
                bus = _values(status)
            elif status.name.startswith('servo_node: servo'):
                servos[status.name] = _values(status)
    if bus is None:
        raise RuntimeError(f'{run_dir}: no servo_node diagnostics in the recording')
    trips = sum(int(v.get('tension_limit_trips', 0)) for v in servos.values())
    peak_seen = max([0.0, *(float(v.get('tension_peak_n', 0.0)) for v in servos.values())])
    def figure(key: str) -> float:      # nan where servo_node does not report it
        return float(bus.get(key, 'nan'))
    return {'tension_max_n': max(peak, peak_seen), 'tension_limit_trips': float(trips),
            'servo_cycle_p50_ms': figure('cycle_p50_total_ms'),
            'servo_cycle_p99_ms': figure('cycle_p99_total_ms'),
            'servo_cycle_max_ms': figure('cycle_max_total_ms'),
            'servo_late_cycles': figure('late_cycles')}


def one_run(label: str, workers: int) -> dict[str, float]:
    """The protocol once, with ``workers`` spinning processes beside it."""
    from scan_ros.cli.demo import run_demo
    from scan_ros.control.servo_loop import ServoLoopConfig

    limit = ServoLoopConfig().tension_limit_n
    with tempfile.TemporaryDirectory(prefix='scan_bench_load_') as out:
        load = start_load(workers)
        try:
            result = run_demo(out, report=False, say=lambda _text: None)
        finally:
            stop_load(load)
        with open(result.run_dir / 'steps.csv', newline='') as f:
            rows = list(csv.DictReader(f))
        overshoot = max([0.0, *(float(r[k]) for r in rows for k in r
                                if k.startswith('tension_') and k.endswith('_overshoot_n'))])
        rec = recorded_figures(result.run_dir)
    reached = rec['tension_max_n'] >= limit or rec['tension_limit_trips'] > 0
    return {f'tension_overshoot_{label}_n': overshoot,
            f'tension_max_{label}_n': rec['tension_max_n'],
            f'tension_ceiling_reached_{label}': float(reached),
            f'run_completed_{label}': float(result.state == 'finished' and
                                            result.steps == STEPS),
            f'run_{label}_s': result.run_s,
            f'servo_cycle_p50_{label}_ms': rec['servo_cycle_p50_ms'],
            f'servo_cycle_p99_{label}_ms': rec['servo_cycle_p99_ms'],
            f'servo_cycle_max_{label}_ms': rec['servo_cycle_max_ms'],
            f'servo_late_cycles_{label}': rec['servo_late_cycles']}


def run(quiet: bool = True) -> dict[str, float]:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    figures: dict[str, float] = {}
    if quiet:
        figures.update(one_run('quiet', 0))
    figures.update(one_run('loaded', (os.cpu_count() or 2) + 1))
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--loaded-only', action='store_true', help='skip the quiet run')
    args = parser.parse_args(argv)
    for key, value in run(quiet=not args.loaded_only).items():
        print(f'{key:32s} {value:10.4g}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
