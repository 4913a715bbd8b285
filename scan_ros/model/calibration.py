"""Fit the model's Young's modulus, knot friction and cable radius to measurements.

The paper (Sec. III-B) identifies E and mu by minimising the total tip error over the
free-bending experiment with SQP (MATLAB fmincon). Here the same problem is a bounded
nonlinear least-squares fit (scipy.optimize.least_squares, trust-region reflective); each
evaluation solves the samples in order, each warm-started from the previous one.

Samples may mix the paper's two experiments: free bending (cable tensions) and the
stiffness test (a lateral tip force ``tip_force_x_n``, constant in direction, with or without
tension). Each sample measures one or more of

* the tip in the bending plane (``tip_x_m``, ``tip_z_m``: the camera's tracked tip);
* the bending angle (``bending_angle_rad``: e.g. the paper's 172 deg at 7 N);
* the tip displacement (``tip_displacement_m``) under a lateral tip force: how far the tip
  moved along the force (scan_base x, positive with the force) from where it is under the
  same tensions without it. This is the paper's stiffness-test figure (Sec. III-C, its "X
  displacement"; the report's ``lateral_displacement_m`` is the same definition).

Residuals share one scale, millimetres: tip and displacement errors as they are, an angle
error as the arc it sweeps along the flexible length (1 deg is 0.66 mm at 38 mm).

Samples carry the direction the cable was moving (``sliding`` +1 pulled, -1 released): the
knot friction changes sign between loading and unloading, which is what makes mu
identifiable. When a CSV has no such column it is inferred from the tension sequence.
A fit whose samples do not determine every fitted parameter (e.g. one bending angle for
both friction and radius) says which combination is left free (``CalibrationResult.free``).
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares

from scan_ros.model.manipulator import ScanModel, SolveError
from scan_ros.model.parameters import ManipulatorParameters


class CalibrationError(ValueError):
    """The samples cannot be read or the fit cannot be carried out (one-line message)."""


@dataclass
class Sample:
    """One measurement: the loads [N] and what was measured (None = not measured)."""

    tension_a_n: float
    tension_b_n: float
    tip_x_m: float | None                 # tip in the bending plane
    tip_z_m: float | None
    sliding: float = 1.0                  # +1 cables pulled, -1 released
    tip_force_x_n: float = 0.0            # lateral tip force (+x, constant direction)
    bending_angle_rad: float | None = None
    tip_displacement_m: float | None = None   # along the force, from the tip without it
    where: str = ''                       # for messages, e.g. 'data.csv line 4'
    # cable b's own direction where it differs from cable a's (a taut antagonist is paid
    # out while the agonist is pulled); None: as ``sliding``
    sliding_b: float | None = None

    @property
    def slide(self) -> float | tuple[float, float]:
        """The model's ``sliding`` argument: one direction, or one per cable."""
        return self.sliding if self.sliding_b is None else (self.sliding, self.sliding_b)

    @property
    def has_tip(self) -> bool:
        return self.tip_x_m is not None and self.tip_z_m is not None


# fitted parameter name -> (ManipulatorParameters field, factor SI -> fit units, CLI alias)
FIT_PARAMETERS = {
    'youngs_modulus': ('youngs_modulus_pa', 1e-9, 'modulus'),
    'friction': ('friction_coefficient', 1.0, 'friction'),
    'cable_radius': ('cable_radius_m', 1e3, 'radius'),
}
DEFAULT_BOUNDS = {'youngs_modulus': (10e9, 150e9), 'friction': (0.0, 0.5),
                  'cable_radius': (0.5e-3, 2.5e-3)}
FAILED_RESIDUAL_MM = 1e3       # a sample the model cannot solve with trial parameters


