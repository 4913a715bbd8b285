"""The tip_targets part of the report: goals against reached tips, closed against open loop,
settle times, the sinusoid's tracking error, and the safety figures.

What the figures measure (the report's one definition, also in summary.md):

* **Tip error of a target**: the distance, in the bending plane, of the tip from the goal
  tip, averaged over the step's last ``settle_window_s``. On a simulated rig the tip is the
  rig's *true* tip (``sim/tip``, its world state) and the goal tip is where the *true*
  manipulator's tip is at the goal bending angle, approached pulling (the loading branch;
  the controller approaches every goal that way): the true model (the run's
  ``simulated_truth``) solved for the goal. The tracked tip's error against the
  controller's own goal tip is reported beside it. Without a simulated truth (the bench)
  only the tracked figure exists.
* **Settled targets**: the targets the controller reported settled (closed loop: the
  tracked angle at the goal; open loop: the tensions at their setpoints), except a goal
  equal to the one before (no move).
* **Settle time**: from the goal to the moment the true (else tracked) tip came within
  ``target_band_m`` of the goal tip for good.
* **Sinusoid breakdown**: ``lag_s``, the delay of the goal that fits the true angle best;
  ``tracking_rms_lag_removed_mm``, the RMS against that delayed goal (what is not lag:
  shape error, slack, stick-slip); ``crossing_error_share``, the part of the squared error
  within ``CROSSING_RAD`` of straight, where the agonist changes cable.
* **Sinusoid**: the RMS, over its samples, of the true tip's distance from the true
  manipulator's tip at the reference angle *on the friction branch its knots hold it on*
  (the nearer of the two branch curves): the bending-angle error as the tip sees it. A
  bending angle does not fix the tip alone: at 90 deg the pulled and the released shapes'
  tips are 1.8 mm apart; the stricter figure with the branch of the reference's own motion
  (which counts the knots' sticking at the turning points) is ``tracking_rms_motion_mm``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from scan_ros.control.shape_map import LOADING, UNLOADING, ShapeMap
from scan_ros.experiments.report_plots import _pyplot, save
from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.parameters import ManipulatorParameters

PLOTS = ('tip_targets.png', 'tip_targets_error.png', 'tip_targets_sinusoid.png')
MM = 1e3
MAX_LAG_S = 0.6          # the sinusoid's lag is looked for up to this [s]
CROSSING_RAD = math.radians(20.0)   # "near straight", where the agonist changes cable


def truth_parameters(infos: list[dict[str, Any]]) -> ManipulatorParameters | None:
    """The simulated manipulator's parameters recorded in run.json (None on the bench)."""
    for info in infos:
        truth = info.get('simulated_truth')
        if isinstance(truth, dict) and truth.get('youngs_modulus_pa'):
            changes = {k: float(truth[k]) for k in ('youngs_modulus_pa', 'friction_coefficient',
                                                    'cable_radius_m') if truth.get(k)}
            return load_parameters().replace(**changes)
    return None


def _stats(values: list[float], *keys: str) -> dict[str, float | None]:
    finite = [v for v in values if v is not None and math.isfinite(v)]
    out: dict[str, float | None] = {}
    for key in keys:
        if not finite:
            out[key] = None
        elif key == 'mean':
            out[key] = float(np.mean(finite))
        elif key == 'max':
            out[key] = float(np.max(finite))
        elif key == 'median':
            out[key] = float(np.median(finite))
    out['count'] = len(finite)
    return out


def settle_time_s(t_s: list[float], tips: list, goal_tip: np.ndarray, band_m: float,
                  end_s: float | None = None) -> float:
    """From the goal (t = 0) until the tip came within ``band_m`` of ``goal_tip`` for good
    (inf: it was outside at the end; NaN: no samples)."""
    pairs = [(t, p) for t, p in zip(t_s, tips, strict=True) if p is not None and t >= 0.0
             and (end_s is None or t <= end_s)]
    if not pairs:
        return math.nan
    errors = [float(np.linalg.norm(np.asarray(p) - goal_tip)) for _, p in pairs]
    outside = [i for i, e in enumerate(errors) if e > band_m]
    if not outside:
        return 0.0
    if outside[-1] == len(errors) - 1:
        return math.inf
    return float(pairs[outside[-1] + 1][0])


