"""Calibration and report of a recorded run (or several): plots and a summary.

From each run folder's ``steps.jsonl`` (written step by step by the experiment node):

* free-bending steps -> fit Young's modulus and the knot friction as the paper did
  (:func:`fit_model`, the one place that calls ``scan_ros.model.calibration``), then the
  tip error of every step with the fitted model;
* stiffness steps -> tip displacement against lateral force, with the model's at the
  fitted and at the nominal E. Tip displacement is the paper's (Sec. III-C, Fig. 9): how far
  the tip moves along the lateral force, scan_base x (:func:`lateral_displacement_m`).

Writes ``<first run>/report/`` (or ``out_dir``): ``tip_paths.png`` (paper Fig. 8(b)),
``tip_error.png``, ``loading_unloading.png``, ``lateral_force.png`` (drawn by
:mod:`.report_plots`), ``summary.md`` and ``summary.json``. Pure Python (numpy, scipy,
matplotlib with the Agg backend), no rclpy.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scan_ros import names
from scan_ros.experiments import report_plots as plots
from scan_ros.experiments.report_plots import ModelLabel, steps_text
from scan_ros.model import ScanModel, SolveError, load_parameters
from scan_ros.model.parameters import ManipulatorParameters
from scan_ros.recording import read_run_info, read_steps
from scan_ros.recording.reader import recording_files

PAPER_TIP_ERROR_MM = (0.41, 0.24)          # Sec. III-B, mean +- std
PAPER_FLEXIBLE_LENGTH_MM = 38.0
PAPER_E_PA = 67e9
PAPER_FRICTION = 0.08
PAPER_LATERAL = {0.0: {0.3: 23.87, 0.4: 26.61}, 2.0: {0.3: 19.95}}   # tension -> {F: mm}
PAPER_LATERAL_STIFFNESS_MM_PER_N = 66.53
FREE_BENDING = 'free_bending'
STIFFNESS = 'stiffness'
CABLE_A, CABLE_B = names.CABLE_NAMES
PLOTS = ('tip_paths.png', 'tip_error.png', 'loading_unloading.png', 'lateral_force.png')


class ReportError(RuntimeError):
    """The run cannot be reported (one line naming the folder and the problem)."""


@dataclass
class Fit:
    youngs_modulus_pa: float
    friction_coefficient: float
    params: ManipulatorParameters
    initial_params: ManipulatorParameters
    samples: int
    success: bool
    message: str
    evaluations: int = 0
    extra: dict = field(default_factory=dict)


def _finite(*values: Any) -> bool:
    return all(v is not None and isinstance(v, (int, float)) and math.isfinite(v)
               for v in values)


def tension(row: dict[str, Any], cable: str) -> float:
    """Measured (window mean) tension of a step, the setpoint if none was measured."""
    value = row.get(f'tension_{cable}_n')
    if _finite(value):
        return max(float(value), 0.0)
    return float(row.get(f'setpoint_{cable}_n') or 0.0)


def usable(row: dict[str, Any]) -> bool:
    return _finite(row.get('tip_x_m'), row.get('tip_z_m'))


def load_rows(run_dirs: list[Path]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """All step rows (each tagged with its run) and the runs' descriptions."""
    rows, infos = [], []
    for run in run_dirs:
        if not run.is_dir():
            raise ReportError(f'{run}: no such run folder')
        info = read_run_info(run)
        steps = read_steps(run)
        if not steps and not info:
            raise ReportError(f'{run}: no steps.jsonl or run.json (not a run folder?)')
        info['_dir'] = str(run)
        infos.append(info)
        for row in steps:
            row['_run'] = run.name
            rows.append(row)
    return rows, infos


# tip motion below this ... (the first step after a reversal, knots stuck, still moves the
# tip about 0.1 mm; a sliding step of STUCK_TENSION_N moves it 1.5 mm or more)
STUCK_TIP_M = 5e-4
STUCK_TENSION_N = 0.2     # ... while the tension changed by at least this: knots stuck