@dataclass
class CalibrationResult:
    youngs_modulus_pa: float
    friction_coefficient: float
    cable_radius_m: float
    tip_errors_m: np.ndarray                 # samples with a tip, after the fit
    initial_tip_errors_m: np.ndarray         # the same with the starting parameters
    evaluations: int
    success: bool
    message: str
    params: ManipulatorParameters = field(repr=False)
    angle_errors_rad: np.ndarray = field(default_factory=lambda: np.empty(0))
    displacement_errors_m: np.ndarray = field(default_factory=lambda: np.empty(0))
    predicted: np.ndarray = field(default_factory=lambda: np.empty((0, 5)))  # PREDICTED cols
    fitted: tuple[str, ...] = ('youngs_modulus', 'friction')
    free: tuple[str, ...] = ()     # fitted parameters the samples do not determine

    @property
    def mean_tip_error_m(self) -> float:
        return float(np.mean(self.tip_errors_m)) if self.tip_errors_m.size else math.nan

    @property
    def std_tip_error_m(self) -> float:
        return float(np.std(self.tip_errors_m)) if self.tip_errors_m.size else math.nan

    def summary(self) -> dict:
        """JSON-ready figures (None where a kind of sample is absent; never NaN)."""
        def stat(values: np.ndarray, how) -> float | None:
            return float(how(values)) if values.size else None

        return {
            'youngs_modulus_pa': self.youngs_modulus_pa,
            'friction_coefficient': self.friction_coefficient,
            'cable_radius_m': self.cable_radius_m,
            'fitted': list(self.fitted),
            'free': list(self.free),
            'mean_tip_error_m': stat(self.tip_errors_m, np.mean),
            'std_tip_error_m': stat(self.tip_errors_m, np.std),
            'max_tip_error_m': stat(self.tip_errors_m, np.max),
            'initial_mean_tip_error_m': stat(self.initial_tip_errors_m, np.mean),
            'max_angle_error_rad': stat(self.angle_errors_rad, np.max),
            'max_displacement_error_m': stat(self.displacement_errors_m, np.max),
            'samples': int(self.predicted.shape[0]),
            'predicted': [dict(zip(PREDICTED, (float(v) if math.isfinite(v) else None
                                               for v in row), strict=True))
                          for row in self.predicted],
            'evaluations': self.evaluations,
            'success': self.success,
        }


PREDICTED = ('tip_x_m', 'tip_z_m', 'bending_angle_rad', 'tip_displacement_m', 'peak_strain')


def paper_protocol(max_n: float = 4.0, step_n: float = 0.5, cycles: int = 3
                   ) -> list[tuple[float, float]]:
    """(tension, sliding) of the paper's free-bending protocol: 0 -> max -> 0, repeated."""
    if step_n <= 0 or max_n <= 0 or cycles < 1:
        raise CalibrationError('protocol needs a positive maximum, step and cycle count')
    steps = int(round(max_n / step_n))
    up = [(i * step_n, 1.0) for i in range(steps + 1)]
    down = [((steps - i) * step_n, -1.0) for i in range(1, steps + 1)]
    return (up + down) * cycles


def simulate_samples(model: ScanModel, protocol: list[tuple[float, float]],
                     noise_m: float = 0.0, seed: int = 0) -> list[Sample]:
    """Samples generated by ``model`` itself, with Gaussian tip noise (std ``noise_m``)."""
    rng = np.random.default_rng(seed)
    out = []
    shape = None
    for tension, sliding in protocol:
        shape = model.solve(tension, 0.0, sliding=sliding, initial=shape)
        tip = shape.tip_position_m
        out.append(Sample(tension, 0.0, float(tip[0] + rng.normal(0.0, noise_m)),
                          float(tip[2] + rng.normal(0.0, noise_m)), sliding))
    return out


def infer_sliding(tensions: list[float]) -> list[float]:
    """+1 where the tension rose since the previous sample, -1 where it fell."""
    out, current, last = [], 1.0, None
    for t in tensions:
        if last is not None and t != last:
            current = 1.0 if t > last else -1.0
        out.append(current)
        last = t
    return out


