"""The package's main job on the simulated rig: the paper's free-bending experiment,
then calibration and the report.

    python -m scan_ros.cli.demo            # scripts/dev.sh demo; prints where the report is
    python -m scan_ros.cli.demo --cycles 1 --output runs
    python -m scan_ros.cli.demo --protocol tip_targets [--json]   # commanding the shape

Everything runs in this process through bringup: one simulated rig (whose manipulator is
made to differ from the nominal model, as a real one does: by default E 10 % below the
model file's, friction 0.10 against 0.08; --true-modulus-gpa, --true-friction) behind the
simulated servos, load cells and camera; the servo node's tension controller follows the
protocol's setpoints, the camera tracks the tip, the model node predicts it and the
experiment node records every topic and one row per step. The recorded run is then
calibrated (E and friction) and reported. Ctrl-C aborts cleanly: the rig is left safe and
the partial recording stays readable.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TRUE_MODULUS_FRACTION = 0.9   # the simulated manipulator's E against the model file's

# The demo's simulated camera: a smaller image at a lower rate than the camera node's sim
# defaults, so the whole protocol fits the 2-minute budget on a 2-core machine (the tip is
# still tracked to a few hundredths of a millimetre); the model only needs the settled state.
DEMO_NODES = {'camera_node': {'width': 640, 'height': 360, 'fps': 20.0},
              'model_node': {'max_rate_hz': 30.0}}


@dataclass
class DemoResult:
    run_dir: Path
    report_dir: Path | None
    state: str
    steps: int
    run_s: float              # protocol start to the recording closed
    report_s: float
    total_s: float
    summary: dict[str, Any] = field(default_factory=dict)


FREE_BENDING, TIP_TARGETS = 'free_bending', 'tip_targets'
# tip_targets: the shape controller needs the tracked tip fast and fresh, nothing needs the
# model's prediction fast: less of the interpreter for model_node (one process runs all)
TIP_TARGETS_NODES = {'model_node': {'max_rate_hz': 5.0}}
# tip_targets: the goals on the +x side only (0 -> 150 -> 0 deg, both ways, open and closed
# loop): the simulated manipulator is mirror-symmetric, so the -x side would repeat the same
# figures and double the run (the sinusoid still crosses to -90 deg); a bench run (the
# protocol's default) takes both sides
TIP_TARGETS_PROTOCOL = {'target_sides': 'positive'}
# tip_targets: the simulated manipulator differs from the nominal model by these factors
TIP_TARGETS_TRUTH = {'youngs_modulus': 0.9, 'friction': 1.5}


def tip_targets_truth() -> tuple[float, float]:
    """(E, friction) of the simulated manipulator for tip_targets: E -10 %, friction x1.5
    of the nominal parameter file's."""
    from scan_ros.model import load_parameters
    nominal = load_parameters()
    return (nominal.youngs_modulus_pa * TIP_TARGETS_TRUTH['youngs_modulus'],
            nominal.friction_coefficient * TIP_TARGETS_TRUTH['friction'])