def exclusions(rows: list[dict[str, Any]]) -> list[str]:
    """Why each free-bending step is left out of the fit ('' = fitted).

    The paper's model has one sliding direction per step (the knots slide as soon as the
    cable moves). Two kinds of steps break that, and are kept out of the fit (not out of
    the error statistics):

    * ``unsettled``: the step timed out before tension and tip were still;
    * ``overshoot``: the tension controller went past the setpoint by more than the run's
      ``overshoot_tolerance_n`` (flagged by the runner), so the cable reversed within the
      step and the knots hold a shape of the other branch;
    * ``stuck``: the tension changed by ``STUCK_TENSION_N`` or more since the previous step
      but the tracked tip moved less than ``STUCK_TIP_M``: after a reversal the routing knots
      stick until the tension has crossed the band between the two friction branches.
    """
    out = []
    prev = None
    for r in rows:
        why = ''
        if r.get('settled') is False:
            why = 'unsettled'
        elif r.get('overshoot'):
            why = 'overshoot'
        elif prev is not None and prev.get('_run') == r.get('_run') and usable(r) \
                and usable(prev):
            d_tension = abs(tension(r, CABLE_A) - tension(prev, CABLE_A))
            d_tip = math.hypot(r['tip_x_m'] - prev['tip_x_m'], r['tip_z_m'] - prev['tip_z_m'])
            if d_tension >= STUCK_TENSION_N and d_tip < STUCK_TIP_M:
                why = 'stuck'
        out.append(why)
        prev = r
    return out


def fit_model(rows: list[dict[str, Any]], params: ManipulatorParameters) -> Fit:
    """Fit E and the friction coefficient to free-bending rows (the calibration call).

    Only steps with a tracked tip take part; tensions are the measured window means, the
    sliding direction comes from the protocol (pulled / released).
    """
    from scan_ros.model import calibration

    a, b = CABLE_A, CABLE_B
    samples = [calibration.Sample(tension(r, a), tension(r, b), float(r['tip_x_m']),
                                  float(r['tip_z_m']), float(r.get('sliding', 1)))
               for r in rows if usable(r)]
    if len(samples) < 3:
        raise ReportError(f'calibration needs at least 3 free-bending steps with a tracked tip, '
                          f'got {len(samples)}')
    try:
        result = calibration.calibrate(samples, params)
    except calibration.CalibrationError as exc:
        raise ReportError(f'calibration failed: {exc}') from None
    return Fit(result.youngs_modulus_pa, result.friction_coefficient, result.params, params,
               len(samples), bool(result.success), str(result.message),
               int(result.evaluations))


def predict(params: ManipulatorParameters, rows: list[dict[str, Any]],
            force: bool = True) -> tuple[np.ndarray, list[np.ndarray | None]]:
    """Predicted tips (N, 3) and backbones of the rows, solved in order (warm starts)."""
    model = ScanModel(params)
    a, b = CABLE_A, CABLE_B
    tips = np.full((len(rows), 3), np.nan)
    shapes: list[np.ndarray | None] = []
    shape = None
    for i, r in enumerate(rows):
        f = (float(r.get('force_x_n') or 0.0), 0.0, float(r.get('force_z_n') or 0.0)) \
            if force else (0.0, 0.0, 0.0)
        try:
            shape = model.solve(tension(r, a), tension(r, b), tip_force_n=f,
                                sliding=float(r.get('sliding', 1)), initial=shape)
        except SolveError:
            shape = None
            shapes.append(None)
            continue
        tips[i] = shape.tip_position_m
        shapes.append(shape.positions_m.copy())
    return tips, shapes


def tip_errors_m(rows: list[dict[str, Any]], tips: np.ndarray) -> np.ndarray:
    """|measured - predicted| tip in the bending plane (x, z) per row (NaN if unknown)."""
    measured = np.array([[r.get('tip_x_m') if usable(r) else np.nan, 0.0,
                          r.get('tip_z_m') if usable(r) else np.nan] for r in rows],
                        dtype=float).reshape(-1, 3)
    diff = measured[:, [0, 2]] - tips[:, [0, 2]]
    return np.linalg.norm(diff, axis=1)


def _mean_std(values: np.ndarray) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return math.nan, math.nan
    return float(np.mean(values)), float(np.std(values))


LATERAL_DEFINITION = 'along the force (x) from the tip with no lateral force'
LATERAL_FORCES_N = np.linspace(0.0, 0.4, 17)