def predict_samples(params: ManipulatorParameters | ScanModel, samples: list[Sample]
                    ) -> np.ndarray:
    """(N, 5) predictions per sample (columns :data:`PREDICTED`), solved in order.

    Each solve is warm-started from the previous one; ``tip_displacement_m`` is the move along
    the tip force from the tip under the same tensions without it (solved once per case).
    """
    model = params if isinstance(params, ScanModel) else ScanModel(params)
    out = np.full((len(samples), len(PREDICTED)), np.nan)
    references: dict[tuple, np.ndarray] = {}
    shape = None
    for i, s in enumerate(samples):
        shape = model.solve(s.tension_a_n, s.tension_b_n, tip_force_n=(s.tip_force_x_n, 0, 0),
                            sliding=s.slide, initial=shape)
        tip = shape.tip_position_m[[0, 2]]
        out[i, :3] = tip[0], tip[1], shape.bending_angle_rad
        out[i, 4] = shape.max_peak_strain
        if s.tip_displacement_m is not None:
            key = (s.tension_a_n, s.tension_b_n, s.slide)
            if key not in references:
                references[key] = model.solve(s.tension_a_n, s.tension_b_n, sliding=s.slide,
                                              initial=shape).tip_position_m[[0, 2]]
            out[i, 3] = math.copysign(1.0, s.tip_force_x_n) * float(tip[0] - references[key][0])
    return out


def predict_tips(params: ManipulatorParameters, samples: list[Sample]) -> np.ndarray:
    """(N, 2) predicted tip (x, z) for each sample, solved in order with warm starts."""
    return predict_samples(params, samples)[:, :2]


def _residuals_mm(predicted: np.ndarray, samples: list[Sample], arc_m: float) -> np.ndarray:
    """Every measured quantity's error in mm (an angle as its arc along ``arc_m``)."""
    out = []
    for p, s in zip(predicted, samples, strict=True):
        if s.has_tip:
            out += [(p[0] - s.tip_x_m) * 1e3, (p[1] - s.tip_z_m) * 1e3]
        if s.bending_angle_rad is not None:
            out.append((p[2] - s.bending_angle_rad) * arc_m * 1e3)
        if s.tip_displacement_m is not None:
            out.append((p[3] - s.tip_displacement_m) * 1e3)
    return np.array(out)


def _errors(predicted: np.ndarray, samples: list[Sample]) -> tuple[np.ndarray, ...]:
    tip = [math.hypot(p[0] - s.tip_x_m, p[1] - s.tip_z_m)
           for p, s in zip(predicted, samples, strict=True) if s.has_tip]
    angle = [abs(p[2] - s.bending_angle_rad) for p, s in zip(predicted, samples, strict=True)
             if s.bending_angle_rad is not None]
    disp = [abs(p[3] - s.tip_displacement_m) for p, s in zip(predicted, samples, strict=True)
            if s.tip_displacement_m is not None]
    return np.array(tip), np.array(angle), np.array(disp)


def check_samples(samples: Sequence[Sample], params: ManipulatorParameters) -> None:
    """Refuse samples the manipulator cannot have produced (usually a unit mistake).

    A tip farther from the base's top than the flexible length (+10 % for the camera's
    calibration) is out of reach, e.g. millimetres written as metres; an angle beyond a full
    turn is degrees written as radians; a displacement beyond twice the flexible length
    cannot happen, nor one without a tip force; ``sliding`` is +1 or -1.
    """
    length = params.flexible_length_m
    reach = 1.1 * length
    for i, s in enumerate(samples):
        where = s.where or f'sample {i + 1}'
        if s.sliding not in (1.0, -1.0) or s.sliding_b not in (None, 1.0, -1.0):
            raise CalibrationError(f'{where}: sliding must be +1 (pulled) or -1 (released), '
                                   f'got {s.slide}')
        if s.has_tip:
            distance = math.hypot(s.tip_x_m, s.tip_z_m - params.base_height_m)
            if distance > reach:
                raise CalibrationError(
                    f'{where}: tip ({s.tip_x_m:g}, {s.tip_z_m:g}) m is {distance * 1e3:.4g} mm '
                    f'from the base, beyond the manipulator\'s reach of {length * 1e3:.1f} mm '
                    '(tips must be in metres)')
        if s.bending_angle_rad is not None and abs(s.bending_angle_rad) > 2 * math.pi:
            raise CalibrationError(f'{where}: bending_angle_rad = {s.bending_angle_rad:g} is '
                                   'beyond a full turn (angles must be in radians)')
        if s.tip_displacement_m is not None:
            if not abs(s.tip_displacement_m) <= 2 * reach:
                raise CalibrationError(
                    f'{where}: tip_displacement_m = {s.tip_displacement_m:g} is beyond '
                    f'{2 * length * 1e3:.0f} mm, what the manipulator can reach (metres?)')
            if s.tip_force_x_n == 0:
                raise CalibrationError(f'{where}: tip_displacement_m needs a lateral tip force '
                                       '(tip_force_x_n), it is measured along it')


