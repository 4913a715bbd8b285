"""The shape controller's safety rules, one small pure function each (no ROS).

Each returns ``None`` when the rule holds and a one-line reason when it does not; the
controller checks every setpoint against all of them just before it is sent, and sends
nothing (the previous setpoints stay) when one fails. Each rule has its own test
(test/test_shape_safety.py).

1. :func:`setpoint_problem`: a tension setpoint is a finite number in [0, limit): never at
   or above the tension limit (servo_node's ceiling backs the servo off there).
2. :func:`strain_problem`: the peak beam strain the model predicts for the setpoints does
   not exceed the strain limit.
3. :func:`goal_problem`: a goal outside the reachable set is refused with the bound it
   crosses (``'tension_limit'`` or ``'strain_limit'``), never clipped into the set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from scan_ros.model.inverse import UnreachableGoalError


def setpoint_problem(cable: str, tension_n: float, limit_n: float) -> str | None:
    """Rule 1: ``0 <= tension_n < limit_n`` and finite."""
    if not isinstance(tension_n, (int, float)) or not math.isfinite(tension_n):
        return f'{cable}: setpoint {tension_n!r} is not a finite number'
    if tension_n < 0.0:
        return f'{cable}: setpoint {tension_n:.4f} N is negative'
    if tension_n >= limit_n:
        return f'{cable}: setpoint {tension_n:.4f} N is at or above the {limit_n:g} N limit'
    return None


def strain_problem(predicted_strain: float, limit: float) -> str | None:
    """Rule 2: the predicted peak strain is known and at most ``limit``."""
    if not math.isfinite(predicted_strain):
        return 'the predicted strain is unknown'
    if predicted_strain > limit:
        return (f'predicted peak strain {predicted_strain:.4%} is above the '
                f'{limit:.2%} strain limit')
    return None


def goal_problem(error: UnreachableGoalError | None) -> tuple[str, str] | None:
    """Rule 3: (reason, message) of a refused goal, or None when it is reachable.

    The reachable set's check raises :class:`UnreachableGoalError`; this rule turns it
    into the refusal the controller reports (it keeps its previous goal, nothing clipped).
    """
    if error is None:
        return None
    return error.reason, str(error)


def check_setpoints(setpoints_n: Mapping[str, float], limit_n: float,
                    predicted_strain: float, strain_limit: float) -> str | None:
    """Rules 1 and 2 on everything about to be sent; the first problem, or None."""
    for cable, value in setpoints_n.items():
        problem = setpoint_problem(cable, value, limit_n)
        if problem:
            return problem
    return strain_problem(predicted_strain, strain_limit)