def lateral_displacement_m(tip_x_m: float, reference_x_m: float, force_x_n: float) -> float:
    """The paper's tip displacement under a lateral tip force (Sec. III-C, Fig. 9).

    The distance the tip moved along the force (scan_base x, signed so that moving with the
    force is positive) from where it was under the same cable tension with no lateral force.
    The paper measures stiffness by this "X displacement" ("cable tension would not result
    in significant change in X displacement"; free lateral stiffness = tip displacement /
    force = 26.61 mm / 0.4 N = 66.53 mm/N). The one definition of the report, the README and
    the model's figures; the tip's drop along z is not part of it.
    """
    return math.copysign(1.0, force_x_n) * (tip_x_m - reference_x_m)


def lateral_series(rows: list[dict[str, Any]]) -> dict[float, list[tuple[float, float]]]:
    """Stiffness rows -> {tension: [(force, tip displacement from the 0 N step)]} [N, m]."""
    a = CABLE_A
    out: dict[float, list[tuple[float, float]]] = {}
    groups: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r.get('_run', ''), int(r.get('cycle', 0))), []).append(r)
    for group in groups.values():
        ref = next((r for r in group if abs(float(r.get('force_x_n') or 0.0)) < 1e-12
                    and usable(r)), None)
        if ref is None:
            continue
        t = round(float(ref.get(f'setpoint_{a}_n') or 0.0), 3)
        series = out.setdefault(t, [])
        for r in group:
            f = float(r.get('force_x_n') or 0.0)
            if f != 0 and usable(r):
                series.append((abs(f), lateral_displacement_m(r['tip_x_m'], ref['tip_x_m'], f)))
    return out


def model_lateral(params: ManipulatorParameters, tension_n: float, forces: np.ndarray,
                  direction: float = 1.0) -> np.ndarray:
    """Model tip displacement [m] (:func:`lateral_displacement_m`) under lateral forces
    [N, magnitudes] at a held cable tension."""
    model = ScanModel(params)
    ref = model.solve(tension_n, 0.0)
    out, shape = [], ref
    for f in forces:
        force_x = math.copysign(float(f), direction)
        try:
            shape = model.solve(tension_n, 0.0, tip_force_n=(force_x, 0.0, 0.0), initial=shape)
            out.append(lateral_displacement_m(shape.tip_position_m[0], ref.tip_position_m[0],
                                              force_x if f else direction))
        except SolveError:
            out.append(math.nan)
    return np.array(out)


def lateral_report(path: Path, measured: dict[float, list[tuple[float, float]]],
                   models: list[tuple[ModelLabel, ManipulatorParameters]],
                   direction: float) -> dict[str, Any]:
    """Draw lateral_force.png; returns the measured series and the model at the paper's
    forces, for the summary."""
    tensions = sorted(set(measured) | set(PAPER_LATERAL))
    curves = [(label, {t: model_lateral(params, t, LATERAL_FORCES_N, direction)
                       for t in tensions}) for label, params in models]
    plots.plot_lateral(path, LATERAL_FORCES_N, curves, measured, PAPER_LATERAL,
                       LATERAL_DEFINITION)
    out: dict[str, Any] = {'definition': 'tip displacement ' + LATERAL_DEFINITION,
                           'measured': {}, 'model_mm': {}, 'paper_mm': {}}
    for t in tensions:
        if measured.get(t):
            f, d = zip(*sorted(measured[t]), strict=True)
            out['measured'][f'{t:g}'] = {'force_n': list(f), 'displacement_m': list(d)}
        if t in PAPER_LATERAL:
            out['paper_mm'][f'{t:g}'] = {f'{f:g}': v for f, v in PAPER_LATERAL[t].items()}
            forces = sorted(PAPER_LATERAL[t])
            out['model_mm'][f'{t:g}'] = {
                label.kind: {f'{f:g}': v * 1e3 for f, v in
                             zip(forces, model_lateral(params, t, np.array(forces), direction),
                                 strict=True)}
                for label, params in models}
    return out


# -- the report -------------------------------------------------------------------------------
def _truth(infos: list[dict[str, Any]]) -> dict[str, float]:
    for info in infos:
        sim = info.get('simulated_truth')
        if isinstance(sim, dict):
            return sim
    return {}


