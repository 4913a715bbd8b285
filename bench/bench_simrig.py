"""Simulated-rig figures: how fast the tension controller settles after a 0.5 N step.

``tension_step_settle_s``: median, over the paper's protocol (0 -> 4 N in 0.5 N steps and
back), of the time from a setpoint step until the true cable tension stays within 0.05 N,
with the controller at the servo loop rate (200 Hz) and the load-cell display at the
simulated rig's rate (config/sim_rig.yaml). Simulated time on a manual clock, so the figure
does not depend on the machine. Also reported: the worst settle time and overshoot, and the
wall time of one model solve inside the world (the cost of simulating).

    python bench/bench_simrig.py
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from scan_ros.control.tension_controller import TensionController  # noqa: E402
from scan_ros.hardware.sim.config import load_sim_config  # noqa: E402
from scan_ros.hardware.sim.tension_loop import run_tension_steps, staircase  # noqa: E402
from scan_ros.hardware.sim.world import ManualClock, SimulatedRig  # noqa: E402

LOOP_HZ = 200.0


def run() -> dict[str, float]:
    cfg = load_sim_config()
    cfg.cable_slack_m = [cfg.cable_slack_m[0], 0.02]  # cable b out of the way, as in the paper
    clock = ManualClock()
    rig = SimulatedRig(cfg, clock=clock)
    started = time.perf_counter()
    trace = run_tension_steps(rig, clock, TensionController(), staircase(4.0, 0.5),
                              hold_s=1.5, loop_hz=LOOP_HZ)
    wall = time.perf_counter() - started
    settle = np.array([s.settle_s for s in trace.steps])
    overshoot = np.array([s.overshoot_n for s in trace.steps])
    solves = rig.solver_status.model_solves
    return {
        'tension_step_settle_s': float(np.median(settle)),
        'tension_step_settle_max_s': float(np.max(settle)),
        'tension_step_overshoot_max_n': float(np.max(overshoot)),
        'sim_rig_realtime_factor': float((trace.t_s[-1] - trace.t_s[0]) / wall),
        'sim_rig_model_solves_per_cycle': float(solves / len(trace.t_s)),
    }


if __name__ == '__main__':
    print(json.dumps(run(), indent=2))