def _target_rows(rows: list[dict[str, Any]], truth: ShapeMap | None, band_m: float
                 ) -> list[dict[str, Any]]:
    out, previous = [], 0.0                 # the rig starts straight
    for r in rows:
        if r.get('kind') != 'target' or r.get('phase') not in ('open_loop', 'closed_loop'):
            continue
        goal = float(r['goal_rad'])
        moved, previous = goal != previous, goal
        series = r.get('series') or {}
        controller_tip = np.asarray(r['goal_tip_m']) if r.get('goal_tip_m') else None
        goal_tip = truth.tip_for_angle(goal, LOADING) if truth is not None else controller_tip
        item = {'label': r.get('label'), 'phase': r.get('phase'), 'goal_rad': goal,
                'settled': bool(r.get('settled')), 'moved': moved,
                'goal_tip_m': None if goal_tip is None else goal_tip.tolist(),
                'settle_time_controller_s': r.get('settle_time_s'),
                'reapproaches': r.get('reapproaches'), 'mode': r.get('mode')}
        true_tip = r.get('true_tip_m')
        if truth is not None and true_tip is not None:
            item['true_tip_m'] = true_tip
            item['tip_error_mm'] = float(np.linalg.norm(np.asarray(true_tip) - goal_tip)) * MM
            item['true_angle_error_deg'] = math.degrees(float(r.get('true_angle_rad',
                                                                    math.nan)) - goal)
            item['settle_s'] = settle_time_s(series.get('true_t_s', []),
                                             series.get('true_tip_m', []), goal_tip, band_m)
        tracked = r.get('tip_m')
        if tracked is not None and controller_tip is not None:
            item['tracked_tip_m'] = tracked
            item['tracked_error_mm'] = float(np.linalg.norm(np.asarray(tracked)
                                                            - controller_tip)) * MM
            if truth is None:
                item['tip_error_mm'] = item['tracked_error_mm']
                item['settle_s'] = settle_time_s(series.get('t_s', []),
                                                 series.get('tip_m', []), controller_tip,
                                                 band_m)
        out.append(item)
    return out


def lag_s(t_s: np.ndarray, reference_rad: np.ndarray, angle_rad: np.ndarray,
          max_s: float = MAX_LAG_S, step_s: float = 0.005) -> float:
    """How far ``angle_rad`` lags ``reference_rad`` [s]: the delay of the reference (0 ..
    ``max_s``) that fits the angle best (least squares over the samples after ``max_s``)."""
    t, ref, angle = (np.asarray(a, dtype=float) for a in (t_s, reference_rad, angle_rad))
    use = t >= t[0] + max_s
    if use.sum() < 2:
        return 0.0
    delays = np.arange(0.0, max_s + step_s / 2, step_s)
    cost = [float(np.mean((angle[use] - np.interp(t[use] - d, t, ref)) ** 2)) for d in delays]
    return float(delays[int(np.argmin(cost))])


