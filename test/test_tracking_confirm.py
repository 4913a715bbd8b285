"""A markerless profile walk's tip is published only when it is confirmed
(BackboneTracker._tip_confirmed): on the tube's axis by two cross profiles with the walk's
own evidence strong enough, or reached by both profile walks. Walks are replaced here by
fixed traces, made from a real walk's points and bent the ways a walk goes wrong; the
whole-curve fit (the last stage, test_curve_search.py) is switched off: on these clean
frames it would find the tube the fixed traces miss."""

from __future__ import annotations

import numpy as np
from camera_scenes import setup

from scan_ros.hardware.camera.render import ArcShape
from scan_ros.tracking.tracer import Trace


class _Fixed:
    """A walk that always returns the same trace."""

    def __init__(self, trace: Trace) -> None:
        self._trace = trace

    def trace(self, image, base_px, direction_px) -> Trace:
        return self._trace


def _scene(deg: float = 90.0):
    renderer, tracker = setup('none', 640, 480, tracker={'whole_curve_fit': False})
    shape = ArcShape(np.radians(deg))
    image = renderer.render(shape, 0)
    trace = tracker.tracer.trace(image, tracker.base_px, tracker.direction_px)
    return tracker, shape, image, trace


def _normals(pts: np.ndarray) -> np.ndarray:
    tangent = np.gradient(pts, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1)[:, None]
    return np.column_stack([-tangent[:, 1], tangent[:, 0]])


def _drifted(tracker, trace: Trace, share: float, sign: float = 1.0) -> Trace:
    """The walk's last points moved sideways by up to ``share`` of the diameter (a walk
    that left the tube sideways at the tip, along a rim or a highlight)."""
    pts = trace.points_px.copy()
    n = len(pts)
    start = int(0.85 * n)
    ramp = np.clip((np.arange(n) - start) / (n - 1 - start), 0.0, 1.0)
    pts += (sign * share * tracker.tracer.p.diameter_px * ramp ** 2)[:, None] * _normals(pts)
    return Trace(pts, trace.measured, trace.kinds, stop=trace.stop, contrasts=trace.contrasts)


def _coasted(trace: Trace, points: int) -> Trace:
    """The walk with ``points`` points in its middle not seen (coasted over a stretch: a
    crossing cable, glare), a little less than ``max_gap_m`` in all."""
    measured = trace.measured.copy()
    start = len(measured) // 2 - points // 2
    measured[start:start + points] = False
    return Trace(trace.points_px, measured, trace.kinds, stop=trace.stop,
                 contrasts=trace.contrasts)


def _err(res, shape) -> float:
    return float(np.linalg.norm(res.tip_m - shape.tip_position_m))


def test_a_clean_walk_confirms_its_own_tip():
    tracker, shape, image, trace = _scene()
    res = tracker._from_trace(image, trace)
    assert res.ok and res.extra['tip_on_axis'] and tracker._tip_confirmed(res)
    assert _err(tracker.measure(image), shape) < 0.2e-3


def test_a_tip_off_the_axis_needs_the_second_walk():
    """The first walk's curve leaves the tube sideways at the tip but passes the end
    check: without the rule it is published; with it, the second walk's tip (on the axis)
    is taken, and when the second walk reaches somewhere else too, the frame is lost."""
    tracker, shape, image, trace = _scene()
    off = _drifted(tracker, trace, 0.6)
    alone = tracker._from_trace(image, off)
    assert alone.ok, alone.reason                    # the other checks pass it
    assert not alone.extra['tip_on_axis'] and not tracker._tip_confirmed(alone)
    second = tracker.walks[1].trace(image, tracker.base_px, tracker.direction_px)
    tracker.walks = (_Fixed(off), _Fixed(second))
    res = tracker.measure(image)
    assert res.ok and _err(res, shape) < 0.2e-3     # the second walk's confirmed tip
    tracker.walks = (_Fixed(off), _Fixed(_drifted(tracker, trace, 0.6, -1.0)))
    tracker.arc_walks = ()
    res = tracker.measure(image)
    assert not res.ok and res.tip_m is None
    assert res.reason.startswith("the tip is not confirmed: the two walks' tips are")


def test_two_walks_that_agree_confirm_a_tip_the_profiles_do_not():
    tracker, _, image, trace = _scene()
    off = _drifted(tracker, trace, 0.45)
    alone = tracker._from_trace(image, off)
    assert alone.ok and not alone.extra['tip_on_axis']
    tracker.arc_walks = ()
    tracker.walks = (_Fixed(off), _Fixed(_drifted(tracker, trace, 0.45 * 1.1)))
    res = tracker.measure(image)
    assert res.ok and np.allclose(res.tip_m, alone.tip_m)