def _fit_names(fit: Sequence[str], fit_radius: bool) -> tuple[str, ...]:
    names = list(dict.fromkeys(fit))
    if fit_radius and 'cable_radius' not in names:
        names.append('cable_radius')
    unknown = [n for n in names if n not in FIT_PARAMETERS]
    if unknown or not names:
        raise CalibrationError(f'cannot fit {", ".join(unknown) or "nothing"}: choose from '
                               f'{", ".join(FIT_PARAMETERS)}')
    return tuple(names)


def _free_directions(jac: np.ndarray, names: tuple[str, ...], span: np.ndarray
                     ) -> tuple[str, ...]:
    """Fitted parameters along a direction the residuals hardly change (not determined).

    The Jacobian per change of each parameter across its bounds (``span``) is compared by its
    singular values: a direction 1e-4 times less sensitive than the best one is free, and so
    are the parameters that make it up.
    """
    scaled = jac * span[None, :]
    if scaled.shape[0] < scaled.shape[1]:
        scaled = np.vstack([scaled, np.zeros((scaled.shape[1] - scaled.shape[0],
                                              scaled.shape[1]))])
    _, sv, vt = np.linalg.svd(scaled, full_matrices=False)
    if sv[0] == 0:
        return names
    free = set()
    for value, vector in zip(sv, vt, strict=True):
        if value < 1e-4 * sv[0]:
            free.update(n for n, c in zip(names, vector, strict=True) if abs(c) > 0.1)
    return tuple(n for n in names if n in free)