def _sinusoid(rows: list[dict[str, Any]], truth: ShapeMap | None) -> dict[str, Any] | None:
    row = next((r for r in rows if r.get('kind') == 'sinusoid'), None)
    if row is None:
        return None
    s = row.get('series') or {}
    duration = float(row.get('duration_s') or math.inf)
    t = np.asarray(s.get('true_t_s', []), dtype=float)
    keep = (t >= 0.0) & (t <= duration)
    out: dict[str, Any] = {'label': row.get('label'), 'duration_s': duration,
                           'amplitude_rad': row.get('amplitude_rad'),
                           'frequency_hz': row.get('frequency_hz'), 'samples': int(keep.sum())}
    if truth is None or not keep.any():
        return out
    tips = np.asarray(s['true_tip_m'], dtype=float)[keep]
    angles = np.asarray(s['true_angle_rad'], dtype=float)[keep]
    ref = np.asarray(s['reference_rad'], dtype=float)[keep]
    rate = np.gradient(ref, t[keep]) if len(ref) > 1 else np.zeros_like(ref)
    knots, motion = [], []
    for tip, r, v in zip(tips, ref, rate, strict=True):
        branch = truth.angle_of_tip(tip).branch
        knots.append(np.linalg.norm(tip - truth.tip_for_angle(r, branch)))
        moving = LOADING if r * v >= 0.0 else UNLOADING
        motion.append(np.linalg.norm(tip - truth.tip_for_angle(r, moving)))
    knots, motion = np.array(knots), np.array(motion)
    # where the error comes from: the true angle's lag behind the goal, what is left with
    # that lag taken out, and the share of the squared error near straight (the crossing)
    lag = lag_s(t[keep], ref, angles)
    late_ref = np.interp(t[keep] - lag, t[keep], ref)
    unlagged = np.array([np.linalg.norm(tip - truth.tip_for_angle(r, truth.angle_of_tip(tip)
                                                                   .branch))
                         for tip, r in zip(tips, late_ref, strict=True)])
    near = np.abs(ref) < CROSSING_RAD
    total = float(np.sum(knots ** 2))
    out.update(lag_s=lag, tracking_rms_lag_removed_mm=float(np.sqrt(np.mean(unlagged ** 2))) * MM,
               crossing_error_share=float(np.sum(knots[near] ** 2)) / total if total else 0.0)
    out.update(tracking_rms_mm=float(np.sqrt(np.mean(knots ** 2))) * MM,
               tracking_max_mm=float(np.max(knots)) * MM,
               tracking_rms_motion_mm=float(np.sqrt(np.mean(motion ** 2))) * MM,
               angle_rms_deg=math.degrees(float(np.sqrt(np.mean((angles - ref) ** 2)))),
               t_s=t[keep].tolist(), reference_rad=ref.tolist(), true_angle_rad=angles.tolist(),
               error_mm=(knots * MM).tolist())
    return out


def _safety(rows: list[dict[str, Any]]) -> dict[str, Any]:
    setpoints = [v for r in rows for k, v in r.items()
                 if k.startswith('max_setpoint_') and isinstance(v, (int, float))]
    strains = [r['max_predicted_strain'] for r in rows
               if isinstance(r.get('max_predicted_strain'), (int, float))]
    limit = next((r['max_tension_n'] for r in rows if r.get('max_tension_n')), None)
    strain_limit = next((r['strain_limit'] for r in rows if r.get('strain_limit')), None)
    top = max(setpoints) if setpoints else None
    strain = max(strains) if strains else None
    ok = (top is None or limit is None or top < limit) and \
        (strain is None or strain_limit is None or strain <= strain_limit)
    return {'max_setpoint_n': top, 'setpoint_limit_n': limit, 'max_predicted_strain': strain,
            'strain_limit': strain_limit, 'ok': bool(ok),
            'refused_goals': sum(1 for r in rows if r.get('refused'))}


