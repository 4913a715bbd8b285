"""What the report's plots show: labels, step counts, branches, one lateral definition.

The figures are caught before they are saved and their artists inspected: a legend entry
per thing drawn (and nothing listed that cannot be seen), model curves that follow one
loading or unloading branch each, the means with their number of steps beside the paper's,
the model's E named on every model curve.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from scan_ros.experiments import report_plots
from scan_ros.experiments.protocols import ProtocolConfig, build_steps
from scan_ros.experiments.report import (
    PAPER_TIP_ERROR_MM,
    lateral_displacement_m,
    make_report,
    model_lateral,
    summary_markdown,
)
from scan_ros.experiments.report_plots import steps_text
from scan_ros.model import ScanModel, load_parameters
from scan_ros.recording import StepLog, write_run_info

TRUE_E_PA = 60e9     # the "rig" differs from the nominal 67 GPa, so fitted != nominal


def _free_bending_run(path, overshoot_steps=(5,)) -> None:
    """Rows a perfect rig of E = 60 GPa records for two free-bending cycles."""
    params = dataclasses.replace(load_parameters(), youngs_modulus_pa=TRUE_E_PA)
    model = ScanModel(params)
    log = StepLog(path, ['step', 'label'])
    write_run_info(path, {'protocol': 'free_bending'})
    shape = None
    for s in build_steps(ProtocolConfig(protocol='free_bending', cycles=2, tension_max_n=3.0)):
        t = s.tensions_n['cable_a']
        shape = model.solve(t, 0.0, sliding=s.sliding, initial=shape)
        tip = shape.tip_position_m
        log.append({'step': s.index + 1, 'label': s.label, 'protocol': s.protocol,
                    'cycle': s.cycle, 'direction': s.direction, 'sliding': s.sliding,
                    'settled': True, 'overshoot': s.index + 1 in overshoot_steps,
                    'setpoint_cable_a_n': t, 'setpoint_cable_b_n': 0.0,
                    'tension_cable_a_n': t, 'tension_cable_b_n': 0.0, 'force_x_n': 0.0,
                    'tip_x_m': tip[0], 'tip_y_m': 0.0, 'tip_z_m': tip[2],
                    'backbone_m': shape.positions_m.tolist()})
    log.close()


@pytest.fixture(scope='module')
def report(tmp_path_factory):
    """make_report on a synthetic run; every figure caught by name before it is saved."""
    figures = {}
    real_save = report_plots.save

    def catch(fig, path):
        figures[path.name] = fig
        fig.tight_layout()
        fig.savefig(path, dpi=40)

    run = tmp_path_factory.mktemp('runs') / 'free'
    _free_bending_run(run)
    report_plots.save = catch
    try:
        out = make_report([run])
    finally:
        report_plots.save = real_save
    summary = json.loads((out / 'summary.json').read_text())
    yield figures, summary, out
    import matplotlib.pyplot as plt
    plt.close('all')


def _legend(ax) -> list[str]:
    legend = ax.get_legend()
    return [t.get_text() for t in legend.get_texts()] if legend else []


def _labelled_lines(ax):
    return [line for line in ax.get_lines() if not line.get_label().startswith('_')]


def test_every_legend_entry_is_visible_and_distinct(report):
    figures, _, _ = report
    for name, fig in figures.items():
        for ax in fig.axes:
            lines = _labelled_lines(ax)
            for line in lines:
                x, y = (np.asarray(v, dtype=float) for v in line.get_data())
                assert line.get_visible() and np.isfinite(x).any() and np.isfinite(y).any(), \
                    f'{name}: legend entry {line.get_label()!r} draws nothing'
            for i, a in enumerate(lines):
                for b in lines[i + 1:]:
                    da, db = (np.asarray(line.get_xydata(), dtype=float) for line in (a, b))
                    same = da.shape == db.shape and np.allclose(da, db, atol=1e-3,
                                                                equal_nan=True)
                    # on the same points only if drawn so that both show (a thick line
                    # under a thin dashed one)
                    looks_same = (a.get_linestyle() == b.get_linestyle()
                                  and abs(a.get_linewidth() - b.get_linewidth()) < 1.0)
                    assert not (same and looks_same), (
                        f'{name}: {a.get_label()!r} hides {b.get_label()!r}')


def test_tip_paths_lists_model_and_tracked_backbones(report):
    figures, summary, _ = report
    labels = _legend(figures['tip_paths.png'].axes[0])
    e_fit = summary['calibration']['youngs_modulus_pa'] / 1e9
    assert f'model backbone, E = {e_fit:.1f} GPa (fitted)' in labels
    assert 'tracked backbone' in labels
    assert {'tracked tip, loading', 'tracked tip, unloading'} <= set(labels)
    assert not any('starting' in label for label in labels)


def test_model_curves_follow_one_branch_each(report):
    """No model line jumps from one branch to the next: along each, tension is monotonic."""
    figures, _, _ = report
    ax_x = figures['loading_unloading.png'].axes[0]
    model_lines = [line for line in ax_x.get_lines() if 'model' in line.get_label()
                   or line.get_label().startswith('_child')]
    assert model_lines
    for line in model_lines:
        tension = np.asarray(line.get_xdata(), dtype=float)
        steps = np.diff(tension)
        assert (steps >= -1e-9).all() or (steps <= 1e-9).all(), 'line crosses a reversal'
    # tip paths: each model tip line is one branch, so its x is monotonic too
    for line in figures['tip_paths.png'].axes[0].get_lines():
        if line.get_color() in ('tab:blue', 'tab:orange') and line.get_linestyle() == '-':
            x = np.asarray(line.get_xdata(), dtype=float)
            d = np.diff(x)
            assert (d >= -1e-6).all() or (d <= 1e-6).all()


def test_loading_unloading_marks_the_left_out_steps_on_both_panels(report):
    figures, summary, _ = report
    assert summary['calibration']['excluded_steps']['overshoot'] == 1
    for ax in figures['loading_unloading.png'].axes:
        labels = _legend(ax)
        assert 'left out of the fit (1 step)' in labels, labels
        assert {'tracked, loading', 'tracked, unloading'} <= set(labels)


def test_tip_error_shows_all_and_fitted_steps_beside_the_paper(report):
    figures, summary, _ = report
    tip = summary['tip_error']
    labels = _legend(figures['tip_error.png'].axes[0])
    n_all, n_fit = tip['all_steps'], tip['fitted_steps']
    assert n_fit == n_all - 1
    assert (f"mean of all {n_all} steps: {tip['mean_mm']:.2f} ± {tip['std_mm']:.2f} mm"
            in labels)
    assert (f"mean of the {n_fit} fitted steps: {tip['fitted_steps_mean_mm']:.2f} ± "
            f"{tip['fitted_steps_std_mm']:.2f} mm" in labels)
    assert (f'paper (Sec. III-B): {PAPER_TIP_ERROR_MM[0]:.2f} ± {PAPER_TIP_ERROR_MM[1]:.2f} mm'
            in labels)


def test_lateral_plot_names_e_and_uses_the_papers_definition(report):
    figures, summary, _ = report
    ax = figures['lateral_force.png'].axes[0]
    labels = _legend(ax)
    e_fit = summary['calibration']['youngs_modulus_pa'] / 1e9
    assert f'model, 0 N tension, E = {e_fit:.1f} GPa (fitted)' in labels
    nominal = load_parameters()
    e_nominal = f'{nominal.youngs_modulus_pa / 1e9:.1f} GPa (nominal)'
    assert f'model, 0 N tension, E = {e_nominal}' in labels
    assert 'along the force (x)' in ax.get_ylabel()
    # the curve drawn is the x displacement the README quotes, not the in-plane distance
    [line] = [li for li in ax.get_lines() if li.get_label().endswith(e_nominal)
              and li.get_label().startswith('model, 0 N')]
    forces, drawn = (np.asarray(v, dtype=float) for v in line.get_data())
    k = int(np.argmin(abs(forces - 0.3)))
    shape = ScanModel(nominal).solve(0.0, 0.0, tip_force_n=(0.3, 0.0, 0.0))
    assert drawn[k] == pytest.approx(shape.tip_position_m[0] * 1e3, abs=0.01)
    assert summary['lateral_model_mm']['0']['nominal']['0.3'] == pytest.approx(drawn[k],
                                                                               abs=0.01)


def test_lateral_displacement_is_along_the_force():
    assert lateral_displacement_m(0.025, 0.0, 0.3) == pytest.approx(0.025)
    assert lateral_displacement_m(-0.025, 0.0, -0.3) == pytest.approx(0.025)
    assert lateral_displacement_m(0.012, 0.002, 0.1) == pytest.approx(0.010)
    # a model push toward -x gives the same displacement as toward +x when straight
    params = load_parameters()
    plus = model_lateral(params, 0.0, np.array([0.2]), 1.0)
    minus = model_lateral(params, 0.0, np.array([0.2]), -1.0)
    assert plus == pytest.approx(minus, rel=2e-3) and plus[0] > 0.01   # solve tolerance


def test_summary_counts_read_as_english(report):
    _, summary, _ = report
    assert steps_text(1) == '1 step' and steps_text(2) == '2 steps'
    assert steps_text(1, 'fitted step') == '1 fitted step'
    text = summary_markdown(summary)
    assert '1 steps' not in text and '1 step whose tension overshot' in text
    assert f"the {summary['tip_error']['fitted_steps']} fitted steps" in text