def calibrate(samples: list[Sample], params: ManipulatorParameters, fit_radius: bool = False,
              modulus_bounds_pa: tuple[float, float] = DEFAULT_BOUNDS['youngs_modulus'],
              friction_bounds: tuple[float, float] = DEFAULT_BOUNDS['friction'],
              radius_bounds_m: tuple[float, float] = DEFAULT_BOUNDS['cable_radius'],
              fit: Sequence[str] = ('youngs_modulus', 'friction')) -> CalibrationResult:
    """Bounded least-squares fit of the ``fit`` parameters (E, mu, r) to the samples.

    ``fit`` names from :data:`FIT_PARAMETERS`; ``fit_radius`` adds the cable radius.
    """
    names = _fit_names(fit, fit_radius)
    check_samples(samples, params)
    measured_count = sum(2 * s.has_tip + (s.bending_angle_rad is not None)
                         + (s.tip_displacement_m is not None) for s in samples)
    if len(samples) < 1 or measured_count < len(names):
        raise CalibrationError(f'fitting {len(names)} parameters needs at least as many '
                               f'measured values, got {measured_count}')
    bounds = {'youngs_modulus': modulus_bounds_pa, 'friction': friction_bounds,
              'cable_radius': radius_bounds_m}
    fields = [FIT_PARAMETERS[n][0] for n in names]
    factors = np.array([FIT_PARAMETERS[n][1] for n in names])
    lo = np.array([bounds[n][0] for n in names]) * factors
    hi = np.array([bounds[n][1] for n in names]) * factors
    x0 = np.clip([getattr(params, f) for f in fields] * factors, lo, hi)
    arc = params.flexible_length_m
    evaluations = 0

    def with_x(x: np.ndarray) -> ManipulatorParameters:
        return params.replace(**{f: float(v) / k
                                 for f, v, k in zip(fields, x, factors, strict=True)})

    def residuals(x: np.ndarray) -> np.ndarray:
        nonlocal evaluations
        evaluations += 1
        try:
            return _residuals_mm(predict_samples(with_x(x), samples), samples, arc)
        except SolveError:
            return np.full(measured_count, FAILED_RESIDUAL_MM)

    try:
        initial = predict_samples(params, samples)
    except SolveError as exc:
        raise CalibrationError(f'the starting parameters cannot solve a sample: {exc}') from None
    fit_result = least_squares(residuals, x0, bounds=(lo, hi), x_scale='jac', diff_step=1e-4,
                               xtol=1e-8, ftol=1e-10, max_nfev=200)
    best = with_x(fit_result.x)
    # the Jacobian at the result, each step toward the inside of the bounds (the solver's
    # own is not reliable at an active bound)
    base = residuals(fit_result.x)
    jac = np.empty((base.size, len(names)))
    for i in range(len(names)):
        step = 1e-3 * (hi[i] - lo[i])
        if fit_result.x[i] + step > hi[i]:
            step = -step
        x = fit_result.x.copy()
        x[i] += step
        jac[:, i] = (residuals(x) - base) / step
    predicted = predict_samples(best, samples)
    tip, angle, disp = _errors(predicted, samples)
    return CalibrationResult(
        youngs_modulus_pa=best.youngs_modulus_pa,
        friction_coefficient=best.friction_coefficient,
        cable_radius_m=best.cable_radius_m, tip_errors_m=tip,
        initial_tip_errors_m=_errors(initial, samples)[0], evaluations=evaluations,
        success=bool(fit_result.success), message=str(fit_result.message), params=best,
        angle_errors_rad=angle, displacement_errors_m=disp, predicted=predicted,
        fitted=names, free=_free_directions(jac, names, hi - lo))


INPUT_COLUMNS = ('tension_a_n', 'tension_b_n', 'tip_force_x_n', 'sliding')
MEASURED_COLUMNS = ('tip_x_m', 'tip_z_m', 'bending_angle_rad', 'tip_displacement_m')
SAMPLE_COLUMNS = ('tension_a_n', 'tension_b_n', 'tip_x_m', 'tip_z_m', 'sliding',
                  'tip_force_x_n', 'bending_angle_rad', 'tip_displacement_m')


def _number(text: str | None, column: str, where: str) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise CalibrationError(f'{where}: {column} is not a number ({text!r})') from None
    if not math.isfinite(value):
        raise CalibrationError(f'{where}: {column} is not a finite number ({text!r})')
    return value


def _sample_row(row: dict, header: list[str], where: str) -> dict:
    """The numbers of one CSV row; every input cell must hold one, measurements may be empty."""
    if None in row:
        raise CalibrationError(f'{where}: more cells than the header\'s {len(header)} columns')
    short = [k for k in header if row.get(k) is None]
    if short:
        raise CalibrationError(f'{where}: {len(header) - len(short)} cells, the header has '
                               f'{len(header)} (missing {", ".join(short)})')
    got: dict[str, float] = {}
    for column in header:
        text = row[column].strip()
        if column in INPUT_COLUMNS and not text:
            raise CalibrationError(f'{where}: {column} is empty')
        if text:
            got[column] = _number(text, column, where)
    if ('tip_x_m' in got) != ('tip_z_m' in got):
        missing = 'tip_z_m' if 'tip_x_m' in got else 'tip_x_m'
        raise CalibrationError(f'{where}: {missing} is empty (a tip needs both tip_x_m and '
                               'tip_z_m)')
    if not any(k in got for k in MEASURED_COLUMNS):
        raise CalibrationError(f'{where}: nothing measured (empty '
                               f'{", ".join(k for k in MEASURED_COLUMNS if k in header)})')
    if got['tension_a_n'] < 0 or got.get('tension_b_n', 0.0) < 0:
        raise CalibrationError(f'{where}: negative tension')
    return got