def tip_targets_summary(rows: list[dict[str, Any]], infos: list[dict[str, Any]],
                        out: Path) -> dict[str, Any]:
    """The summary keys of a tip_targets run, and its plots in ``out``."""
    params = truth_parameters(infos)
    pretension = next((float(r['pretension_n']) for r in rows
                       if isinstance(r.get('pretension_n'), (int, float))), 0.0)
    limit = next((float(r['max_tension_n']) for r in rows if r.get('max_tension_n')), 9.0)
    truth = ShapeMap(ScanModel(params), limit, pretension, 0.05) if params is not None else None
    band = 1e-4
    for info in infos:
        band = float((info.get('protocol_config') or {}).get('target_band_m', band))
    targets = _target_rows(rows, truth, band)
    counted = {phase: [t for t in targets if t['phase'] == phase and t['settled'] and t['moved']]
               for phase in ('closed_loop', 'open_loop')}
    closed, open_ = counted['closed_loop'], counted['open_loop']
    sine = _sinusoid(rows, truth)
    summary: dict[str, Any] = {
        'tip_error_definition': ('true tip vs the true manipulator at the goal angle'
                                 if truth is not None else 'tracked tip vs the goal tip'),
        'closed_loop_tip_error_mm': _stats([t.get('tip_error_mm') for t in closed],
                                           'mean', 'max'),
        'open_loop_tip_error_mm': _stats([t.get('tip_error_mm') for t in open_], 'mean', 'max'),
        'closed_loop_tracked_error_mm': _stats([t.get('tracked_error_mm') for t in closed],
                                               'mean', 'max'),
        'settle_s': _stats([t.get('settle_s') for t in closed], 'median', 'max'),
        'settle_band_m': band,
        'tracking_rms_mm': None if sine is None else sine.get('tracking_rms_mm'),
        'safety': _safety(rows),
        'tip_targets': {'targets': targets,
                        'unsettled': sum(1 for t in targets if not t['settled']),
                        'sinusoid': None if sine is None else
                        {k: v for k, v in sine.items() if not isinstance(v, list)}},
    }
    settle = summary['settle_s']
    if settle.get('max') is not None and not math.isfinite(settle['max']):
        summary['settle_s']['max'] = None
        summary['settle_s']['not_settled'] = sum(1 for t in closed
                                                 if not math.isfinite(t.get('settle_s', 0.0)))
    plot_targets(out / PLOTS[0], targets, truth)
    plot_errors(out / PLOTS[1], targets)
    plot_sinusoid(out / PLOTS[2], sine)
    return summary


