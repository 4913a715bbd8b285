"""Quasi-static cable tensions of the simulated rig from the cables' pulled displacements.

Cable ``j`` is taut when its pulled displacement ``x_j`` exceeds the path shortening the
manipulator's shape already gives it; then its tension ``T_j`` satisfies

    g_j(T) = x_j - T_j / k_j - S_j(shape(T)) = 0,   S_j = straight_j - cable_length_j(shape),

with ``k_j`` the cable's axial stiffness. A slack cable has ``T_j = 0`` and ``g_j <= 0``.
The two tensions are solved together (projected Newton with a Broyden-updated compliance
matrix ``C = dS/dT`` that is kept between calls, so a small change of ``x`` usually costs one
model solve).

Friction makes the shape depend on the direction the cable slides (``sliding`` = +1 pulled,
-1 released). When the loaded cable reverses, the routing knots first stick: the shape stays
frozen and the tensions follow the cable stretch alone, until the tension reaches the other
branch (the model with the new sliding direction would give the frozen shape). This gives the
tension-displacement loop a continuous hysteresis instead of a jump at each reversal.

A failed model solve (``SolveError``) never propagates: the solver freezes the last good
shape (tension from the stretch alone, so pulling still raises the tension) and records the
error; it retries the model after a back-off of 1, 3, 7, then 15 calls, so a model that
keeps failing cannot stall the devices that ask the world.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

INITIAL_COMPLIANCE = np.diag([1e-3, 1e-3])   # dS/dT before any secant [m/N]


class _ModelFailedError(Exception):
    pass


@dataclass
class SolverStatus:
    """What the last tension solve did (for diagnostics and tests)."""

    model_solves: int = 0           # total calls of model.solve
    failures: int = 0               # SolveErrors and non-converged solves, total
    last_error: str = ''            # message of the most recent failure ('' once recovered)
    converged: bool = True          # the last solve met the tolerance
    residual_m: float = 0.0         # max |g| of the last solve
    stuck: bool = False             # knots sticking after a reversal
    sliding: int = 1                # friction direction of the loaded cable (+1 pulled)
    held: bool = False              # the last shape was kept because the model failed
    details: dict[str, Any] = field(default_factory=dict)


def _solve_error_types() -> tuple[type[BaseException], ...]:
    try:
        from scan_ros.model import SolveError
        return (SolveError,)
    except ImportError:  # the model package is not installed yet: only generic errors
        return ()


class CableSolver:
    """Tensions of two antagonistic cables on one manipulator model.

    ``model`` needs ``solve(tension_a_n, tension_b_n, tip_force_n, tip_moment_nm, sliding,
    initial)`` returning a Shape and ``straight_cable_lengths_m``. Not thread-safe (the rig
    holds its lock around every call).
    """

    def __init__(self, model: Any, stiffness_n_per_m: float, tolerance_m: float = 1e-7,
                 resolve_threshold_m: float = 5e-8, reversal_threshold_m: float = 1e-7,
                 max_iterations: int = 10, max_step_n: float = 2.0,
                 tip_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 tip_moment_nm: float = 0.0) -> None:
        self.model = model
        self.k = float(stiffness_n_per_m)
        self.tol = float(tolerance_m)
        self.resolve_threshold = float(resolve_threshold_m)
        self.reversal_threshold = float(reversal_threshold_m)
        self.max_iterations = int(max_iterations)
        self.max_step_n = float(max_step_n)
        self.straight = np.asarray(model.straight_cable_lengths_m, dtype=float).reshape(2)
        self._errors = (*_solve_error_types(), ArithmeticError, ValueError,
                        np.linalg.LinAlgError)
        self.status = SolverStatus()
        self.tip_force = np.asarray(tip_force_n, dtype=float).reshape(3)
        self.tip_moment = float(tip_moment_nm)
        self.tensions = np.zeros(2)
        self._good_tensions = np.zeros(2)
        self.x = np.zeros(2)
        self._inputs_changed = True
        self._skip = 0                              # calls to hold before retrying the model
        self._backoff = 0
        self._compliance = INITIAL_COMPLIANCE.copy()  # dS/dT estimate [m/N], by Broyden
        self.sliding = 1                            # direction of the loaded cable's knots
        self._dominant = 0                          # the loaded cable
        self._direction = np.ones(2, dtype=int)     # per-cable motion direction (hysteretic)
        self._extreme = np.zeros(2)                 # farthest x in that direction
        self._frozen: np.ndarray | None = None      # S of the frozen shape while stuck
        self.shape = self._initial_shape()
        self.shortening = self._shortening(self.shape)

    # ----------------------------------------------------------------- inputs
    def set_tip_load(self, force_n: Any, moment_nm: float = 0.0) -> None:
        force = np.asarray(force_n, dtype=float).reshape(3)
        if not np.all(np.isfinite(force)) or not np.isfinite(moment_nm):
            raise ValueError('tip force and moment must be finite numbers')
        if np.any(force != self.tip_force) or moment_nm != self.tip_moment:
            self.tip_force = force
            self.tip_moment = float(moment_nm)
            self._inputs_changed = True
            self._frozen = None  # a new load moves the knots: no sticking through it

    # ----------------------------------------------------------------- solve
    def solve(self, x_m: Any) -> np.ndarray:
        """Tensions [N] of both cables for pulled displacements ``x_m`` (2,) [m]."""
        x = np.asarray(x_m, dtype=float).reshape(2)
        moved = np.max(np.abs(x - self.x))
        self._track_directions(x)
        if not self._inputs_changed and moved <= self.resolve_threshold \
                and self.status.converged:
            return self.tensions.copy()
        self.x = x
        self._inputs_changed = False
        if self._skip > 0:  # the model failed lately: hold for a few calls before retrying
            self._skip -= 1
            self.tensions = self._stretch_tensions(self.shortening)
            self._inputs_changed = True
            return self.tensions.copy()
        # the loaded cable's knots stick or slip; with both slack, the one nearer taut counts
        dominant = int(np.argmax(self.tensions)) if np.any(self.tensions > 0) else \
            int(np.argmax(x - self.shortening))
        self._dominant = dominant
        direction = int(self._direction[dominant])
        if self._frozen is None and direction != self.sliding:
            if self.tensions[dominant] > 0.0 and self.shape is not None:
                self._frozen = self.shortening.copy()   # reversal under load: knots stick
            else:
                self.sliding = direction
        if self._frozen is not None and self._stays_stuck(direction, dominant):
            return self.tensions.copy()
        self._frozen = None
        self.status.stuck = False
        self.sliding = direction
        self._slide()
        return self.tensions.copy()

    def _track_directions(self, x: np.ndarray) -> None:
        for j in range(2):
            d = self._direction[j]
            if d * (x[j] - self._extreme[j]) >= 0.0:
                self._extreme[j] = x[j]
            elif abs(x[j] - self._extreme[j]) > self.reversal_threshold:
                self._direction[j] = -d
                self._extreme[j] = x[j]

    def _stretch_tensions(self, shortening: np.ndarray) -> np.ndarray:
        return np.maximum(0.0, self.k * (self.x - shortening))

    def _stays_stuck(self, direction: int, dominant: int) -> bool:
        """Tensions from the stretch on the frozen shape; False once the knots slip."""
        frozen = self._frozen
        assert frozen is not None
        trial = self._stretch_tensions(frozen)
        try:
            shape = self._model_solve(trial, direction, self.shape)
        except _ModelFailedError:
            self._hold(trial)
            return True
        s = self._shortening(shape)
        if direction * (s[dominant] - frozen[dominant]) >= 0.0:
            return False  # the new branch reaches the frozen shape: sliding resumes
        self.tensions = trial
        self.status.stuck = True
        self.status.sliding = self.sliding
        self.status.converged = True
        self.status.residual_m = 0.0
        return True

    def _slide(self) -> None:
        """Newton on the tensions; when it does not converge with the kept compliance
        estimate, once more from the initial estimate. A secant taken across a cable going
        slack or taut can leave the estimate orders of magnitude too compliant; its Newton
        steps are then too short to ever converge, and a cable pulled further stays at the
        tension it had (a simulated cable that pulls in millimetres without loading)."""
        if self._slide_from(self._good_tensions.copy() if self.status.held
                            else self.tensions.copy(), final=False):
            return
        self._compliance = INITIAL_COMPLIANCE.copy()
        self._slide_from(self._good_tensions.copy(), final=True)

    def _slide_from(self, t: np.ndarray, final: bool) -> bool:
        """One Newton run from ``t``; True when it ended (converged, held, or ``final``)."""
        shape, s = self.shape, self.shortening
        g = self._residual(t, s)
        fresh = False  # the shape at t comes from the model (not the previous step)
        for _ in range(self.max_iterations):
            if fresh and self._converged(t, g):
                self._accept(t, shape, s, g)
                return
            step = self._newton_step(t, g)
            for _attempt in range(3):  # backtrack toward t when the model fails
                t_new = np.maximum(0.0, t + step)
                try:
                    shape_new = self._model_solve(t_new, self.sliding, shape)
                    break
                except _ModelFailedError:
                    step = step * 0.5 if np.any(step) else step
            else:
                self._hold(self._stretch_tensions(self.shortening))
                return True
            s_new = self._shortening(shape_new)
            self._broyden(t_new - t, s_new - s)
            t, shape, s = t_new, shape_new, s_new
            g = self._residual(t, s)
            fresh = True
        if fresh and self._converged(t, g):
            self._accept(t, shape, s, g)
            return True
        if not final:
            return False
        self.status.failures += 1
        self.status.last_error = ('tension solve did not converge '
                                  f'(residual {np.max(np.abs(g)):.2e} m)')
        self._accept(t, shape, s, g, converged=False)
        return True

    # ----------------------------------------------------------------- pieces
    def _residual(self, t: np.ndarray, shortening: np.ndarray) -> np.ndarray:
        return self.x - t / self.k - shortening

    def _converged(self, t: np.ndarray, g: np.ndarray) -> bool:
        taut_ok = (t > 0.0) & (np.abs(g) <= self.tol)
        slack_ok = (t == 0.0) & (g <= self.tol)
        return bool(np.all(taut_ok | slack_ok))

    def _newton_step(self, t: np.ndarray, g: np.ndarray) -> np.ndarray:
        """Step on the cables that are taut or must become taut (g > 0)."""
        free = (t > 0.0) | (g > self.tol)
        step = np.zeros(2)
        if not np.any(free):
            return step
        jac = -np.eye(2) / self.k - self._compliance  # dg/dT
        idx = np.flatnonzero(free)
        sub = jac[np.ix_(idx, idx)]
        try:
            step[idx] = -np.linalg.solve(sub, g[idx])
        except np.linalg.LinAlgError:
            step[idx] = g[idx] / (1.0 / self.k + np.diag(self._compliance)[idx])
        norm = np.max(np.abs(step))
        if norm > self.max_step_n:
            step *= self.max_step_n / norm
        return step

    def _broyden(self, dt: np.ndarray, ds: np.ndarray) -> None:
        denom = float(dt @ dt)
        if denom < 1e-18:
            return
        c = self._compliance + np.outer(ds - self._compliance @ dt, dt) / denom
        # The manipulator is a stable structure: its cable-space compliance stays positive
        # on the diagonal. A noisy secant must not flip the Newton direction.
        for j in range(2):
            c[j, j] = min(max(c[j, j], 1e-6), 1.0)
        if np.all(np.isfinite(c)):
            self._compliance = c

    def _accept(self, t: np.ndarray, shape: Any, s: np.ndarray, g: np.ndarray,
                converged: bool = True) -> None:
        self.tensions = t
        self._good_tensions = t.copy()
        self.shape = shape
        self.shortening = s
        self.status.converged = converged
        self.status.residual_m = float(np.max(np.abs(g)))
        self.status.held = False
        self.status.sliding = self.sliding
        self._backoff = 0
        if converged:
            self.status.last_error = ''

    def _hold(self, tensions: np.ndarray) -> None:
        """The model failed: keep the last good shape, tensions from the stretch alone."""
        self.tensions = tensions
        self.status.held = True
        self.status.converged = False
        self.status.residual_m = 0.0
        self._inputs_changed = True  # retry the model, after a back-off of calls
        self._backoff = min(2 * self._backoff + 1, 15)
        self._skip = self._backoff

    def _shortening(self, shape: Any) -> np.ndarray:
        return self.straight - np.asarray(shape.cable_lengths_m, dtype=float).reshape(2)

    def _model_solve(self, t: np.ndarray, sliding: int, initial: Any) -> Any:
        self.status.model_solves += 1
        try:
            # the loaded cable slides as the stick/slip logic says, the other as it moves
            slide = self._direction.astype(float)
            slide[self._dominant] = sliding
            shape = self.model.solve(tension_a_n=float(t[0]), tension_b_n=float(t[1]),
                                     tip_force_n=tuple(self.tip_force),
                                     tip_moment_nm=self.tip_moment, sliding=tuple(slide),
                                     initial=initial)
        except self._errors as exc:
            self.status.failures += 1
            self.status.last_error = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise _ModelFailedError() from exc
        if not np.all(np.isfinite(np.asarray(shape.cable_lengths_m, dtype=float))):
            self.status.failures += 1
            self.status.last_error = 'model returned non-finite cable lengths'
            raise _ModelFailedError()
        return shape

    def _initial_shape(self) -> Any:
        try:
            return self._model_solve(np.zeros(2), 1, None)
        except _ModelFailedError:
            raise RuntimeError(f'simulated rig: the model cannot solve the unloaded '
                               f'manipulator ({self.status.last_error})') from None
