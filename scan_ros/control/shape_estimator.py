"""Online estimate of Young's modulus and the knot friction for the shape controller.

The shape controller hands over one pair per rest on the loading branch: the tension that
holds the shape (the highest since the knots last slid back) and the still tracked tip.
The estimator keeps the last ``window`` samples and refits E and the friction to them with
the project's calibration (:func:`scan_ros.model.calibration.calibrate`, the least-squares
fit of the paper's identification), starting from the nominal parameters each time, so one
bad sample leaves the window again instead of steering the estimate for good.

E sets how much tension a bending angle needs; the friction also sets how the bending is
spread along the joints, so tips off the nominal curve tell the two apart (weakly at small
angles, where the curves of all frictions nearly coincide): until a sample is bent at least
``friction_min_rad`` (below it the load cells' noise alone moves a fitted friction by
half), or when the fit says the friction is not determined (``CalibrationResult.free``),
only E is fitted. A fit is used only if it
converged, its values lie inside the bounds (E within ``relative_bounds`` of the nominal,
the friction from 0 to the larger of 0.3 and three times the nominal; not on a bound) and
its tips match the samples to ``max_residual_m``, after dropping the worst samples (a shape
the knots held from an earlier, higher tension) while that is needed, or while the worst
is an outlier (over ``outlier_factor`` times the others' median and ``outlier_floor_m``),
and at least ``min_samples`` remain; otherwise the estimate stays as it was (see
:attr:`last_problem`).
Pure numpy/scipy; a fit and the new model's map take seconds of Python on a busy PC, so
the node runs :func:`refit_map` in a worker process.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from scan_ros.model import calibration
from scan_ros.model.parameters import ManipulatorParameters

# a refit this close to the present parameters is not worth a new map
UNCHANGED_E = 1e-3          # relative
UNCHANGED_MU = 5e-4         # absolute


@dataclass(frozen=True)
class PairSample:
    """One settled (tension, tracked tip) pair."""

    tension_a_n: float
    tension_b_n: float
    tip_x_m: float
    tip_z_m: float
    sliding: float              # +1: the agonist was pulled last (loading), -1 released
    angle_rad: float            # the bending angle it was held at (for the span check)


@dataclass(frozen=True)
class Estimate:
    youngs_modulus_pa: float
    friction_coefficient: float
    params: ManipulatorParameters
    samples: int
    mean_residual_m: float
    fitted: tuple[str, ...]


def _calibration_sample(pair: PairSample) -> calibration.Sample:
    """The pair as the calibration's sample: the agonist (the tauter cable) slides as
    ``pair.sliding`` says, the antagonist the other way, as in the controller's map (with a
    pretension the antagonist's own friction counts)."""
    a_pulls = pair.tension_a_n >= pair.tension_b_n
    slide_a = pair.sliding if a_pulls else -pair.sliding
    return calibration.Sample(pair.tension_a_n, pair.tension_b_n, pair.tip_x_m, pair.tip_z_m,
                              slide_a, sliding_b=-slide_a)


