"""Calibration and report of a recorded run (or several): plots and a summary.

From each run folder's ``steps.jsonl`` (written step by step by the experiment node):

* free-bending steps -> fit Young's modulus and the knot friction as the paper did
  (:func:`fit_model`, the one place that calls ``scan_ros.model.calibration``), then the
  tip error of every step with the fitted model;
* stiffness steps -> tip displacement against lateral force, with the fitted model's.

Writes ``<first run>/report/`` (or ``out_dir``): ``tip_paths.png`` (paper Fig. 8(b)),
``tip_error.png``, ``loading_unloading.png``, ``lateral_force.png``, ``summary.md`` and
``summary.json``. Pure Python (numpy, scipy, matplotlib with the Agg backend), no rclpy.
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


STUCK_TIP_M = 1e-4        # tip motion below this ...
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


# -- plots ------------------------------------------------------------------------------------
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)


def plot_tip_paths(path: Path, rows, tips_fit, shapes_fit, tips_nominal) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    mm = 1e3
    a = CABLE_A
    # predicted shapes at the whole-newton loading steps of the first cycle (Fig. 8(a))
    shown = set()
    for r, shape in zip(rows, shapes_fit, strict=True):
        t = round(float(r.get(f'setpoint_{a}_n') or 0.0), 3)
        if shape is None or r.get('direction') != 'load' or t in shown or t != round(t):
            continue
        shown.add(t)
        ax.plot(shape[:, 0] * mm, shape[:, 2] * mm, color='0.75', lw=1, zorder=1)
        backbone = r.get('backbone_m')
        if backbone:
            bb = np.asarray(backbone, dtype=float)
            ax.plot(bb[:, 0] * mm, bb[:, 2] * mm, color='tab:blue', lw=0.8, alpha=0.5, zorder=1)
    for direction, marker, color in (('load', 'o', 'tab:blue'), ('unload', 's', 'tab:orange')):
        sel = [i for i, r in enumerate(rows) if usable(r) and r.get('direction') == direction]
        if sel:
            ax.scatter([rows[i]['tip_x_m'] * mm for i in sel],
                       [rows[i]['tip_z_m'] * mm for i in sel], marker=marker,
                       facecolors='none', edgecolors=color, s=36, zorder=3,
                       label=f'measured tip ({"loading" if direction == "load" else "unloading"})')
    order = np.isfinite(tips_fit[:, 0])
    ax.plot(tips_fit[order, 0] * mm, tips_fit[order, 2] * mm, '-', color='tab:red', lw=1.2,
            zorder=2, label='model, fitted E and friction')
    order = np.isfinite(tips_nominal[:, 0])
    ax.plot(tips_nominal[order, 0] * mm, tips_nominal[order, 2] * mm, ':', color='0.3',
            lw=1, zorder=2, label='model, starting parameters')
    ax.set_xlabel('tip x [mm]')
    ax.set_ylabel('tip z [mm]')
    ax.set_title('Free bending: measured and predicted tip paths (cf. paper Fig. 8(b))')
    ax.set_aspect('equal', adjustable='datalim')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='lower left')
    _save(fig, path)


def plot_tip_error(path: Path, rows, errors_fit, errors_nominal, clean=None) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    steps = np.array([r.get('step', i + 1) for i, r in enumerate(rows)])
    clean = np.ones(len(rows), dtype=bool) if clean is None else np.asarray(clean)
    ax.bar(steps[clean], errors_fit[clean] * 1e3, color='tab:red', alpha=0.8,
           label='fitted model')
    if not clean.all():
        ax.bar(steps[~clean], errors_fit[~clean] * 1e3, color='none', edgecolor='tab:red',
               hatch='///', label='fitted model, step left out of the fit')
    ax.plot(steps, errors_nominal * 1e3, 'k.', ms=4, label='starting parameters')
    mean, std = _mean_std(errors_fit)
    if math.isfinite(mean):
        ax.axhline(mean * 1e3, color='tab:red', lw=1, ls='--',
                   label=f'mean {mean * 1e3:.2f} ± {std * 1e3:.2f} mm')
    ax.axhline(PAPER_TIP_ERROR_MM[0], color='tab:green', lw=1, ls=':',
               label=f'paper {PAPER_TIP_ERROR_MM[0]} ± {PAPER_TIP_ERROR_MM[1]} mm')
    ax.set_xlabel('step')
    ax.set_ylabel('tip error [mm]')
    ax.set_title('Tip error per step (bending plane)')
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def plot_loading_unloading(path: Path, rows, tips_fit) -> None:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8))
    a = CABLE_A
    for direction, marker, color in (('load', 'o', 'tab:blue'), ('unload', 's', 'tab:orange')):
        sel = [i for i, r in enumerate(rows) if r.get('direction') == direction]
        t = np.array([tension(rows[i], a) for i in sel])
        for ax, k, name in ((axes[0], 0, 'x'), (axes[1], 2, 'z')):
            measured = np.array([rows[i].get(f'tip_{name}_m') if usable(rows[i]) else np.nan
                                 for i in sel], dtype=float)
            label = 'loading' if direction == 'load' else 'unloading'
            ax.scatter(t, measured * 1e3, marker=marker, facecolors='none', edgecolors=color,
                       s=30, label=f'measured, {label}')
            order = np.argsort(t, kind='stable')
            ax.plot(t[order], tips_fit[sel][order, k] * 1e3, '-', color=color, lw=1,
                    label=f'model, {label}')
    for ax, name in ((axes[0], 'x'), (axes[1], 'z')):
        ax.set_xlabel(f'tension {a} [N]')
        ax.set_ylabel(f'tip {name} [mm]')
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle('Loading against unloading (knot friction hysteresis)')
    _save(fig, path)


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
            f = abs(float(r.get('force_x_n') or 0.0))
            if f > 0 and usable(r):
                d = math.hypot(r['tip_x_m'] - ref['tip_x_m'], r['tip_z_m'] - ref['tip_z_m'])
                series.append((f, d))
    return out


def model_lateral(params: ManipulatorParameters, tension_n: float, forces: np.ndarray,
                  direction: float = 1.0) -> np.ndarray:
    """Model tip displacement [m] under lateral force at a held cable tension."""
    model = ScanModel(params)
    ref = model.solve(tension_n, 0.0)
    out, shape = [], ref
    for f in forces:
        try:
            shape = model.solve(tension_n, 0.0, tip_force_n=(direction * f, 0.0, 0.0),
                                initial=shape)
            out.append(float(np.linalg.norm((shape.tip_position_m - ref.tip_position_m)[[0, 2]])))
        except SolveError:
            out.append(math.nan)
    return np.array(out)


def plot_lateral(path: Path, measured: dict[float, list[tuple[float, float]]],
                 params: ManipulatorParameters, direction: float) -> dict[str, Any]:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    tensions = sorted(set(measured) | set(PAPER_LATERAL))
    forces = np.linspace(0.0, 0.4, 17)
    colors = ['tab:blue', 'tab:orange', 'tab:green', 'tab:purple', 'tab:brown']
    out: dict[str, Any] = {}
    for k, t in enumerate(tensions):
        color = colors[k % len(colors)]
        pred = model_lateral(params, t, forces, direction)
        ax.plot(forces, pred * 1e3, '-', color=color, lw=1, label=f'model, {t:g} N tension')
        if t in measured and measured[t]:
            f, d = zip(*sorted(measured[t]), strict=True)
            ax.plot(f, np.array(d) * 1e3, 'o', color=color, mfc='none',
                    label=f'measured, {t:g} N tension')
            out[f'{t:g}'] = {'force_n': list(f), 'displacement_m': list(d)}
        if t in PAPER_LATERAL:
            pf, pd = zip(*PAPER_LATERAL[t].items(), strict=True)
            ax.plot(pf, pd, 'x', color=color, ms=8, label=f'paper, {t:g} N tension')
    if not measured:
        ax.text(0.98, 0.03, 'no stiffness run in this report: model and paper values only',
                transform=ax.transAxes, fontsize=8, ha='right', va='bottom')
    ax.set_xlabel('lateral tip force [N]')
    ax.set_ylabel('tip displacement [mm]')
    ax.set_title('Lateral force against tip displacement (cf. paper Fig. 9)')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, path)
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
    fitted = start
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
            'fitted_steps': int(np.count_nonzero(fitted_mask)),
            'step_exclusion': reasons,
            'per_step_mm': [None if not math.isfinite(e) else e * 1e3 for e in err_fit]}
        plot_tip_paths(out / PLOTS[0], free, tips_fit, shapes_fit, tips_nom)
        plot_tip_error(out / PLOTS[1], free, err_fit, err_nom, fitted_mask)
        plot_loading_unloading(out / PLOTS[2], free, tips_fit)
    else:
        for name in PLOTS[:3]:
            _placeholder(out / name, 'no free-bending steps in this report')
    direction = 1.0
    for info in infos:
        direction = float((info.get('protocol_config') or {}).get('force_direction', direction))
    measured = lateral_series(stiff)
    summary['lateral'] = plot_lateral(out / PLOTS[3], measured, fitted, direction)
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


def _placeholder(path: Path, text: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 2))
    ax.text(0.5, 0.5, text, ha='center', va='center')
    ax.axis('off')
    _save(fig, path)


def _exclusion_text(excluded: dict[str, int]) -> str:
    parts = []
    if excluded.get('unsettled'):
        parts.append(f"{excluded['unsettled']} steps that did not settle")
    if excluded.get('overshoot'):
        parts.append(f"{excluded['overshoot']} steps whose tension overshot the setpoint (the "
                     'cable reversed within the step)')
    if excluded.get('stuck'):
        parts.append(f"{excluded['stuck']} steps where the knots stuck after a reversal (the "
                     'tension changed, the tip did not move)')
    if not parts:
        return ''
    return '; left out: ' + ' and '.join(parts) + ', which a model with one sliding ' \
        'direction per step cannot describe'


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
                  '| | fitted | starting value | paper |' +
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
        lines += ['', f"Fit: {cal['samples']} steps, {cal['evaluations']} evaluations, "
                  f"{'converged' if cal['success'] else 'NOT converged'} ({cal['message']})"
                  + _exclusion_text(cal.get('excluded_steps') or {}) + '.', '',
                  '## Tip error', '',
                  '| | mean ± std [mm] | % of the flexible length |',
                  '|---|---|---|',
                  f"| this run, fitted model | {tip['mean_mm']:.3f} ± {tip['std_mm']:.3f} | "
                  f"{tip['mean_percent_of_length']:.3f} % ± {tip['std_percent_of_length']:.3f} % |",
                  f"| this run, fitted model, the {tip['fitted_steps']} fitted steps | "
                  f"{tip['fitted_steps_mean_mm']:.3f} ± {tip['fitted_steps_std_mm']:.3f} | "
                  f"{tip['fitted_steps_mean_mm'] / tip['length_mm'] * 100:.3f} % |",
                  f"| this run, starting parameters | {tip['starting_parameters_mean_mm']:.3f} ± "
                  f"{tip['starting_parameters_std_mm']:.3f} | "
                  f"{tip['starting_parameters_mean_mm'] / tip['length_mm'] * 100:.3f} % |",
                  f"| paper (Sec. III-B) | {p['tip_error_mean_mm']:.2f} ± "
                  f"{p['tip_error_std_mm']:.2f} | "
                  f"{p['tip_error_mean_mm'] / tip['length_mm'] * 100:.3f} % ± "
                  f"{p['tip_error_std_mm'] / tip['length_mm'] * 100:.3f} % |", '',
                  f"Flexible length {tip['length_mm']:.0f} mm (paper). The paper prints "
                  '1.074 % ± 0.064 % for 0.41 ± 0.24 mm; 0.41/38 is 1.08 % and 0.24/38 is '
                  '0.63 %, so its percentage spread looks mistyped.', '']
    stiff = s.get('lateral_stiffness_mm_per_n') or {}
    if stiff:
        lines += ['## Lateral stiffness', '']
        for t, v in stiff.items():
            lines.append(f'- {t} N cable tension: {v:.2f} mm/N '
                         f"(paper, no tension: {s['paper']['lateral_stiffness_mm_per_n']} mm/N)")
        lines.append('')
    lines += ['## Plots', ''] + [f'- [{p}]({p})' for p in s['plots']] + ['']
    if s.get('topics'):
        lines += ['## Recorded topics', '', '| topic | messages |', '|---|---|']
        lines += [f'| `{t}` | {n} |' for t, n in s['topics'].items()]
        lines.append('')
    return '\n'.join(lines)
