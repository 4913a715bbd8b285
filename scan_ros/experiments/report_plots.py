"""The report's plots (matplotlib, Agg backend): what each shows is labelled on it.

Every model curve names the parameters it was drawn with (:class:`ModelLabel`: fitted or
nominal E and friction); every mean names the steps it was taken over and how many; each
loading and each unloading branch is drawn on its own, in step order, so a curve never
jumps from the top of one branch to the bottom of the next. Called by
:func:`scan_ros.experiments.report.make_report`, which does the numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from scan_ros import names

CABLE_A = names.CABLE_NAMES[0]
LOAD, UNLOAD = 'load', 'unload'
BRANCH_STYLE = {LOAD: ('o', 'tab:blue', 'loading'), UNLOAD: ('s', 'tab:orange', 'unloading')}
VISIBLY_DIFFERENT_M = 1e-4   # a second model curve closer than this to the first is not drawn
MM = 1e3


@dataclass(frozen=True)
class ModelLabel:
    """Which parameters a model curve was drawn with, for legends."""

    kind: str                   # 'fitted' or 'nominal'
    youngs_modulus_pa: float
    friction_coefficient: float

    def __str__(self) -> str:
        return (f'E = {self.youngs_modulus_pa / 1e9:.1f} GPa, '
                f'μ = {self.friction_coefficient:.3f} ({self.kind})')

    @property
    def short(self) -> str:
        return f'E = {self.youngs_modulus_pa / 1e9:.1f} GPa ({self.kind})'


def steps_text(n: int, what: str = 'step') -> str:
    """'1 step', '3 steps'."""
    return f'{n} {what}' if n == 1 else f'{n} {what}s'


def branches(rows: list[dict[str, Any]]) -> list[tuple[str, list[int]]]:
    """(direction, row indices) of each loading or unloading branch: consecutive rows of
    one run, cycle and direction, in step order."""
    out: list[tuple[str, list[int]]] = []
    key = None
    for i, r in enumerate(rows):
        k = (r.get('_run'), r.get('cycle'), r.get('direction'))
        if k != key:
            out.append((str(r.get('direction')), []))
            key = k
        out[-1][1].append(i)
    return out


def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    _pyplot().close(fig)


def placeholder(path: Path, text: str) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 2))
    ax.text(0.5, 0.5, text, ha='center', va='center')
    ax.axis('off')
    save(fig, path)


def _usable(row: dict[str, Any]) -> bool:
    return all(isinstance(row.get(k), (int, float)) and math.isfinite(row[k])
               for k in ('tip_x_m', 'tip_z_m'))


def _draw_branches(ax, rows, values: np.ndarray, label: str, style: str = '-',
                   color: str | None = None, x_values: np.ndarray | None = None,
                   lw: float = 1.2, zorder: int = 2) -> None:
    """One line per branch through ``values`` (N,) (against ``x_values`` or step order)."""
    labelled = set()
    for direction, idx in branches(rows):
        idx = [i for i in idx if math.isfinite(values[i])
               and (x_values is None or math.isfinite(x_values[i]))]
        if len(idx) < 2:
            continue
        name = BRANCH_STYLE.get(direction, ('', 'k', direction))[2]
        line_color = color or BRANCH_STYLE.get(direction, ('', 'k', ''))[1]
        ax.plot(x_values[idx] if x_values is not None else idx, values[idx], style,
                color=line_color, lw=lw, zorder=zorder,
                label=None if direction in labelled else f'{label}, {name}')
        labelled.add(direction)


def plot_tip_paths(path: Path, rows, tips_fit: np.ndarray, shapes_fit,
                   fitted: ModelLabel) -> None:
    """Measured tips, the model's tip path per branch and the backbones at whole newtons of
    the first loading branch (paper Fig. 8)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.6, 5.8))
    shown, model_done, tracked_done = set(), False, False
    for r, shape in zip(rows, shapes_fit, strict=True):
        t = round(float(r.get(f'setpoint_{CABLE_A}_n') or 0.0), 3)
        if shape is None or r.get('direction') != LOAD or t in shown or t != round(t):
            continue
        shown.add(t)
        ax.plot(shape[:, 0] * MM, shape[:, 2] * MM, color='0.6', lw=3.0, alpha=0.5,
                zorder=1, solid_capstyle='butt',
                label=None if model_done else f'model backbone, {fitted.short}')
        model_done = True
        backbone = r.get('backbone_m')
        if backbone:
            bb = np.asarray(backbone, dtype=float)
            ax.plot(bb[:, 0] * MM, bb[:, 2] * MM, color='tab:blue', lw=0.9, ls='--',
                    zorder=1.5, label=None if tracked_done else 'tracked backbone')
            tracked_done = True
    for direction, (marker, color, name) in BRANCH_STYLE.items():
        sel = [i for i, r in enumerate(rows) if _usable(r) and r.get('direction') == direction]
        if sel:
            ax.scatter([rows[i]['tip_x_m'] * MM for i in sel],
                       [rows[i]['tip_z_m'] * MM for i in sel], marker=marker,
                       facecolors='none', edgecolors=color, s=36, zorder=3,
                       label=f'tracked tip, {name}')
    # The tip path in the x-z plane hardly depends on E (a stiffer manipulator goes along
    # the same curve, less far per newton), so only the fitted model's is drawn; the nominal
    # model's shows in tip_error.png and loading_unloading.png.
    _draw_branches(ax, rows, tips_fit[:, 2] * MM, f'model tip, {fitted.short}',
                   x_values=tips_fit[:, 0] * MM)
    ax.set_xlabel('tip x [mm]')
    ax.set_ylabel('tip z [mm]')
    ax.set_title('Free bending: tracked and predicted tip and backbone (cf. paper Fig. 8)',
                 fontsize=10)
    ax.set_aspect('equal', adjustable='datalim')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    save(fig, path)


