"""scan_model: the static model from the command line (predict, sweep, compare, inverse,
calibrate, urdf).

Every error is one line on stderr and a non-zero exit status: 2 for bad input (including a
goal the manipulator cannot reach), 3 for a solve or fit that failed, 4 for a prediction
beyond the strain limit (printed, flagged ``over_strain_limit``; ``--allow-overstrain``
accepts it with exit 0); no tracebacks and no numpy warnings.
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
from scan_ros.model.calibration import (
    FIT_PARAMETERS,
    CalibrationError,
    calibrate,
    read_samples_csv,
)
from scan_ros.model.inverse import InverseModel, UnreachableGoalError
from scan_ros.model.urdf import joint_state_record, urdf_xml

EXIT_BAD_INPUT = 2
EXIT_SOLVE_FAILED = 3
EXIT_OVERSTRAIN = 4


class UsageError(ValueError):
    """Bad command-line input."""


class OverstrainError(ValueError):
    """A printed result is beyond the strain limit (exit 4 unless --allow-overstrain)."""


def strain_flag(strain: float, limit: float) -> dict:
    """The output fields that flag a peak strain beyond the limit."""
    return {'strain_limit': limit, 'over_strain_limit': bool(strain > limit)}


def check_overstrain(strain: float, limit: float, args, what: str = 'predicted') -> None:
    """Raise OverstrainError for a result past the limit, unless --allow-overstrain."""
    if strain > limit and not args.allow_overstrain:
        raise OverstrainError(f'{what} peak strain {strain:.2%} is over the {limit:.1%} strain '
                              'limit: the nitinol would be overstrained and the model is not '
                              'valid there (--allow-overstrain to accept)')


def _non_negative(name: str):
    return number(name, 0.0, unit='N')


def _finite(name: str):
    return number(name)


def shape_record(shape: Shape, strain_limit: float) -> dict:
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
        **strain_flag(shape.max_peak_strain, strain_limit),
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

    def overstrain_arg(p: argparse.ArgumentParser) -> None:
        p.add_argument('--allow-overstrain', action='store_true',
                       help='exit 0 even when a result is beyond the strain limit (still '
                            'flagged)')

    pr = sub.add_parser('predict', help='shape under one load case')
    pr.add_argument('--tension', type=_non_negative('--tension'), default=0.0,
                    help='tension of cable a [N]')
    load_args(pr)
    overstrain_arg(pr)
    pr.add_argument('--json', action='store_true', help='one JSON object on stdout')

    sw = sub.add_parser('sweep', help='a tension ramp of cable a')
    sw.add_argument('--start', type=_non_negative('--start'), default=0.0)
    sw.add_argument('--stop', type=_non_negative('--stop'), default=7.0)
    sw.add_argument('--step', type=_non_negative('--step'), default=0.5)
    load_args(sw)
    overstrain_arg(sw)
    sw.add_argument('--csv', action='store_true', help='CSV instead of a table')

    co = sub.add_parser('compare', help='SCAN against the rectangular notch under a tip moment')
    co.add_argument('--moment', type=number('--moment', 0.0, exclusive=True, unit='N m'),
                    default=9e-3, help='tip moment [N m], > 0 (the designs are symmetric)')
    co.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    overstrain_arg(co)
    co.add_argument('--json', action='store_true')

    iv = sub.add_parser('inverse', help='cable tensions for a bending angle or a tip position')
    goal = iv.add_mutually_exclusive_group(required=True)
    goal.add_argument('--angle-deg', type=_finite('--angle-deg'),
                      help='bending angle goal [deg] (positive: toward +x, cable a)')
    goal.add_argument('--tip-m', type=_point, metavar='X,Z',
                      help='tip goal in the bending plane [m]: the nearest reachable tip '
                           '(a negative X needs --tip-m=X,Z)')
    iv.add_argument('--pretension', type=_non_negative('--pretension'), default=0.0,
                    help='tension of the antagonistic cable [N]')
    iv.add_argument('--tension-limit', type=number('--tension-limit', 0.0, exclusive=True,
                                                   unit='N'),
                    default=10.0, help='the agonist stays below this tension [N]')
    for axis in 'xz':
        iv.add_argument(f'--tip-force-{axis}', type=_finite(f'--tip-force-{axis}'), default=0.0,
                        help=f'tip force along {axis} [N]')
    iv.add_argument('--releasing', action='store_true',
                    help='the cables are being released (friction reversed)')
    iv.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    iv.add_argument('--json', action='store_true', help='one JSON object on stdout')

    ca = sub.add_parser('calibrate', help='fit E, friction (and cable radius) to DATA.csv')
    ca.add_argument('data', help='CSV: tension_a_n and what was measured: tip_x_m and '
                                 'tip_z_m, bending_angle_rad or tip_displacement_m '
                                 '[, tension_b_n, tip_force_x_n, sliding]')
    aliases = {alias: name for name, (_, _, alias) in FIT_PARAMETERS.items()}
    ca.add_argument('--fit', type=_fit_list(aliases), default=('youngs_modulus', 'friction'),
                    metavar='LIST', help=f'parameters to fit, comma-separated from '
                    f'{",".join(aliases)} (default: modulus,friction)')
    ca.add_argument('--fit-radius', action='store_true', help='also fit the cable radius')
    ca.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    ca.add_argument('--json', action='store_true')

    ur = sub.add_parser('urdf', help='print the manipulator as a URDF')
    ur.add_argument('--params', default=argparse.SUPPRESS, help='model YAML')
    return parser


def _point(text: str) -> tuple[float, float]:
    parts = text.split(',')
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f'--tip-m must be two finite numbers X,Z in m, '
                                         f'got {text!r}')
    return values


def _fit_list(aliases: dict[str, str]):
    def parse(text: str) -> tuple[str, ...]:
        names = [w.strip() for w in text.split(',') if w.strip()]
        unknown = [n for n in names if n not in aliases]
        if unknown or not names:
            raise argparse.ArgumentTypeError(f'--fit takes {",".join(aliases)}, got {text!r}')
        return tuple(aliases[n] for n in names)
    return parse


def _solve(model: ScanModel, args, tension_a: float, initial: Shape | None = None) -> Shape:
    return model.solve(tension_a, args.tension_b,
                       tip_force_n=(args.tip_force_x, args.tip_force_y, args.tip_force_z),
                       tip_moment_nm=args.tip_moment,
                       sliding=-1.0 if args.releasing else 1.0, initial=initial)


def cmd_predict(model: ScanModel, args) -> None:
    shape = _solve(model, args, args.tension)
    limit = model.params.strain_limit
    record = shape_record(shape, limit)
    if args.json:
        print(json.dumps(record))
    else:
        tip = np.array(record['tip_position_m']) * 1e3
        print(f"bending angle  {record['bending_angle_deg']:.2f} deg "
              f"({record['bending_angle_rad']:.4f} rad)")
        print(f'tip position   x {tip[0]:.3f}  y {tip[1]:.3f}  z {tip[2]:.3f} mm')
        over = '  OVER THE STRAIN LIMIT' if record['over_strain_limit'] else ''
        print(f"peak strain    {record['peak_strain'] * 100:.3f} % (limit {limit * 100:.1f} %)"
              + over)
        print('joint angles   ' + ' '.join(f'{math.degrees(a):.2f}'
                                           for a in shape.joint_angles_rad) + ' deg')
        for name, row in zip(('a', 'b'), shape.segment_tensions_n, strict=False):
            print(f'tension {name}      ' + ' '.join(f'{t:.3f}' for t in row) + ' N')
    check_overstrain(shape.max_peak_strain, limit, args)


def cmd_sweep(model: ScanModel, args) -> None:
    if args.step <= 0:
        raise UsageError('--step must be > 0')
    count = int(math.floor((args.stop - args.start) / args.step + 1e-9)) + 1
    if count < 1 or count > 100000:
        raise UsageError('--start/--stop/--step give no samples (or too many)')
    shape = None
    limit = model.params.strain_limit
    worst = 0.0
    if args.csv:
        print('tension_a_n,bending_angle_rad,tip_x_m,tip_y_m,tip_z_m,peak_strain,'
              'over_strain_limit')
    else:
        print(f"{'T [N]':>7} {'angle [deg]':>12} {'tip x [mm]':>11} {'tip z [mm]':>11} "
              f"{'strain [%]':>11}")
    for i in range(count):
        tension = args.start + i * args.step
        shape = _solve(model, args, tension, shape)
        tip = shape.tip_position_m
        strain = shape.max_peak_strain
        worst = max(worst, strain)
        if args.csv:
            print(f'{tension:.6g},{shape.bending_angle_rad:.9g},{tip[0]:.9g},{tip[1]:.9g},'
                  f'{tip[2]:.9g},{strain:.6g},{int(strain > limit)}')
        else:
            print(f'{tension:7.2f} {math.degrees(shape.bending_angle_rad):12.2f} '
                  f'{tip[0] * 1e3:11.3f} {tip[2] * 1e3:11.3f} {strain * 100:11.3f}'
                  + ('  over the strain limit' if strain > limit else ''))
    check_overstrain(worst, limit, args, 'the sweep\'s')


def compare_designs(params, moment_nm: float) -> dict:
    """SCAN against the rectangular notch (paper Sec. II-E): the same tip moment, and the
    rectangular design at the moment that bends it as far as SCAN (strain at equal angle)."""
    from scipy.optimize import brentq

    scan_model = ScanModel(params.replace(design='scan'))
    rect_model = ScanModel(params.replace(design='rectangular'))
    if not moment_nm > 0:
        raise UsageError(f'the tip moment must be > 0 N m, got {moment_nm:g}')
    limit = params.strain_limit
    out = {'tip_moment_nm': moment_nm}
    for design, model in (('scan', scan_model), ('rectangular', rect_model)):
        shape = model.solve(tip_moment_nm=moment_nm)
        out[design] = {'bending_angle_rad': shape.bending_angle_rad,
                       'bending_angle_deg': math.degrees(shape.bending_angle_rad),
                       'peak_strain': shape.max_peak_strain,
                       **strain_flag(shape.max_peak_strain, limit)}
    target = out['scan']['bending_angle_rad']
    out['angle_gain'] = target / out['rectangular']['bending_angle_rad'] - 1

    def gap(m: float) -> float:
        return rect_model.solve(tip_moment_nm=m).bending_angle_rad - target
    try:
        needed = brentq(gap, moment_nm, 4 * moment_nm, xtol=1e-9)
    except ValueError:
        raise SolveError(f'the rectangular notch does not reach the SCAN angle '
                         f'{math.degrees(target):.1f} deg below 4x the moment') from None
    same = rect_model.solve(tip_moment_nm=needed)
    out['rectangular_same_angle'] = {'tip_moment_nm': needed,
                                     'peak_strain': same.max_peak_strain,
                                     **strain_flag(same.max_peak_strain, limit)}
    out['moment_saving'] = 1 - moment_nm / needed
    out['strain_saving'] = 1 - out['scan']['peak_strain'] / same.max_peak_strain
    return out


def cmd_compare(params, args) -> None:
    out = compare_designs(params, args.moment)
    if args.json:
        print(json.dumps(out))
    else:
        print(f'tip moment {args.moment * 1e3:.2f} N mm')
        for design in ('scan', 'rectangular'):
            d = out[design]
            print(f"{design:12s} angle {d['bending_angle_deg']:8.2f} deg   "
                  f"peak strain {d['peak_strain'] * 100:.3f} %"
                  + ('  OVER THE STRAIN LIMIT' if d['over_strain_limit'] else ''))
        print(f"SCAN bends {out['angle_gain'] * 100:.1f} % further")
        same = out['rectangular_same_angle']
        print(f"to bend as far the rectangular notch needs {same['tip_moment_nm'] * 1e3:.2f} "
              f"N mm and reaches {same['peak_strain'] * 100:.3f} % strain: SCAN needs "
              f"{out['moment_saving'] * 100:.1f} % less moment and "
              f"{out['strain_saving'] * 100:.1f} % less strain")
    check_overstrain(max(out['scan']['peak_strain'], out['rectangular']['peak_strain'],
                         out['rectangular_same_angle']['peak_strain']),
                     params.strain_limit, args, 'a compared design\'s')


def cmd_inverse(model: ScanModel, args) -> None:
    try:
        inverse = InverseModel(model, tension_limit_n=args.tension_limit)
        case = inverse.load_case(args.pretension, (args.tip_force_x, 0.0, args.tip_force_z),
                                 sliding=-1.0 if args.releasing else 1.0)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.angle_deg is not None:
        solution = inverse.for_angle(math.radians(args.angle_deg), case)
    else:
        solution = inverse.for_tip(args.tip_m, case)
    record = solution.as_dict()
    if args.json:
        print(json.dumps(record))
        return
    tip = solution.tip_position_m * 1e3
    print(f'tension a      {solution.tension_a_n:.4f} N')
    print(f'tension b      {solution.tension_b_n:.4f} N')
    print(f"bending angle  {record['bending_angle_deg']:.3f} deg "
          f"({solution.bending_angle_rad:.5f} rad)")
    print(f'tip position   x {tip[0]:.3f}  y {tip[1]:.3f}  z {tip[2]:.3f} mm')
    if args.tip_m is not None:
        print(f'goal distance  {solution.projection_distance_m * 1e3:.3f} mm (the reachable tip '
              'nearest to the goal)')
    low, high = (math.degrees(a) for a in solution.reachable_rad)
    print(f'peak strain    {solution.peak_strain * 100:.3f} %; reachable {low:.1f} to '
          f'{high:.1f} deg')


def cmd_calibrate(params, args) -> None:
    samples = read_samples_csv(args.data)
    result = calibrate(samples, params, fit_radius=args.fit_radius, fit=args.fit)
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
        return
    fixed = {name: '' if name in result.fitted else ' (fixed)' for name in FIT_PARAMETERS}
    print(f"Young's modulus      {result.youngs_modulus_pa / 1e9:.2f} GPa"
          + fixed['youngs_modulus'])
    print(f'friction coefficient {result.friction_coefficient:.4f}' + fixed['friction'])
    print(f'cable radius         {result.cable_radius_m * 1e3:.3f} mm' + fixed['cable_radius'])
    if result.tip_errors_m.size:
        print(f'tip error            {result.mean_tip_error_m * 1e3:.3f} +/- '
              f'{result.std_tip_error_m * 1e3:.3f} mm over {result.tip_errors_m.size} tips '
              f'(before: {np.mean(result.initial_tip_errors_m) * 1e3:.3f} mm)')
    for sample, row in zip(samples, summary['predicted'], strict=True):
        load = f'{sample.tension_a_n:g} N' + (f', {sample.tip_force_x_n:g} N at the tip'
                                               if sample.tip_force_x_n else '')
        if sample.bending_angle_rad is not None:
            print(f'bending angle        {math.degrees(row["bending_angle_rad"]):.2f} deg '
                  f'(measured {math.degrees(sample.bending_angle_rad):.2f}) at {load}')
        if sample.tip_displacement_m is not None:
            measured = sample.tip_displacement_m
            print(f'tip displacement     {row["tip_displacement_m"] * 1e3:.2f} mm (measured '
                  f'{measured * 1e3:.2f}, {row["tip_displacement_m"] / measured - 1:+.1%}) '
                  f'at {load}')
    if result.free:
        print(f'note: the samples do not determine {" and ".join(result.free)} separately '
              '(a flat direction of the fit); fix one with --fit')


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
        elif args.command == 'inverse':
            cmd_inverse(ScanModel(params), args)
        elif args.command == 'urdf':
            print(urdf_xml(params, args.params or 'config/scan_manipulator.yaml'), end='')
        else:
            cmd_calibrate(params, args)
    except (UsageError, ConfigError, CalibrationError, UnreachableGoalError) as exc:
        return _fail(exc, EXIT_BAD_INPUT)
    except SolveError as exc:
        return _fail(exc, EXIT_SOLVE_FAILED)
    except OverstrainError as exc:
        return _fail(exc, EXIT_OVERSTRAIN)
    except BrokenPipeError:
        return 0
    return 0


def _fail(exc: Exception, code: int) -> int:
    sys.stdout.flush()
    text = str(exc).strip().splitlines()
    print(f'scan_model: error: {text[0] if text else type(exc).__name__}', file=sys.stderr)
    return code


if __name__ == '__main__':
    sys.exit(main())