# -- plots -----------------------------------------------------------------------------------
def plot_targets(path: Path, targets: list[dict[str, Any]], truth: ShapeMap | None) -> None:
    """Goal tips and reached tips in the bending plane, closed and open loop."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    if truth is not None:
        curve = truth.curves[LOADING]
        keep = np.abs(curve.angle) <= max(abs(t['goal_rad']) for t in targets) + 0.2
        ax.plot(curve.tip[keep, 0] * MM, curve.tip[keep, 1] * MM, '-', color='0.75', lw=1,
                label='true manipulator, tip path (pulled)')
    goals = np.array([t['goal_tip_m'] for t in targets if t.get('goal_tip_m')])
    if goals.size:
        ax.plot(goals[:, 0] * MM, goals[:, 1] * MM, 'k+', ms=10, label='goal tips')
    for phase, style, color in (('open_loop', 's', 'tab:orange'),
                                ('closed_loop', 'o', 'tab:blue')):
        reached = np.array([t.get('true_tip_m') or t.get('tracked_tip_m') for t in targets
                            if t['phase'] == phase and (t.get('true_tip_m')
                                                        or t.get('tracked_tip_m'))])
        if reached.size:
            ax.plot(reached[:, 0] * MM, reached[:, 1] * MM, style, mfc='none', color=color,
                    label=f'reached, {phase.replace("_", " ")}')
    ax.set_aspect('equal')
    ax.set_xlabel('x [mm]')
    ax.set_ylabel('z [mm]')
    ax.set_title('Bending-angle goals and the tips reached', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc='lower center')
    save(fig, path)


def plot_errors(path: Path, targets: list[dict[str, Any]]) -> None:
    """Tip error per target, closed against open loop (log scale), and the settle times."""
    plt = _pyplot()
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9.6, 5.6), sharex=True)
    for phase, color, dx in (('open_loop', 'tab:orange', -0.2), ('closed_loop', 'tab:blue', 0.2)):
        items = [t for t in targets if t['phase'] == phase]
        x = np.arange(len(items)) + dx
        err = np.array([t.get('tip_error_mm', math.nan) for t in items], dtype=float)
        ax.bar(x, np.maximum(err, 1e-4), width=0.4, color=color, alpha=0.8,
               label=phase.replace('_', ' '))
        if phase == 'closed_loop':
            settle = np.array([t.get('settle_s', math.nan) for t in items], dtype=float)
            ax2.bar(np.arange(len(items)), np.where(np.isfinite(settle), settle, 0.0),
                    color=color, alpha=0.8, label='closed loop')
            ax2.set_xticks(np.arange(len(items)))
            ax2.set_xticklabels([f"{math.degrees(t['goal_rad']):.0f}" for t in items],
                                fontsize=7)
    ax.set_yscale('log')
    ax.set_ylabel('tip error [mm]')
    ax.set_title('Tip error at each goal (true tip vs goal), closed vs open loop', fontsize=10)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=7)
    ax2.set_xlabel('goal, in order [deg]')
    ax2.set_ylabel('settle time [s]')
    ax2.grid(True, axis='y', alpha=0.3)
    save(fig, path)


def plot_sinusoid(path: Path, sine: dict[str, Any] | None) -> None:
    plt = _pyplot()
    if not sine or not sine.get('t_s'):
        from scan_ros.experiments.report_plots import placeholder
        placeholder(path, 'no sinusoid in this run')
        return
    t = np.asarray(sine['t_s'])
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9.6, 5.0), sharex=True)
    ax.plot(t, np.degrees(sine['reference_rad']), 'k--', lw=1, label='goal')
    ax.plot(t, np.degrees(sine['true_angle_rad']), '-', color='tab:blue', lw=1,
            label='true bending angle')
    ax.set_ylabel('bending angle [deg]')
    ax.legend(fontsize=7)
    ax.grid(True, alpha=0.3)
    ax2.plot(t, sine['error_mm'], '-', color='tab:red', lw=1,
             label=f"tip error, RMS {sine['tracking_rms_mm']:.3f} mm")
    ax2.set_xlabel('time [s]')
    ax2.set_ylabel('tip error [mm]')
    ax2.legend(fontsize=7)
    ax2.grid(True, alpha=0.3)
    ax.set_title(f"Sinusoidal goal, {math.degrees(sine['amplitude_rad']):.0f} deg at "
                 f"{sine['frequency_hz']:g} Hz", fontsize=10)
    save(fig, path)


def summary_markdown(s: dict[str, Any]) -> list[str]:
    """The tip_targets section of summary.md."""
    def fmt(v: Any, unit: str = '') -> str:
        return 'n/a' if v is None else f'{v:.3f}{unit}'

    c, o, st = s['closed_loop_tip_error_mm'], s['open_loop_tip_error_mm'], s['settle_s']
    lines = ['## Commanding the shape (tip_targets)', '',
             f"Tip error: {s['tip_error_definition']}, over the settled goals (a goal equal "
             'to the one before is not counted).', '',
             '| | mean [mm] | max [mm] | goals |', '|---|---|---|---|',
             f"| closed loop | {fmt(c['mean'])} | {fmt(c['max'])} | {c['count']} |",
             f"| open loop (feedforward only) | {fmt(o['mean'])} | {fmt(o['max'])} | "
             f"{o['count']} |", '',
             f"Settle time (tip within {s['settle_band_m'] * 1e3:.2f} mm of the goal for good), "
             f"closed loop: median {fmt(st['median'], ' s')}, max {fmt(st['max'], ' s')}.", '']
    sine = (s.get('tip_targets') or {}).get('sinusoid') or {}
    if sine.get('tracking_rms_mm') is not None:
        lines += [f"Sinusoid: RMS tip error {sine['tracking_rms_mm']:.3f} mm (max "
                  f"{sine['tracking_max_mm']:.3f} mm; bending angle RMS "
                  f"{sine['angle_rms_deg']:.3f} deg); with the friction branch of the goal's "
                  f"own motion instead of the knots' state: {sine['tracking_rms_motion_mm']:.3f} "
                  'mm.', '']
        if sine.get('lag_s') is not None:
            lines += [f"Where it comes from: the true angle lags the goal by {sine['lag_s']:.3f} "
                      f"s; with that lag taken out the RMS is "
                      f"{sine['tracking_rms_lag_removed_mm']:.3f} mm; "
                      f"{100 * sine['crossing_error_share']:.0f} % of the squared error is "
                      f"within {math.degrees(CROSSING_RAD):.0f} deg of straight.", '']
    safety = s['safety']
    lines += [f"Safety: highest setpoint {fmt(safety['max_setpoint_n'], ' N')} (limit "
              f"{fmt(safety['setpoint_limit_n'], ' N')}), highest predicted strain "
              f"{fmt(safety['max_predicted_strain'])} (limit {fmt(safety['strain_limit'])}).",
              '']
    return lines