def run_demo(output: str | Path, *, cycles: int = 3, max_tension_n: float = 4.0,
             step_n: float = 0.5, true_modulus_pa: float | None = None,
             true_friction: float | None = None, protocol: str = FREE_BENDING,
             protocol_params: dict[str, Any] | None = None,
             run_name: str = '', settle: dict[str, Any] | None = None, report: bool = True,
             namespace: str = 'scan', say: Callable[[str], None] = print,
             sim_overrides: dict[str, Any] | None = None,
             node_overrides: dict[str, dict[str, Any]] | None = None,
             log_level: str = 'warn') -> DemoResult:
    """A protocol on the simulated rig (free bending by default), then the report.

    The simulated manipulator's E and friction default to ``TRUE_MODULUS_FRACTION`` of the
    model file's E and 0.10 for free bending, to the file's x0.9 and x1.5 for tip_targets.
    """
    from scan_ros.experiments.report import make_report
    from scan_ros.nodes.bringup import Bringup

    t0 = time.monotonic()
    if protocol == TIP_TARGETS:
        default_e, default_mu = tip_targets_truth()
    else:
        from scan_ros.model import load_parameters
        default_e = TRUE_MODULUS_FRACTION * load_parameters().youngs_modulus_pa
        default_mu = 0.10
    true_modulus_pa = default_e if true_modulus_pa is None else true_modulus_pa
    true_friction = default_mu if true_friction is None else true_friction
    exp_params: dict[str, Any] = {
        'rig': 'sim', 'protocol': protocol, 'output_dir': str(Path(output).resolve()),
        'run_name': run_name, 'autostart': False}
    if protocol == FREE_BENDING:
        exp_params.update({'cycles': int(cycles), 'tension_max_n': float(max_tension_n),
                           'tension_step_n': float(step_n)})
    if protocol == TIP_TARGETS:
        exp_params.update(TIP_TARGETS_PROTOCOL)
    exp_params.update(protocol_params or {})
    exp_params.update(settle or {})
    sim = {'youngs_modulus_pa': float(true_modulus_pa),
           'friction_coefficient': float(true_friction)}
    sim.update(sim_overrides or {})
    overrides: dict[str, dict[str, Any]] = {k: dict(v) for k, v in DEMO_NODES.items()}
    if protocol == TIP_TARGETS:
        overrides.update({k: {**overrides.get(k, {}), **v} for k, v in TIP_TARGETS_NODES.items()})
    for name, values in (node_overrides or {}).items():
        overrides.setdefault(name, {}).update(values)
    overrides['experiment_node'] = exp_params
    # the nodes' own INFO lines would drown the demo's progress: warnings and errors only
    bringup = Bringup(namespace=namespace, ros_args=['--log-level', log_level],
                      overrides=overrides, sim_overrides=sim)
    state, run_dir, started = 'failed', None, time.monotonic()
    try:
        bringup.start()
        exp = bringup.experiment
        ok, message = exp.start()
        if not ok:
            raise RuntimeError(f'the experiment did not start: {message}')
        run_dir = Path(message)
        started = time.monotonic()
        what = 'free bending' if protocol == FREE_BENDING else protocol.replace('_', ' ')
        say(f'demo: {what} on the simulated rig (true E {true_modulus_pa / 1e9:.1f} GPa, '
            f'friction {true_friction:.3f}); recording into {run_dir}')
        last = None
        while not exp.wait_done(0.25):
            p = exp.progress_state
            if p.state in ('running', 'waiting_operator') and p.step != last:
                last = p.step
                left = f'{p.eta_s:5.0f} s left' if math.isfinite(p.eta_s) else ''
                say(f'  step {p.step:2d} of {p.steps}  {p.label:18s} {left}')
        state = exp.progress_state.state
        if exp.last_error:
            raise RuntimeError(exp.last_error)
    finally:
        bringup.shutdown()
    run_s = time.monotonic() - started
    from scan_ros.recording import read_run_info
    info = read_run_info(run_dir) if run_dir else {}
    state = info.get('state', state)
    report_dir, summary, r0 = None, {}, time.monotonic()
    if report and state == 'finished':
        say('demo: calibrating E and friction on the recorded steps and writing the report'
            if protocol == FREE_BENDING else 'demo: writing the report')
        report_dir = make_report([run_dir])
        summary = json.loads((report_dir / 'summary.json').read_text())
    return DemoResult(run_dir, report_dir, state, int(info.get('steps_recorded', 0)), run_s,
                      time.monotonic() - r0, time.monotonic() - t0, summary)


def _print_summary(result: DemoResult) -> None:
    s = result.summary
    cal, tip, truth = s.get('calibration', {}), s.get('tip_error', {}), s.get('simulated_truth',
                                                                               {})
    if cal:
        print(f"  Young's modulus  fitted {cal['youngs_modulus_pa'] / 1e9:6.2f} GPa   "
              f"true {truth.get('youngs_modulus_pa', math.nan) / 1e9:6.2f} GPa   "
              f"nominal {s['starting_parameters']['youngs_modulus_pa'] / 1e9:.1f} GPa")
        print(f"  friction         fitted {cal['friction_coefficient']:6.4f}       "
              f"true {truth.get('friction_coefficient', math.nan):6.4f}       "
              f"nominal {s['starting_parameters']['friction_coefficient']:.3f}")
    if tip:
        print(f"  tip error        {tip['mean_mm']:.3f} ± {tip['std_mm']:.3f} mm "
              f"({tip['mean_percent_of_length']:.2f} % ± {tip['std_percent_of_length']:.2f} % "
              f"of {tip['length_mm']:.0f} mm); paper 0.41 ± 0.24 mm")
        left_out = sum((cal.get('excluded_steps') or {}).values())
        if left_out:
            print(f"                   {tip['fitted_steps_mean_mm']:.3f} ± "
                  f"{tip['fitted_steps_std_mm']:.3f} mm on the {tip['fitted_steps']} fitted steps "
                  f"({left_out} left out: tension overshoot or stuck knots, see the report)")


