"""Which parsed frames become readings: the display's template and the cable's speed.

A format without a checksum cannot tell a damaged frame from a good one by itself: a
frame that lost its unit, two digits or its sign, or was cut short and padded, still
parses. Two rules, each a small class with its own tests, stop those frames:

:class:`TemplateLock`
    A display sends every frame in one layout (length, status words, sign position, field
    width, decimals, unit or none): :attr:`Frame.shape <.parsers.Frame.shape>`. A shape is
    *learned* once ``frames_to_learn`` frames in a row carry it; frames of any other shape
    are rejected. A few shapes are kept (a display whose field grows with the number, or
    one without a ``+`` sign, has several) and forgotten when they stop coming, so a real
    change of layout costs ``frames_to_learn`` frames, a damaged frame is never taken.
:class:`JumpCheck`
    The tension can change between two frames only as fast as the servo can pull the
    cable: ``max_rate_n_s`` (servo speed × spool radius × cable stiffness) times the time
    between the frames, plus two counts of the display. A frame is published when it
    agrees with the frame before it; after one that does not, two frames in a row must
    agree again (a real step, e.g. the cable slipping, costs two frames; a damaged frame,
    or one damaged the same way twice, is dropped). With ``confirm='changes'`` only a
    value that came twice in a row is a candidate, which also catches a flipped bit that
    turned one digit into another (undetectable otherwise without a checksum), for
    displays that send each reading at least twice.

:class:`ReadingGate` applies both per channel and counts what it kept back. Overload
frames skip the template (they have a layout of their own) but not the jump check:
overload is a jump to infinity, confirmed by a second overload frame. More than one lost
frame in a row (malformed or rejected) restarts the confirmation: across a gap the jump
bound proves little.
"""

from __future__ import annotations

import math
from collections import OrderedDict

from scan_ros.hardware.loadcell.parsers import Frame
from scan_ros.hardware.loadcell.units import NEWTONS_PER_UNIT, to_newtons

CONFIRM_MODES = ('jumps', 'changes')


def frame_force(frame: Frame, default_unit: str) -> tuple[float, float]:
    """The frame's force [N] (±inf for overload) and one count of the display [N] (0 where
    the format does not say); ``default_unit`` when the frame names no unit."""
    unit = frame.unit or default_unit
    if frame.overload:
        return frame.value, 0.0
    count = 0.0 if frame.decimals is None else NEWTONS_PER_UNIT[unit] * 10.0 ** -frame.decimals
    return to_newtons(frame.value, unit), count


class WireClock:
    """When frames were complete on the wire: frames read together (a USB adapter hands
    over several at once) were still sent one after the other, ``char_s`` per byte."""

    def __init__(self, char_s: float) -> None:
        self.char_s = char_s
        self._last = -math.inf

    def stamp(self, frame_size: int, now_s: float) -> float:
        self._last = max(now_s, self._last + frame_size * self.char_s)
        return self._last

    def reset(self) -> None:
        self._last = -math.inf


class TemplateLock:
    """The frame shapes a display has been sending (see the module docstring).

    A learned shape that has not come for ``forget_after`` frames (default: ten times
    ``frames_to_learn``) is forgotten: a display whose field grew a digit long ago no
    longer vouches for the narrower layout a lost digit would give. When every shape is
    forgotten, the lock learns again from scratch.
    """

    def __init__(self, frames_to_learn: int = 10, capacity: int = 6,
                 forget_after: int | None = None) -> None:
        if frames_to_learn < 1 or capacity < 1:
            raise ValueError('frames_to_learn and capacity must be at least 1')
        self.frames_to_learn = frames_to_learn
        self.capacity = capacity
        self.forget_after = forget_after or 10 * frames_to_learn
        self._learned: OrderedDict[str, int] = OrderedDict()    # shape -> frame last seen
        self._frames = 0
        self._run_shape: str | None = None
        self._run = 0

    @property
    def learned(self) -> list[str]:
        """Learned shapes, least recently seen first."""
        return list(self._learned)

    @property
    def locked(self) -> bool:
        return bool(self._learned)

    @property
    def run(self) -> int:
        """Frames in a row of the shape being learned now."""
        return self._run

    def check(self, shape: str) -> bool:
        """True when a frame of ``shape`` may be used (learned now or before)."""
        self._frames += 1
        while self._learned:
            oldest, seen = next(iter(self._learned.items()))
            if self._frames - seen <= self.forget_after:
                break
            del self._learned[oldest]
        if shape in self._learned:
            self._learned[shape] = self._frames
            self._learned.move_to_end(shape)
            self._run_shape, self._run = None, 0
            return True
        if shape == self._run_shape:
            self._run += 1
        else:
            self._run_shape, self._run = shape, 1
        if self._run < self.frames_to_learn:
            return False
        self._learned[shape] = self._frames
        if len(self._learned) > self.capacity:
            self._learned.popitem(last=False)
        self._run_shape, self._run = None, 0
        return True

    def interrupt(self) -> None:
        """A malformed frame: a shape being learned must start its run again."""
        self._run_shape, self._run = None, 0

    def reset(self) -> None:
        """Forget everything (another display may be behind the port now)."""
        self._learned.clear()
        self.interrupt()