def read_samples_csv(path: str | os.PathLike) -> list[Sample]:
    """Samples from a CSV with a header (columns: :data:`SAMPLE_COLUMNS`).

    Required: ``tension_a_n`` and at least one measurement column (``tip_x_m`` with
    ``tip_z_m``, ``bending_angle_rad``, ``tip_displacement_m``). A row leaves empty the
    measurements it does not have; every other cell holds a finite number. Unknown columns
    are refused (a misspelt one would silently be ignored).
    """
    try:
        with open(path, newline='', encoding='utf-8') as stream:
            reader = csv.DictReader(stream)
            rows = list(reader)
            header = [h.strip() for h in (reader.fieldnames or [])]
    except FileNotFoundError:
        raise CalibrationError(f'{path}: no such file') from None
    except IsADirectoryError:
        raise CalibrationError(f'{path}: is a directory, not a CSV file') from None
    except UnicodeDecodeError as exc:
        raise CalibrationError(f'{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} '
                               f'at offset {exc.start})') from None
    except (OSError, csv.Error) as exc:
        raise CalibrationError(f'{path}: cannot read ({exc})') from None
    if not rows:
        raise CalibrationError(f'{path}: no samples')
    unknown = [h for h in header if h not in SAMPLE_COLUMNS]
    if unknown:
        raise CalibrationError(f'{path}: unknown column(s) {", ".join(unknown)} (known: '
                               f'{", ".join(SAMPLE_COLUMNS)})')
    if 'tension_a_n' not in header:
        raise CalibrationError(f'{path}: missing column tension_a_n')
    if ('tip_x_m' in header) != ('tip_z_m' in header):
        raise CalibrationError(f'{path}: missing column '
                               f'{"tip_z_m" if "tip_x_m" in header else "tip_x_m"}')
    if not any(k in header for k in MEASURED_COLUMNS):
        raise CalibrationError(f'{path}: nothing measured: give tip_x_m and tip_z_m, '
                               'bending_angle_rad or tip_displacement_m')
    values = []
    for line, row in enumerate(rows, start=2):
        row = {(k.strip() if isinstance(k, str) else k): v for k, v in row.items()}
        values.append(_sample_row(row, header, f'{path}: line {line}'))
    sliding = infer_sliding([v['tension_a_n'] - v.get('tension_b_n', 0.0) for v in values])
    return [Sample(v['tension_a_n'], v.get('tension_b_n', 0.0), v.get('tip_x_m'),
                   v.get('tip_z_m'), v.get('sliding', s), v.get('tip_force_x_n', 0.0),
                   v.get('bending_angle_rad'), v.get('tip_displacement_m'),
                   f'{path}: line {line}')
            for line, (v, s) in enumerate(zip(values, sliding, strict=True), start=2)]


def write_samples_csv(path: str | os.PathLike, samples: list[Sample]) -> None:
    """Write samples in the format :func:`read_samples_csv` reads (empty = not measured)."""
    def cell(value: float | None) -> str:
        return '' if value is None else repr(float(value))

    with open(path, 'w', newline='', encoding='utf-8') as stream:
        writer = csv.writer(stream)
        writer.writerow(SAMPLE_COLUMNS)
        for s in samples:
            writer.writerow([cell(s.tension_a_n), cell(s.tension_b_n), cell(s.tip_x_m),
                             cell(s.tip_z_m), cell(s.sliding), cell(s.tip_force_x_n),
                             cell(s.bending_angle_rad), cell(s.tip_displacement_m)])
