"""The safety rules of the servo cycle and the tension controller, one small pure function each.

Each rule has its own test in test/test_safety_rules.py. :class:`~.servo_loop.ServoLoop` and
:class:`~.tension_controller.TensionController` call them; nothing here keeps state.

Displacements are cable pulled in [m] or shaft angles [rad] (positive = more tension).
"""

from __future__ import annotations

import math
from collections.abc import Iterable


def over_ceiling(tension_n: float, limit_n: float) -> bool:
    """A reading over the tension ceiling: above ``limit_n`` or not a finite number.

    A display in overload reads +inf (or -inf for a negative overload: a cell wired the
    wrong way round, or crushed); NaN is no number at all. None of them says the cable is
    safe, so each counts as over the ceiling: back off, as for a reading above the limit.
    """
    return not math.isfinite(tension_n) or tension_n > limit_n


def blind_pull_limit(limit_rad: float | None, position_rad: float,
                     last_goal_rad: float) -> float:
    """The farthest goal allowed while a cable's tension is stale or missing.

    When the tension goes stale (``limit_rad`` None) the limit starts at the lesser of where
    the servo is and where it was last sent; from then on it only goes down, with every goal
    sent: a release lowers it for good, so the cable is never pulled back in without a fresh
    tension. (It follows the goals sent, not the positions read: a servo holding a loaded
    cable sits a few encoder counts short of its goal, and a limit that followed the reading
    would release the cable count by count.)
    """
    if limit_rad is None:
        return min(position_rad, last_goal_rad)
    return min(limit_rad, last_goal_rad)


def position_span_since(history: Iterable[tuple[float, float]], since_s: float
                        ) -> tuple[float, float]:
    """(lowest, highest) position the cable can have had from ``since_s`` until now.

    ``history`` holds (time, position) records, oldest first. The span runs from the last
    record at or before ``since_s`` (the cable was there, or moving away from there) to the
    newest; with no record that old, over every record.
    """
    records = list(history)
    if not records:
        raise ValueError('position_span_since: no position recorded')
    start = 0
    for i, (t, _) in enumerate(records):
        if t <= since_s:
            start = i
        else:
            break
    positions = [x for _, x in records[start:]]
    return min(positions), max(positions)


def pull_bound_m(lowest_position_m: float, tension_n: float, setpoint_n: float,
                 stiffness_n_per_m: float, overshoot_n: float) -> float:
    """The farthest pulling goal one tension reading allows.

    The reading ``tension_n`` was taken with the cable at ``lowest_position_m`` or beyond
    (see :func:`position_span_since`). A cable no stiffer than ``stiffness_n_per_m`` reaches
    at most ``setpoint_n + overshoot_n`` at the returned goal, so however late the next cycle
    comes, a servo that arrives at this goal cannot overshoot by more than ``overshoot_n``.
    """
    room_n = max(0.0, setpoint_n + overshoot_n - tension_n)
    return lowest_position_m + room_n / stiffness_n_per_m


def release_bound_m(highest_position_m: float, tension_n: float, setpoint_n: float,
                    stiffness_n_per_m: float, overshoot_n: float) -> float:
    """The farthest releasing goal one reading allows (the mirror of :func:`pull_bound_m`):
    at the returned goal the tension falls at most ``overshoot_n`` below the setpoint."""
    room_n = max(0.0, tension_n - setpoint_n + overshoot_n)
    return highest_position_m - room_n / stiffness_n_per_m