class ShapeEstimator:
    """Windowed refit of E and the friction (see the module docs)."""

    def __init__(self, nominal: ManipulatorParameters, window: int = 12, min_samples: int = 3,
                 min_span_rad: float = 0.5, relative_bounds: float = 0.5,
                 max_residual_m: float = 1e-4, outlier_factor: float = 4.0,
                 outlier_floor_m: float = 2e-5, friction_min_rad: float = 1.9) -> None:
        self.nominal = nominal
        self.samples: deque[PairSample] = deque(maxlen=max(1, int(window)))
        self.min_samples = max(1, int(min_samples))
        self.min_span_rad = float(min_span_rad)
        self.relative_bounds = float(relative_bounds)
        self.max_residual_m = float(max_residual_m)
        self.outlier_factor = float(outlier_factor)
        self.outlier_floor_m = float(outlier_floor_m)
        self.friction_min_rad = float(friction_min_rad)
        self.estimate: Estimate | None = None
        self.fits = 0
        self.last_problem = ''
        self._new = 0
        self.added = 0              # samples taken in all
        self.unchanged = 0          # fits in a row that left the estimate as it was
        self.settled_every = 3

    def add(self, sample: PairSample) -> bool:
        """Keep a sample; True when the window now supports a (new) fit."""
        values = (sample.tension_a_n, sample.tension_b_n, sample.tip_x_m, sample.tip_z_m,
                  sample.angle_rad)
        if not all(math.isfinite(v) for v in values) or sample.sliding not in (1.0, -1.0):
            self.last_problem = 'sample with a non-finite value refused'
            return False
        self.samples.append(sample)
        self._new += 1
        self.added += 1
        return self.ready()

    def ready(self) -> bool:
        """Enough samples, spread enough, and new ones since the last fit (one while the
        estimate is still moving, ``settled_every`` once two fits in a row left it)."""
        needed = 1 if self.unchanged < 2 else self.settled_every
        if self._new < needed or len(self.samples) < self.min_samples:
            return False
        angles = [s.angle_rad for s in self.samples]
        return max(angles) - min(angles) >= self.min_span_rad or \
            max(abs(a) for a in angles) >= self.min_span_rad

    def reset(self) -> None:
        self.samples.clear()
        self.estimate = None
        self._new = 0
        self.unchanged = 0
        self.last_problem = ''

    def fitted(self, changed: bool, added_before: int | None = None) -> None:
        """Note whether the last fit moved the parameters (a caller fitting elsewhere;
        ``added_before``: :attr:`added` when its window was taken, so samples that came
        during the fit still count as new)."""
        self._new = 0 if added_before is None else max(self.added - added_before, 0)
        self.unchanged = 0 if changed else self.unchanged + 1

    def fit(self, window: list[PairSample] | None = None) -> Estimate | None:
        """Refit to the window (or to ``window``, a copy taken by a caller that fits in
        another thread); the new estimate, or None (the estimate stays)."""
        self._new = 0
        pairs = list(self.samples if window is None else window)
        samples = [_calibration_sample(s) for s in pairs]
        friction = bool(pairs) and \
            max(abs(s.angle_rad) for s in pairs) >= self.friction_min_rad
        if len(samples) < self.min_samples:
            self.last_problem = f'{len(samples)} samples, {self.min_samples} needed'
            return None
        result, names, dropped = self._robust_fit(samples, friction)
        if result is None:
            return None
        return self._accept(result, names, len(samples) - dropped)

    def _robust_fit(self, samples: list, friction: bool = True
                    ) -> tuple[Any, tuple[str, ...], int]:
        """Fit; while the mean tip error is over ``max_residual_m``, drop the worst sample
        (a shape the knots held from an earlier, higher tension) and fit again, keeping at
        least ``min_samples``."""
        dropped = 0
        while True:
            result, names = self._fit(samples, friction)
            if result is None:
                return None, names, dropped
            errors = result.tip_errors_m
            if errors.size == 0 or len(samples) <= self.min_samples:
                return result, names, dropped
            worst = int(np.argmax(errors))
            rest = np.delete(errors, worst)
            outlier = errors[worst] > max(self.outlier_floor_m,
                                          self.outlier_factor * float(np.median(rest)))
            if float(np.mean(errors)) <= self.max_residual_m and not outlier:
                return result, names, dropped
            samples = samples[:worst] + samples[worst + 1:]
            dropped += 1

    def _bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """(E bounds, friction bounds): E within ``relative_bounds`` of the nominal value,
        the friction from 0 to the larger of 0.3 and three times the nominal."""
        value = self.nominal.youngs_modulus_pa
        lo, hi = calibration.DEFAULT_BOUNDS['youngs_modulus']
        k = self.relative_bounds
        return ((max(lo, value * (1.0 - k)), min(hi, value * (1.0 + k))),
                (0.0, max(0.3, 3.0 * self.nominal.friction_coefficient)))

    def _fit(self, samples: list, friction: bool = True) -> tuple[Any, tuple[str, ...]]:
        e_bounds, mu_bounds = self._bounds()
        names: tuple[str, ...] = ('youngs_modulus', 'friction')
        try:
            if not friction:
                names = ('youngs_modulus',)
                return calibration.calibrate(samples, self.nominal, modulus_bounds_pa=e_bounds,
                                             fit=names), names
            result = calibration.calibrate(samples, self.nominal, modulus_bounds_pa=e_bounds,
                                           friction_bounds=mu_bounds, fit=names)
            if 'friction' in result.free:
                names = ('youngs_modulus',)
                result = calibration.calibrate(samples, self.nominal,
                                               modulus_bounds_pa=e_bounds, fit=names)
        except calibration.CalibrationError as exc:
            self.last_problem = f'fit failed: {exc}'
            return None, names
        return result, names

    def _accept(self, result: Any, names: tuple[str, ...], used: int) -> Estimate | None:
        e_bounds, mu_bounds = self._bounds()
        self.fits += 1
        residual = float(np.mean(result.tip_errors_m)) if result.tip_errors_m.size else math.inf
        problem = ''
        if not result.success:
            problem = f'fit did not converge ({result.message})'
        elif residual > self.max_residual_m:
            problem = (f'fit leaves {residual * 1e3:.3f} mm mean tip error (over '
                       f'{self.max_residual_m * 1e3:.3f} mm)')
        else:
            for name, value, (lo, hi) in (
                    ('youngs_modulus', result.youngs_modulus_pa, e_bounds),
                    ('friction', result.friction_coefficient, mu_bounds)):
                if name in names and not lo < value < hi and value != 0.0:
                    problem = f'fitted {name} {value:.4g} is at a bound ({lo:.4g} .. {hi:.4g})'
        if problem:
            self.last_problem = problem
            return None
        self.last_problem = ''
        self.estimate = Estimate(result.youngs_modulus_pa, result.friction_coefficient,
                                 result.params, used, residual, names)
        return self.estimate


def refit_map(nominal: ManipulatorParameters, window: list[PairSample],
              current: ManipulatorParameters, tension_limit_n: float, pretension_n: float,
              step_n: float, min_samples: int = 3) -> tuple[Estimate | None, Any, str]:
    """One refit and, if it moved the parameters, the new model's ShapeMap.

    (estimate or None, map or None, problem): a module-level function of plain values, so
    a node can run it in a worker process (the fit and the map are seconds of Python that
    would otherwise hold the interpreter its control and device threads need).
    """
    from scan_ros.control.shape_map import ShapeMap
    from scan_ros.model import ScanModel

    estimator = ShapeEstimator(nominal, window=max(len(window), 1), min_samples=min_samples)
    estimate = estimator.fit(window)
    if estimate is None:
        return None, None, estimator.last_problem
    if abs(estimate.youngs_modulus_pa / current.youngs_modulus_pa - 1.0) < UNCHANGED_E and \
            abs(estimate.friction_coefficient - current.friction_coefficient) < UNCHANGED_MU:
        return estimate, None, ''
    shape_map = ShapeMap(ScanModel(estimate.params), tension_limit_n, pretension_n, step_n)
    return estimate, shape_map, ''