def test_a_walk_with_weak_evidence_needs_the_second_walk_even_on_the_axis():
    """A walk that saw little of the tube on the way (it coasted over most of what
    max_gap_m allows) may have followed something else to about where the tip is: its tip
    on the axis is not enough."""
    tracker, _, image, trace = _scene()
    weak = _coasted(trace, 8)
    res = tracker._from_trace(image, weak)
    assert res.ok and res.extra['tip_on_axis'], res.reason
    assert res.factors['seen'] < tracker.CONFIRM_CONFIDENCE
    assert not tracker._tip_confirmed(res)
    tracker.walks = (_Fixed(weak), _Fixed(_drifted(tracker, trace, 0.6, -1.0)))
    tracker.arc_walks = ()
    lost = tracker.measure(image)
    assert not lost.ok and lost.reason.startswith('the tip is not confirmed')
    tracker.walks = (_Fixed(weak), _Fixed(weak))
    assert tracker.measure(image).ok


def test_a_square_end_face_confirms_a_tip_the_cross_profiles_miss(monkeypatch):
    """Glare or a painted dot can hide the cross profiles' pairs of edges at the tip; the
    end check's lines along the tube (at 0 and +-0.3 diameters) then confirm the tip when
    they all see the end face at the same place: on the tube across its width, with the
    curve's direction along its axis. A curve leaving the tube sideways does not."""
    tracker, _, image, trace = _scene()
    monkeypatch.setattr(tracker, '_lateral_at_tip', lambda *args, **kw: None)
    res = tracker._from_trace(image, trace)
    assert res.ok and not res.extra['tip_on_axis']
    ends = res.extra['end_lines_m']
    assert max(ends) - min(ends) <= tracker.END_SQUARE * tracker.cfg.manipulator_diameter_m
    assert tracker._tip_confirmed(res)
    off = tracker._from_trace(image, _drifted(tracker, trace, 0.45))
    assert off.ok and not tracker._tip_confirmed(off)


def test_a_walk_of_middling_evidence_needs_both_the_axis_and_a_square_end():
    """Between CONFIRM_CONFIDENCE and CONFIRM_STRONG the walk's tip needs both witnesses
    at the tip (a walk diverted along a crossing rod to the rod's own square-cut end finds
    a tube-wide pair on its axis there, but meets the end at an angle)."""
    tracker, _, image, trace = _scene()
    middling = tracker._from_trace(image, _coasted(trace, 6))
    assert middling.ok and middling.extra['tip_on_axis'], middling.reason
    assert tracker.CONFIRM_CONFIDENCE <= middling.factors['seen'] < tracker.CONFIRM_STRONG
    strong = tracker._from_trace(image, trace)
    assert tracker._tip_confirmed(middling) and tracker._tip_confirmed(strong)
    tracker.END_SQUARE = -1.0           # no end face counts as square
    assert not tracker._tip_confirmed(middling)
    assert tracker._tip_confirmed(strong)


def test_an_arc_walk_reaching_the_same_place_confirms_a_tip():
    """The second profile walk loses the tube; an arc walk whose checked tip is not on the
    axis by itself but lies where the first walk's is confirms it (two walks of different
    kinds reaching the same tip); one that lies elsewhere does not."""
    tracker, _, image, trace = _scene()
    off = _drifted(tracker, trace, 0.45)
    alone = tracker._from_trace(image, off)
    assert alone.ok and not tracker._tip_confirmed(alone)
    short = Trace(trace.points_px[:6], trace.measured[:6], trace.kinds[:6], stop='lost')
    assert not tracker._from_trace(image, short).ok
    tracker.walks = (_Fixed(off), _Fixed(short))
    tracker.arc_walks = (_Fixed(_drifted(tracker, trace, 0.45 * 1.1)),)
    res = tracker.measure(image)
    assert res.ok and np.allclose(res.tip_m, alone.tip_m)
    tracker.arc_walks = (_Fixed(_drifted(tracker, trace, 0.6, -1.0)),)
    res = tracker.measure(image)
    assert not res.ok and res.reason.startswith('the tip is not confirmed')


def test_an_arc_tip_whose_end_lines_disagree_is_not_taken(monkeypatch):
    """An arc walk's tip must be on the axis and its end face seen nearly square: the end
    check's lines along the tube ending ARC_END_SPREAD diameters or more apart say the curve
    crosses something that ends (a dot, a mat's grid line) rather than the tube's end face."""
    tracker, shape, image, trace = _scene()
    short = Trace(trace.points_px[:6], trace.measured[:6], trace.kinds[:6], stop='lost')
    tracker.walks = (_Fixed(short), _Fixed(short))
    res = tracker.measure(image)
    assert res.ok and _err(res, shape) < 0.2e-3          # an arc walk's tip
    d = tracker.cfg.manipulator_diameter_m
    measured = tracker._from_trace

    def spread_ends(image, trace, confirm_tip=False):
        res = measured(image, trace, confirm_tip)
        if res.ok:
            res.extra['end_lines_m'] = [0.0, 0.3 * d, -0.3 * d]
        return res

    monkeypatch.setattr(tracker, '_from_trace', spread_ends)
    res = tracker.measure(image)
    assert not res.ok and res.tip_m is None