def _strict(value: Any) -> Any:
    """JSON values with every non-finite number as null (strict parsers refuse NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _strict(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_strict(v) for v in value]
    return value


def _print_tip_targets(s: dict[str, Any]) -> None:
    closed, open_ = s.get('closed_loop_tip_error_mm') or {}, s.get('open_loop_tip_error_mm') or {}
    settle = s.get('settle_s') or {}

    def mm(d: dict, key: str) -> str:
        v = d.get(key)
        return 'n/a' if v is None else f'{v:.3f}'

    print(f"  tip error (true tip vs goal)  closed loop mean {mm(closed, 'mean')} max "
          f"{mm(closed, 'max')} mm; open loop mean {mm(open_, 'mean')} max {mm(open_, 'max')} mm")
    print(f"  settle time                   median {mm(settle, 'median')} s, max "
          f"{mm(settle, 'max')} s")
    rms = s.get('tracking_rms_mm')
    if rms is not None:
        print(f"  sinusoid                      RMS tip error {rms:.3f} mm")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='scan_demo', description=__doc__.splitlines()[0])
    parser.add_argument('--protocol', default=FREE_BENDING, choices=(FREE_BENDING, TIP_TARGETS),
                        help='free_bending (the paper\'s, default) or tip_targets (commanding '
                        'the bending angle)')
    parser.add_argument('--json', action='store_true',
                        help="print the report's summary.json as the last line of stdout")
    parser.add_argument('--output', default='scan_runs', help='folder for the run (default: '
                        './scan_runs)')
    parser.add_argument('--cycles', type=int, default=3, help='loading cycles (paper: 3)')
    parser.add_argument('--max-tension', type=float, default=4.0, help='top tension [N]')
    parser.add_argument('--step', type=float, default=0.5, help='tension step [N]')
    parser.add_argument('--true-modulus-gpa', type=float, default=None,
                        help="the simulated manipulator's Young's modulus [GPa] (default: "
                             f"{100 * TRUE_MODULUS_FRACTION:.0f} %% of the model file's; "
                             f"tip_targets: {100 * TIP_TARGETS_TRUTH['youngs_modulus']:.0f} %%)")
    parser.add_argument('--true-friction', type=float, default=None,
                        help="the simulated manipulator's knot friction (default: 0.10; "
                        'tip_targets: the model file\'s x1.5)')
    parser.add_argument('--no-report', action='store_true', help='skip calibration and report')
    parser.add_argument('--log-level', default='warn', choices=('debug', 'info', 'warn', 'error'),
                        help="the nodes' log level (default: warn)")
    args = parser.parse_args(argv)
    problems = []
    if not 1 <= args.cycles <= 100:
        problems.append('--cycles must be 1 - 100')
    if not (0 < args.step <= args.max_tension <= 10):
        problems.append('need 0 < --step <= --max-tension <= 10 N')
    if args.true_modulus_gpa is not None and not 10 <= args.true_modulus_gpa <= 300:
        problems.append('--true-modulus-gpa must be 10 - 300')
    if args.true_friction is not None and not 0 <= args.true_friction < 1:
        problems.append('--true-friction must be 0 - 1')
    if problems:
        print(f'scan_demo: error: {"; ".join(problems)}', file=sys.stderr)
        return 2
    from scan_ros.config import ConfigError
    from scan_ros.experiments.report import ReportError
    from scan_ros.stop_signals import StopSignals
    try:
        with StopSignals():     # SIGTERM, SIGHUP...: the same clean abort as Ctrl-C
            result = run_demo(args.output, cycles=args.cycles, max_tension_n=args.max_tension,
                              step_n=args.step, protocol=args.protocol,
                              true_modulus_pa=(None if args.true_modulus_gpa is None
                                               else args.true_modulus_gpa * 1e9),
                              true_friction=args.true_friction, report=not args.no_report,
                              log_level=args.log_level)
    except KeyboardInterrupt:
        print('scan_demo: interrupted; the rig was left safe and the partial recording is '
              f'readable under {Path(args.output).resolve()}', file=sys.stderr)
        return 130
    except (ConfigError, ReportError, RuntimeError, OSError) as exc:
        print(f'scan_demo: {exc}', file=sys.stderr)
        return 1
    print(f'demo: {result.state}: {result.steps} steps in {result.run_s:.1f} s, report '
          f'{result.report_s:.1f} s, total {result.total_s:.1f} s')
    if args.protocol == TIP_TARGETS:
        _print_tip_targets(result.summary)
    else:
        _print_summary(result)
    print(f'run:    {result.run_dir}')
    if result.report_dir:
        print(f'report: {result.report_dir}')
        print(f'        {result.report_dir / "summary.md"}')
    if args.json:
        summary = dict(result.summary)
        summary['demo'] = {'state': result.state, 'run_s': result.run_s,
                           'report_s': result.report_s, 'total_s': result.total_s}
        print(json.dumps(_strict(summary), sort_keys=True, allow_nan=False))
    return 0 if result.state == 'finished' else 1


if __name__ == '__main__':
    sys.exit(main())
