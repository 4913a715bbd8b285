"""scan_model: the static model from the command line (predict, sweep, compare, calibrate,
urdf).

Every error is one line on stderr and a non-zero exit status (2 for bad input, 3 for a
solve or fit that failed); no tracebacks.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence

import numpy as np

from scan_ros.cli.arguments import number
from scan_ros.config import ConfigError
from scan_ros.model import ScanModel, Shape, SolveError, load_parameters
from scan_ros.model.calibration import CalibrationError, calibrate, read_samples_csv
from scan_ros.model.urdf import joint_state_record, urdf_xml


class UsageError(ValueError):
    """Bad command-line input."""


def _non_negative(name: str):
    return number(name, 0.0, unit='N')


def _finite(name: str):
    return number(name)


def shape_record(shape: Shape) -> dict:
    """The JSON object of one prediction (SI keys, see the README)."""
    return {
        'bending_angle_rad': shape.bending_angle_rad,
        'bending_angle_deg': math.degrees(shape.bending_angle_rad),
        'tip_position_m': shape.tip_position_m.tolist(),
        'joint_angles_rad': shape.joint_angles_rad.tolist(),
        'segment_tensions_n': shape.segment_tensions_n.tolist(),
        'peak_strain': float(shape.max_peak_strain),
        'joint_peak_strain': shape.peak_strain.tolist(),
        'cable_lengths_m': shape.cable_lengths_m.tolist(),
        'joint_states': joint_state_record(shape),   # the URDF's joints (scan_model urdf)
    }


class ParserWithOneLineErrors(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # noqa: D102 - argparse hook
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = ParserWithOneLineErrors(prog='scan_model', description=__doc__.splitlines()[0])
    parser.add_argument('--params', help='model YAML (default: config/scan_manipulator.yaml)')
    sub = parser.add_subparsers(dest='command', required=True, parser_class=ParserWithOneLineErrors)

    def load_args(p: argparse.ArgumentParser) -> None:
        p.add_argument('--tension-b', type=_non_negative('--tension-b'), default=0.0,
                       help='tension of the antagonistic cable b [N]')
        p.add_argument('--tip-force-x', type=_finite('--tip-force-x'), default=0.0,
                       help='tip force along x (bending plane) [N]')
        p.add_argument('--tip-force-y', type=_finite('--tip-force-y'), default=0.0,
                       help='tip force along y (out of plane, carried rigidly) [N]')
        p.add_argument('--tip-force-z', type=_finite('--tip-force-z'), default=0.0,
                       help='tip force along z (axial) [N]')
        p.add_argument('--tip-moment', type=_finite('--tip-moment'), default=0.0,
                       help='tip moment about y [N m]')
        p.add_argument('--releasing', action='store_true',
                       help='the cables are being released (friction reversed)')
        p.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')

    pr = sub.add_parser('predict', help='shape under one load case')
    pr.add_argument('--tension', type=_non_negative('--tension'), default=0.0,
                    help='tension of cable a [N]')
    load_args(pr)
    pr.add_argument('--json', action='store_true', help='one JSON object on stdout')

    sw = sub.add_parser('sweep', help='a tension ramp of cable a')
    sw.add_argument('--start', type=_non_negative('--start'), default=0.0)
    sw.add_argument('--stop', type=_non_negative('--stop'), default=7.0)
    sw.add_argument('--step', type=_non_negative('--step'), default=0.5)
    load_args(sw)
    sw.add_argument('--csv', action='store_true', help='CSV instead of a table')

    co = sub.add_parser('compare', help='SCAN against the rectangular notch under a tip moment')
    co.add_argument('--moment', type=_finite('--moment'), default=9e-3, help='tip moment [N m]')
    co.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    co.add_argument('--json', action='store_true')

    ca = sub.add_parser('calibrate', help='fit E and friction to DATA.csv')
    ca.add_argument('data', help='CSV: tension_a_n, tip_x_m, tip_z_m [, tension_b_n, sliding]')
    ca.add_argument('--fit-radius', action='store_true', help='also fit the cable radius')
    ca.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    ca.add_argument('--json', action='store_true')

    ur = sub.add_parser('urdf', help='print the manipulator as a URDF')
    ur.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    return parser


def _solve(model: ScanModel, args, tension_a: float, initial: Shape | None = None) -> Shape:
    return model.solve(tension_a, args.tension_b,
                       tip_force_n=(args.tip_force_x, args.tip_force_y, args.tip_force_z),
                       tip_moment_nm=args.tip_moment,
                       sliding=-1.0 if args.releasing else 1.0, initial=initial)


def cmd_predict(model: ScanModel, args) -> None:
    shape = _solve(model, args, args.tension)
    record = shape_record(shape)
    if args.json:
        print(json.dumps(record))
        return
    tip = np.array(record['tip_position_m']) * 1e3
    print(f"bending angle  {record['bending_angle_deg']:.2f} deg "
          f"({record['bending_angle_rad']:.4f} rad)")
    print(f'tip position   x {tip[0]:.3f}  y {tip[1]:.3f}  z {tip[2]:.3f} mm')
    limit = model.params.strain_limit
    print(f"peak strain    {record['peak_strain'] * 100:.3f} % (limit {limit * 100:.1f} %)")
    print('joint angles   ' + ' '.join(f'{math.degrees(a):.2f}' for a in shape.joint_angles_rad)
          + ' deg')
    for name, row in zip(('a', 'b'), shape.segment_tensions_n, strict=False):
        print(f'tension {name}      ' + ' '.join(f'{t:.3f}' for t in row) + ' N')


def cmd_sweep(model: ScanModel, args) -> None:
    if args.step <= 0:
        raise UsageError('--step must be > 0')
    count = int(math.floor((args.stop - args.start) / args.step + 1e-9)) + 1
    if count < 1 or count > 100000:
        raise UsageError('--start/--stop/--step give no samples (or too many)')
    shape = None
    if args.csv:
        print('tension_a_n,bending_angle_rad,tip_x_m,tip_y_m,tip_z_m,peak_strain')
    else:
        print(f"{'T [N]':>7} {'angle [deg]':>12} {'tip x [mm]':>11} {'tip z [mm]':>11} "
              f"{'strain [%]':>11}")
    for i in range(count):
        tension = args.start + i * args.step
        shape = _solve(model, args, tension, shape)
        tip = shape.tip_position_m
        if args.csv:
            print(f'{tension:.6g},{shape.bending_angle_rad:.9g},{tip[0]:.9g},{tip[1]:.9g},'
                  f'{tip[2]:.9g},{shape.max_peak_strain:.6g}')
        else:
            print(f'{tension:7.2f} {math.degrees(shape.bending_angle_rad):12.2f} '
                  f'{tip[0] * 1e3:11.3f} {tip[2] * 1e3:11.3f} {shape.max_peak_strain * 100:11.3f}')


def compare_designs(params, moment_nm: float) -> dict:
    """SCAN against the rectangular notch (paper Sec. II-E): the same tip moment, and the
    rectangular design at the moment that bends it as far as SCAN (strain at equal angle)."""
    from scipy.optimize import brentq

    scan_model = ScanModel(params.replace(design='scan'))
    rect_model = ScanModel(params.replace(design='rectangular'))
    out = {'tip_moment_nm': moment_nm}
    for design, model in (('scan', scan_model), ('rectangular', rect_model)):
        shape = model.solve(tip_moment_nm=moment_nm)
        out[design] = {'bending_angle_rad': shape.bending_angle_rad,
                       'bending_angle_deg': math.degrees(shape.bending_angle_rad),
                       'peak_strain': shape.max_peak_strain}
    target = out['scan']['bending_angle_rad']
    out['angle_gain'] = target / out['rectangular']['bending_angle_rad'] - 1
    if moment_nm > 0:
        def gap(m: float) -> float:
            return rect_model.solve(tip_moment_nm=m).bending_angle_rad - target
        needed = brentq(gap, moment_nm, 4 * moment_nm, xtol=1e-9)
        same = rect_model.solve(tip_moment_nm=needed)
        out['rectangular_same_angle'] = {'tip_moment_nm': needed,
                                         'peak_strain': same.max_peak_strain}
        out['moment_saving'] = 1 - moment_nm / needed
        out['strain_saving'] = 1 - out['scan']['peak_strain'] / same.max_peak_strain
    return out


def cmd_compare(params, args) -> None:
    out = compare_designs(params, args.moment)
    if args.json:
        print(json.dumps(out))
        return
    print(f'tip moment {args.moment * 1e3:.2f} N mm')
    for design in ('scan', 'rectangular'):
        d = out[design]
        print(f"{design:12s} angle {d['bending_angle_deg']:8.2f} deg   "
              f"peak strain {d['peak_strain'] * 100:.3f} %")
    print(f"SCAN bends {out['angle_gain'] * 100:.1f} % further")
    if 'rectangular_same_angle' in out:
        same = out['rectangular_same_angle']
        print(f"to bend as far the rectangular notch needs {same['tip_moment_nm'] * 1e3:.2f} N mm "
              f"and reaches {same['peak_strain'] * 100:.3f} % strain: SCAN needs "
              f"{out['moment_saving'] * 100:.1f} % less moment and "
              f"{out['strain_saving'] * 100:.1f} % less strain")


def cmd_calibrate(params, args) -> None:
    samples = read_samples_csv(args.data)
    result = calibrate(samples, params, fit_radius=args.fit_radius)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
        return
    print(f"Young's modulus      {result.youngs_modulus_pa / 1e9:.2f} GPa")
    print(f'friction coefficient {result.friction_coefficient:.4f}')
    print(f'cable radius         {result.cable_radius_m * 1e3:.3f} mm'
          + ('' if args.fit_radius else ' (fixed)'))
    print(f'tip error            {result.mean_tip_error_m * 1e3:.3f} +/- '
          f'{result.std_tip_error_m * 1e3:.3f} mm over {len(samples)} samples '
          f'(before: {np.mean(result.initial_tip_errors_m) * 1e3:.3f} mm)')


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        params = load_parameters(args.params)
        if args.command == 'predict':
            cmd_predict(ScanModel(params), args)
        elif args.command == 'sweep':
            cmd_sweep(ScanModel(params), args)
        elif args.command == 'compare':
            cmd_compare(params, args)
        elif args.command == 'urdf':
            print(urdf_xml(params, args.params or 'config/scan_manipulator.yaml'), end='')
        else:
            cmd_calibrate(params, args)
    except (UsageError, ConfigError, CalibrationError) as exc:
        print(f'scan_model: error: {exc}', file=sys.stderr)
        return 2
    except SolveError as exc:
        print(f'scan_model: error: {exc}', file=sys.stderr)
        return 3
    except BrokenPipeError:
        return 0
    return 0


if __name__ == '__main__':
    sys.exit(main())