def _agree(a: float, b: float, bound: float) -> bool:
    """Two readings [N] within ``bound`` of each other (overloads agree by sign)."""
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= bound


class JumpCheck:
    """Readings [N] that move no faster than the cable can (see the module docstring).

    A frame *agrees* with the one before it when it lies within what the cable can move
    in the time between them. While frames agree, each is published as it comes. A frame
    that does not agree is held, and after it publishing resumes only once ``after_jump``
    frames in a row have agreed (two by default: a real step costs two frames, while a
    damaged frame is never published, nor is one damaged the same way twice in a row).
    An overload needs one second overload frame.

    With ``confirm='changes'`` only a value that came twice in a row (equal within half
    a count) is a candidate at all, and the same rule applies to those values, with one
    agreeing value enough after a jump.
    """

    def __init__(self, max_rate_n_s: float, confirm: str = 'jumps',
                 after_jump: int = 2) -> None:
        if confirm not in CONFIRM_MODES:
            raise ValueError(f'unknown confirm mode {confirm!r} (one of '
                             f'{", ".join(CONFIRM_MODES)})')
        if not max_rate_n_s > 0:
            raise ValueError('max_rate_n_s must be positive')
        self.max_rate_n_s = float(max_rate_n_s)
        self.confirm = confirm
        self.after_jump = 1 if confirm == 'changes' else max(1, after_jump)
        self.reset()

    @property
    def has_reference(self) -> bool:
        """A reading was published since the start or the last :meth:`reset`."""
        return self._published

    def reset(self) -> None:
        """No reference any more: the next reading needs others to confirm it."""
        self._previous: tuple[float, float] | None = None     # the last frame (force, time)
        self._reference: tuple[float, float] | None = None    # the last candidate
        self._published = False
        self.restart()

    def restart(self) -> None:
        """Frames were lost since the last one: publish again only after ``after_jump``
        candidates in a row agree (over a gap the jump bound proves little)."""
        self._streak = 0          # candidates in a row that agreed, since one did not
        self._steady = False      # the last candidate was published

    def bound_n(self, dt_s: float, resolution_n: float) -> float:
        """How far the tension can move in ``dt_s`` [N]."""
        return self.max_rate_n_s * max(0.0, dt_s) + 2.0 * resolution_n

    def check(self, force_n: float, t_s: float, resolution_n: float = 0.0) -> bool:
        """True when the reading ``force_n`` at ``t_s`` may be published."""
        if math.isnan(force_n):
            return False
        if self.confirm == 'changes':
            previous, self._previous = self._previous, (force_n, t_s)
            if previous is None or not _agree(force_n, previous[0], 0.5 * resolution_n):
                return False
        reference, self._reference = self._reference, (force_n, t_s)
        agrees = reference is not None and _agree(
            force_n, reference[0], self.bound_n(t_s - reference[1], resolution_n))
        if not agrees:
            self.restart()
            return False
        self._streak += 1
        # overload confirmed by a second overload frame is published at once: a false
        # overload stops a pull, a late one lets it go on
        self._steady = self._steady or self._streak >= self.after_jump or math.isinf(force_n)
        self._published = self._published or self._steady
        return self._steady


class ReadingGate:
    """Both rules for one channel; :meth:`offer` says whether a frame becomes a reading.

    Counts ``rejected`` (frames of a shape not learned, once a shape was) and ``held``
    (frames the jump check held back); ``reason`` says why the frame just offered was kept
    back ('' when it was not, or while the first layout and reading are being learned).
    """

    def __init__(self, frames_to_learn: int = 10, max_rate_n_s: float = 50.0,
                 confirm: str = 'jumps') -> None:
        self.template = TemplateLock(frames_to_learn)
        self.jumps = JumpCheck(max_rate_n_s, confirm)
        self.rejected = 0
        self.held = 0
        self.reason = ''
        self._lost = 0            # frames in a row that were malformed or rejected

    def offer(self, frame: Frame, force_n: float, t_s: float, resolution_n: float) -> bool:
        """True when ``frame`` (its force ``force_n`` [N], at ``t_s``) is to be published."""
        self.reason = ''
        if not frame.overload:
            was_locked = self.template.locked
            if not self.template.check(frame.shape):
                self._lost += 1
                if was_locked:
                    self.rejected += 1
                    self.reason = (f'frame layout {frame.shape!r} is not the display\'s '
                                   f'({" / ".join(repr(s) for s in self.template.learned)})')
                return False
        if self._lost >= 2:       # more than one frame lost: confirm afresh
            self.jumps.restart()
        self._lost = 0
        started = self.jumps.has_reference
        if self.jumps.check(force_n, t_s, resolution_n):
            return True
        if not started:
            return False          # the first reading after a start waits for a second
        self.held += 1
        self.reason = (f'reading {force_n:.4g} N does not agree with the frame before it '
                       f'(a jump faster than max_rate_n_s): waits for a second frame')
        return False

    def interrupt(self) -> None:
        """A malformed frame arrived."""
        self.template.interrupt()
        self._lost += 1

    def reset(self) -> None:
        self.template.reset()
        self.jumps.reset()
        self._lost = 0
