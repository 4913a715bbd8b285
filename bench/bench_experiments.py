"""Benchmark of the experiments: the whole free-bending protocol on the simulated rig.

    python bench/bench_experiments.py

``free_bending_sim_run_s``: the paper's protocol (0 -> 4 N by 0.5 N and back, three times,
49 steps) through bringup on the simulated rig, from start to the recording closed;
``free_bending_report_s``: calibration (E, friction) and report of that run;
``demo_total_s``: the whole demo (building the nodes, run, report). Target: under 120 s.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def run() -> dict[str, float]:
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    from scan_ros.cli.demo import run_demo
    with tempfile.TemporaryDirectory(prefix='scan_bench_') as out:
        result = run_demo(out, say=lambda _text: None)
        if result.state != 'finished':
            raise RuntimeError(f'free-bending run ended {result.state}')
        tip = result.summary.get('tip_error', {})
        return {'free_bending_sim_run_s': result.run_s,
                'free_bending_report_s': result.report_s,
                'demo_total_s': result.total_s,
                'free_bending_steps': float(result.steps),
                'free_bending_tip_error_mean_mm': float(tip.get('mean_mm', float('nan')))}


if __name__ == '__main__':
    for key, value in run().items():
        print(f'{key:32s} {value:10.4g}')
