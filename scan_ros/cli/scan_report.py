"""scan_report RUN_DIR [RUN_DIR ...]: calibrate on a recorded run and write its report.

Prints the report folder; bad input gives one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import sys

from scan_ros.config import ConfigError


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog='scan_report', description='Fit E and friction to recorded free-bending steps '
        'and write plots and a summary (default: <first run>/report).')
    parser.add_argument('runs', nargs='+', metavar='RUN_DIR',
                        help='run folder(s) written by experiment_node (free bending and/or '
                        'stiffness)')
    parser.add_argument('-o', '--output', help='report folder (default: <first run>/report)')
    parser.add_argument('--model-file', help='manipulator YAML to start the fit from '
                        '(default: the shipped config/scan_manipulator.yaml)')
    args = parser.parse_args(argv)
    from scan_ros.experiments.report import ReportError, make_report
    from scan_ros.model import load_parameters
    try:
        params = load_parameters(args.model_file) if args.model_file else None
        out = make_report(args.runs, args.output, params)
    except (ReportError, ConfigError, OSError) as exc:
        print(f'scan_report: {exc}', file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == '__main__':
    sys.exit(main())