def _topic_counts(run_dirs: list[Path]) -> dict[str, int]:
    from mcap.reader import make_reader
    counts: dict[str, int] = {}
    for run in run_dirs:
        for path in recording_files(run):
            try:
                with open(path, 'rb') as stream:
                    summary = make_reader(stream).get_summary()
            except Exception:  # noqa: BLE001 - a damaged file is reported as missing counts
                continue
            if summary is None or summary.statistics is None:
                continue
            for cid, n in summary.statistics.channel_message_counts.items():
                topic = summary.channels[cid].topic
                counts[topic] = counts.get(topic, 0) + int(n)
    return dict(sorted(counts.items()))


def make_report(run_dirs: list[str | os.PathLike], out_dir: str | os.PathLike | None = None,
                params: ManipulatorParameters | None = None) -> Path:
    """Calibrate on the free-bending steps, write plots and summary; returns the folder."""
    runs = [Path(p).expanduser().resolve() for p in run_dirs]
    if not runs:
        raise ReportError('no run folder given')
    rows, infos = load_rows(runs)
    out = Path(out_dir) if out_dir is not None else runs[0] / 'report'
    out.mkdir(parents=True, exist_ok=True)
    start = params or load_parameters()
    free = [r for r in rows if r.get('protocol') == FREE_BENDING]
    stiff = [r for r in rows if r.get('protocol') == STIFFNESS]
    summary: dict[str, Any] = {
        'runs': [str(r) for r in runs], 'steps': len(rows),
        'free_bending_steps': len(free), 'stiffness_steps': len(stiff),
        'unsettled_steps': sum(1 for r in rows if not r.get('settled', True)),
        'steps_without_tip': sum(1 for r in rows if not usable(r)),
        'flexible_length_mm': start.flexible_length_m * 1e3,
        'paper': {'tip_error_mean_mm': PAPER_TIP_ERROR_MM[0],
                  'tip_error_std_mm': PAPER_TIP_ERROR_MM[1],
                  'youngs_modulus_pa': PAPER_E_PA, 'friction_coefficient': PAPER_FRICTION,
                  'lateral_stiffness_mm_per_n': PAPER_LATERAL_STIFFNESS_MM_PER_N},
        'starting_parameters': {'youngs_modulus_pa': start.youngs_modulus_pa,
                                'friction_coefficient': start.friction_coefficient},
        'topics': _topic_counts(runs),
        'plots': list(PLOTS),
    }
    truth = _truth(infos)
    if truth:
        summary['simulated_truth'] = truth
    nominal_label = ModelLabel('nominal', start.youngs_modulus_pa, start.friction_coefficient)
    models: list[tuple[ModelLabel, ManipulatorParameters]] = [(nominal_label, start)]
    if free:
        reasons = exclusions(free)
        fitted_mask = np.array([not why for why in reasons])
        fit_rows = [r for r, keep in zip(free, fitted_mask, strict=True) if keep]
        if len(fit_rows) < max(5, len(free) // 3):
            fit_rows, fitted_mask = free, np.ones(len(free), dtype=bool)
        fit = fit_model(fit_rows, start)
        fitted = fit.params
        tips_fit, shapes_fit = predict(fitted, free)
        tips_nom, _ = predict(start, free)
        err_fit = tip_errors_m(free, tips_fit)
        err_nom = tip_errors_m(free, tips_nom)
        mean, std = _mean_std(err_fit)
        mean0, std0 = _mean_std(err_nom)
        mean_c, std_c = _mean_std(err_fit[fitted_mask])
        length_mm = PAPER_FLEXIBLE_LENGTH_MM
        summary['calibration'] = {
            'youngs_modulus_pa': fit.youngs_modulus_pa,
            'friction_coefficient': fit.friction_coefficient,
            'samples': fit.samples, 'success': fit.success, 'message': fit.message,
            'evaluations': fit.evaluations,
            'excluded_steps': {why: sum(1 for r, keep in zip(reasons, fitted_mask, strict=True)
                                        if r == why and not keep)
                               for why in ('unsettled', 'overshoot', 'stuck')}}
        summary['tip_error'] = {
            'mean_mm': mean * 1e3, 'std_mm': std * 1e3, 'max_mm': float(np.nanmax(err_fit)) * 1e3,
            'mean_percent_of_length': mean * 1e3 / length_mm * 100,
            'std_percent_of_length': std * 1e3 / length_mm * 100,
            'length_mm': length_mm,
            'starting_parameters_mean_mm': mean0 * 1e3, 'starting_parameters_std_mm': std0 * 1e3,
            'fitted_steps_mean_mm': mean_c * 1e3, 'fitted_steps_std_mm': std_c * 1e3,
            'fitted_steps': int(np.count_nonzero(fitted_mask & np.isfinite(err_fit))),
            'all_steps': int(np.count_nonzero(np.isfinite(err_fit))),
            'step_exclusion': reasons,
            'per_step_mm': [None if not math.isfinite(e) else e * 1e3 for e in err_fit]}
        fitted_label = ModelLabel('fitted', fit.youngs_modulus_pa, fit.friction_coefficient)
        plots.plot_tip_paths(out / PLOTS[0], free, tips_fit, shapes_fit, fitted_label)
        plots.plot_tip_error(out / PLOTS[1], free, err_fit, err_nom, fitted_mask,
                             fitted_label, nominal_label, PAPER_TIP_ERROR_MM)
        plots.plot_loading_unloading(out / PLOTS[2], free,
                                     np.array([tension(r, CABLE_A) for r in free]), tips_fit,
                                     fitted_mask, fitted_label)
        models.insert(0, (fitted_label, fitted))
    else:
        for name in PLOTS[:3]:
            plots.placeholder(out / name, 'no free-bending steps in this report')
    direction = 1.0
    for info in infos:
        direction = float((info.get('protocol_config') or {}).get('force_direction', direction))
    measured = lateral_series(stiff)
    lateral = lateral_report(out / PLOTS[3], measured, models, direction)
    summary['lateral'] = lateral['measured']
    summary['lateral_definition'] = lateral['definition']
    summary['lateral_model_mm'] = lateral['model_mm']
    summary['paper']['lateral_mm'] = lateral['paper_mm']
    stiffness = {}
    for t, series in measured.items():
        if series:
            f, d = max(series)
            stiffness[f'{t:g}'] = d * 1e3 / f
    summary['lateral_stiffness_mm_per_n'] = stiffness
    (out / 'summary.json').write_text(json.dumps(summary, indent=2, sort_keys=True) + '\n',
                                      encoding='utf-8')
    (out / 'summary.md').write_text(summary_markdown(summary), encoding='utf-8')
    return out


def _exclusion_text(excluded: dict[str, int]) -> str:
    parts = []
    if excluded.get('unsettled'):
        n = excluded['unsettled']
        parts.append(f"{steps_text(n)} that did not settle")
    if excluded.get('overshoot'):
        parts.append(f"{steps_text(excluded['overshoot'])} whose tension overshot the setpoint "
                     '(the cable reversed within the step)')
    if excluded.get('stuck'):
        parts.append(f"{steps_text(excluded['stuck'])} where the knots stuck after a reversal "
                     '(the tension changed, the tip did not move)')
    if not parts:
        return ''
    return '; left out: ' + ' and '.join(parts) + ', which a model with one sliding ' \
        'direction per step cannot describe'


def _lateral_markdown(s: dict[str, Any]) -> list[str]:
    model = s.get('lateral_model_mm') or {}
    paper = s['paper'].get('lateral_mm') or {}
    stiff = s.get('lateral_stiffness_mm_per_n') or {}
    lines = ['## Lateral stiffness', '',
             f"Tip displacement {LATERAL_DEFINITION} (the paper's, Sec. III-C).", '']
    kinds = sorted({kind for by_kind in model.values() for kind in by_kind})
    if model:
        lines += ['| cable tension | lateral force | ' +
                  ' | '.join(f'model, {k} E' for k in kinds) + ' | paper |',
                  '|---|---|' + '---|' * (len(kinds) + 1)]
        for t, forces in paper.items():
            for f, mm in forces.items():
                cells = [f"{model.get(t, {}).get(k, {}).get(f, math.nan):.2f} mm" for k in kinds]
                lines.append(f'| {t} N | {f} N | ' + ' | '.join(cells) + f' | {mm:.2f} mm |')
        lines.append('')
    for t, v in stiff.items():
        lines.append(f'- measured, {t} N cable tension: {v:.2f} mm/N '
                     f"(paper, no tension: {s['paper']['lateral_stiffness_mm_per_n']} mm/N)")
    if stiff:
        lines.append('')
    return lines


def summary_markdown(s: dict[str, Any]) -> str:
    lines = ['# SCAN bench run report', '']
    lines.append(f"Runs: {', '.join(Path(r).name for r in s['runs'])}  ")
    lines.append(f"Steps: {s['steps']} ({s['free_bending_steps']} free bending, "
                 f"{s['stiffness_steps']} stiffness); unsettled {s['unsettled_steps']}, "
                 f"without tracked tip {s['steps_without_tip']}")
    lines.append('')
    cal = s.get('calibration')
    if cal:
        tip = s['tip_error']
        p = s['paper']
        lines += ['## Calibration (free bending)', '',
                  '| | fitted | nominal (fit start) | paper |' +
                  (' simulated truth |' if 'simulated_truth' in s else ''),
                  '|---|---|---|---|' + ('---|' if 'simulated_truth' in s else '')]
        truth = s.get('simulated_truth', {})
        e_true = truth.get('youngs_modulus_pa')
        mu_true = truth.get('friction_coefficient')
        lines.append(
            f"| Young's modulus | {cal['youngs_modulus_pa'] / 1e9:.2f} GPa | "
            f"{s['starting_parameters']['youngs_modulus_pa'] / 1e9:.2f} GPa | "
            f"{p['youngs_modulus_pa'] / 1e9:.0f} GPa |" +
            (f' {e_true / 1e9:.2f} GPa |' if e_true else (' |' if truth else '')))
        lines.append(
            f"| friction coefficient | {cal['friction_coefficient']:.4f} | "
            f"{s['starting_parameters']['friction_coefficient']:.4f} | "
            f"{p['friction_coefficient']:.2f} |" +
            (f' {mu_true:.4f} |' if mu_true is not None else (' |' if truth else '')))
        n_all = tip.get('all_steps', cal['samples'])
        pct = 100 / tip['length_mm']
        lines += ['', f"Fit: {steps_text(cal['samples'])}, {cal['evaluations']} evaluations, "
                  f"{'converged' if cal['success'] else 'NOT converged'} ({cal['message']})"
                  + _exclusion_text(cal.get('excluded_steps') or {}) + '.', '',
                  '## Tip error', '',
                  '| | mean ± std [mm] | % of the flexible length |',
                  '|---|---|---|',
                  f"| fitted model, all {steps_text(n_all)} | {tip['mean_mm']:.3f} ± "
                  f"{tip['std_mm']:.3f} | {tip['mean_percent_of_length']:.3f} % ± "
                  f"{tip['std_percent_of_length']:.3f} % |",
                  f"| fitted model, the {steps_text(tip['fitted_steps'], 'fitted step')} | "
                  f"{tip['fitted_steps_mean_mm']:.3f} ± {tip['fitted_steps_std_mm']:.3f} | "
                  f"{tip['fitted_steps_mean_mm'] * pct:.3f} % ± "
                  f"{tip['fitted_steps_std_mm'] * pct:.3f} % |",
                  f"| nominal parameters, all {steps_text(n_all)} | "
                  f"{tip['starting_parameters_mean_mm']:.3f} ± "
                  f"{tip['starting_parameters_std_mm']:.3f} | "
                  f"{tip['starting_parameters_mean_mm'] * pct:.3f} % ± "
                  f"{tip['starting_parameters_std_mm'] * pct:.3f} % |",
                  f"| paper (Sec. III-B) | {p['tip_error_mean_mm']:.2f} ± "
                  f"{p['tip_error_std_mm']:.2f} | "
                  f"{p['tip_error_mean_mm'] * pct:.3f} % ± "
                  f"{p['tip_error_std_mm'] * pct:.3f} % |", '',
                  f"Flexible length {tip['length_mm']:.0f} mm (paper). The paper fitted all its "
                  "steps, so compare it with the fitted steps' row. It prints "
                  '1.074 % ± 0.064 % for 0.41 ± 0.24 mm; 0.41/38 is 1.08 % and 0.24/38 is '
                  '0.63 %, so its percentage spread looks mistyped.', '']
    lines += _lateral_markdown(s)
    lines += ['## Plots', ''] + [f'- [{p}]({p})' for p in s['plots']] + ['']
    if s.get('topics'):
        lines += ['## Recorded topics', '', '| topic | messages |', '|---|---|']
        lines += [f'| `{t}` | {n} |' for t, n in s['topics'].items()]
        lines.append('')
    return '\n'.join(lines)