def _differs(a: np.ndarray, b: np.ndarray) -> bool:
    both = np.isfinite(a[:, 0]) & np.isfinite(b[:, 0])
    return bool(both.any()) and float(np.max(np.abs(a[both] - b[both]))) > VISIBLY_DIFFERENT_M


def plot_tip_error(path: Path, rows, errors_fit: np.ndarray, errors_nominal: np.ndarray,
                   fitted_mask: np.ndarray, fitted: ModelLabel, nominal: ModelLabel,
                   paper_mm: tuple[float, float]) -> None:
    """Tip error per step; the mean over all steps and over the fitted steps, each with its
    number of steps, beside the paper's figure."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9.6, 3.8))
    steps = np.array([r.get('step', i + 1) for i, r in enumerate(rows)])
    fitted_mask = np.asarray(fitted_mask, dtype=bool)
    ax.bar(steps[fitted_mask], errors_fit[fitted_mask] * MM, color='tab:red', alpha=0.8,
           label=f'{fitted.short}, step in the fit')
    if not fitted_mask.all():
        ax.bar(steps[~fitted_mask], errors_fit[~fitted_mask] * MM, color='none',
               edgecolor='tab:red', hatch='///', label=f'{fitted.short}, step left out')
    if _differs(errors_fit[:, None], errors_nominal[:, None]):
        ax.plot(steps, errors_nominal * MM, 'k.', ms=4, label=f'model, {nominal.short}')
    ok = np.isfinite(errors_fit)
    means = [('all', ok, '--')]
    if not fitted_mask.all():
        means.append(('fitted', ok & fitted_mask, '-.'))
    for what, sel, style in means:
        if sel.any():
            mean, std = float(np.mean(errors_fit[sel])), float(np.std(errors_fit[sel]))
            n = int(np.count_nonzero(sel))
            label = (f'mean of the {steps_text(n, "fitted step")}' if what == 'fitted'
                     else f'mean of all {steps_text(n)}')
            ax.axhline(mean * MM, color='tab:red', lw=1.2, ls=style,
                       label=f'{label}: {mean * MM:.2f} ± {std * MM:.2f} mm')
    ax.axhline(paper_mm[0], color='tab:green', lw=1.2, ls=':',
               label=f'paper (Sec. III-B): {paper_mm[0]:.2f} ± {paper_mm[1]:.2f} mm')
    ax.set_xlabel('step')
    ax.set_ylabel('tip error [mm]')
    ax.set_title('Tip error per step, bending plane (fitted model)', fontsize=10)
    ax.grid(True, axis='y', alpha=0.3)
    ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    save(fig, path)


def plot_loading_unloading(path: Path, rows, tension_n: np.ndarray, tips_fit: np.ndarray,
                           fitted_mask: np.ndarray, fitted: ModelLabel) -> None:
    """Tip x and z against the cable tension, loading and unloading apart (hysteresis),
    the steps left out of the fit marked."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.0))
    fitted_mask = np.asarray(fitted_mask, dtype=bool)
    for ax, k, name in ((axes[0], 0, 'x'), (axes[1], 2, 'z')):
        measured = np.array([r.get(f'tip_{name}_m') if _usable(r) else np.nan for r in rows],
                            dtype=float)
        for direction, (marker, color, label) in BRANCH_STYLE.items():
            sel = np.array([r.get('direction') == direction for r in rows], dtype=bool)
            if sel.any():
                ax.scatter(tension_n[sel], measured[sel] * MM, marker=marker,
                           facecolors='none', edgecolors=color, s=30,
                           label=f'tracked, {label}')
        _draw_branches(ax, rows, tips_fit[:, k] * MM, f'model, {fitted.short}',
                       x_values=tension_n, lw=1.0)
        out = ~fitted_mask & np.isfinite(measured)
        if out.any():
            ax.scatter(tension_n[out], measured[out] * MM, marker='x', color='k', s=28,
                       zorder=4, label=f'left out of the fit ({steps_text(int(out.sum()))})')
        ax.set_xlabel(f'tension {CABLE_A} [N]')
        ax.set_ylabel(f'tip {name} [mm]')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc='lower left' if name == 'z' else 'upper left')
    fig.suptitle('Loading against unloading (knot friction hysteresis)', fontsize=11)
    save(fig, path)


def plot_lateral(path: Path, forces_n: np.ndarray,
                 model: list[tuple[ModelLabel, dict[float, np.ndarray]]],
                 measured: dict[float, list[tuple[float, float]]],
                 paper: dict[float, dict[float, float]], definition: str) -> None:
    """Tip displacement against lateral force: the model (per parameter set and tension),
    the stiffness runs' measurements and the paper's figures, all with one definition."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7.8, 4.4))
    tensions = sorted({t for _, curves in model for t in curves} | set(measured) | set(paper))
    colors = ['tab:blue', 'tab:orange', 'tab:green', 'tab:purple', 'tab:brown']
    styles = ['-', '--', ':']
    for k, t in enumerate(tensions):
        color = colors[k % len(colors)]
        for j, (label, curves) in enumerate(model):
            if t in curves:
                ax.plot(forces_n, curves[t] * MM, styles[j % len(styles)], color=color, lw=1.1,
                        label=f'model, {t:g} N tension, {label.short}')
        if measured.get(t):
            f, d = zip(*sorted(measured[t]), strict=True)
            ax.plot(f, np.array(d) * MM, 'o', color=color, mfc='none',
                    label=f'measured, {t:g} N tension')
        if t in paper:
            pf, pd = zip(*paper[t].items(), strict=True)
            ax.plot(pf, pd, 'x', color=color, ms=8, mew=1.5, label=f'paper, {t:g} N tension')
    if not measured:
        ax.text(0.98, 0.03, 'no stiffness run in this report: model and paper values only',
                transform=ax.transAxes, fontsize=8, ha='right', va='bottom')
    ax.set_xlabel('lateral tip force [N]')
    ax.set_ylabel(f'tip displacement [mm]\n({definition})', fontsize=9)
    ax.set_title('Lateral force against tip displacement (cf. paper Fig. 9)', fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc='upper left', bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    save(fig, path)
