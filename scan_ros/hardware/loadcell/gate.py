"""Which parsed frames become readings: the display's template and the cable's speed.

A format without a checksum cannot tell a damaged frame from a good one by itself: a
frame that lost its unit, two digits or its sign, or was cut short and padded, still
parses. Two rules, each a small class with its own tests, stop those frames:

:class:`TemplateLock`
    A display sends every frame in one layout (length, status words, sign position, field
    width, decimals, unit or none): :attr:`Frame.shape <.parsers.Frame.shape>`. A shape is
    *learned* once ``frames_to_learn`` frames in a row carry it; frames of any other shape
    are rejected. A few shapes are kept (a display whose field grows with the number, or
    one without a ``+`` sign, has several), so a real change of layout costs
    ``frames_to_learn`` frames once, a damaged frame is never taken.
:class:`JumpCheck`
    The tension can change between two frames only as fast as the servo can pull the
    cable: ``max_rate_n_s`` (servo speed × spool radius × cable stiffness) times the time
    between the frames, plus two counts of the display. A frame that jumps further from
    the last published reading waits for the next frame to confirm it (a real step,
    e.g. the cable slipping, costs one frame; a damaged frame is dropped). With
    ``confirm='changes'`` every new value waits for a second frame with the same value,
    which also catches a flipped bit that turned one digit into another (undetectable
    otherwise without a checksum), for displays that send each reading at least twice.

Overload frames skip the template (they have a layout of their own) but not the jump
check: overload is a jump to infinity, confirmed by a second overload frame.
"""

from __future__ import annotations

import math
from collections import OrderedDict

from scan_ros.hardware.loadcell.parsers import Frame

CONFIRM_MODES = ('jumps', 'changes')


class TemplateLock:
    """The frame shapes a display has been sending (see the module docstring)."""

    def __init__(self, frames_to_learn: int = 3, capacity: int = 6) -> None:
        if frames_to_learn < 1 or capacity < 1:
            raise ValueError('frames_to_learn and capacity must be at least 1')
        self.frames_to_learn = frames_to_learn
        self.capacity = capacity
        self._learned: OrderedDict[str, None] = OrderedDict()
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
        if shape in self._learned:
            self._learned.move_to_end(shape)
            self._run_shape, self._run = None, 0
            return True
        if shape == self._run_shape:
            self._run += 1
        else:
            self._run_shape, self._run = shape, 1
        if self._run < self.frames_to_learn:
            return False
        self._learned[shape] = None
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
    """Readings [N] that move no faster than the cable can (see the module docstring)."""

    def __init__(self, max_rate_n_s: float, confirm: str = 'jumps') -> None:
        if confirm not in CONFIRM_MODES:
            raise ValueError(f'unknown confirm mode {confirm!r} (one of '
                             f'{", ".join(CONFIRM_MODES)})')
        if not max_rate_n_s > 0:
            raise ValueError('max_rate_n_s must be positive')
        self.max_rate_n_s = float(max_rate_n_s)
        self.confirm = confirm
        self.reset()

    @property
    def has_reference(self) -> bool:
        """A reading was published since the start or the last :meth:`reset`."""
        return self._last is not None

    def reset(self) -> None:
        """No reference any more: the next reading needs a second one to confirm it."""
        self._last: tuple[float, float] | None = None      # published (force, time)
        self._pending: tuple[float, float] | None = None   # a jump waiting for a second
        self._previous: float | None = None                # the frame before ('changes')

    def bound_n(self, dt_s: float, resolution_n: float) -> float:
        """How far the tension can move in ``dt_s`` [N]."""
        return self.max_rate_n_s * max(0.0, dt_s) + 2.0 * resolution_n

    def check(self, force_n: float, t_s: float, resolution_n: float = 0.0) -> bool:
        """True when the reading ``force_n`` at ``t_s`` may be published."""
        if math.isnan(force_n):
            return False
        previous, self._previous = self._previous, force_n
        if self.confirm == 'changes':
            ok = previous is not None and _agree(force_n, previous, 0.5 * resolution_n)
        else:
            ok = self._last is not None and _agree(
                force_n, self._last[0], self.bound_n(t_s - self._last[1], resolution_n))
            pending = self._pending
            if not ok and pending is not None:
                ok = _agree(force_n, pending[0], self.bound_n(t_s - pending[1], resolution_n))
        if ok:
            self._last = (force_n, t_s)
            self._pending = None
        else:
            self._pending = (force_n, t_s)
        return ok


class ReadingGate:
    """Both rules for one channel; :meth:`offer` says whether a frame becomes a reading.

    Counts ``rejected`` (frames of a shape not learned, once a shape was) and ``held``
    (frames the jump check held back); ``reason`` says why the frame just offered was kept
    back ('' when it was not, or while the first layout and reading are being learned).
    """

    def __init__(self, frames_to_learn: int = 3, max_rate_n_s: float = 200.0,
                 confirm: str = 'jumps') -> None:
        self.template = TemplateLock(frames_to_learn)
        self.jumps = JumpCheck(max_rate_n_s, confirm)
        self.rejected = 0
        self.held = 0
        self.reason = ''

    def offer(self, frame: Frame, force_n: float, t_s: float, resolution_n: float) -> bool:
        """True when ``frame`` (its force ``force_n`` [N], at ``t_s``) is to be published."""
        self.reason = ''
        if not frame.overload:
            was_locked = self.template.locked
            if not self.template.check(frame.shape):
                if was_locked:
                    self.rejected += 1
                    self.reason = (f'frame layout {frame.shape!r} is not the display\'s '
                                   f'({" / ".join(repr(s) for s in self.template.learned)})')
                return False
        started = self.jumps.has_reference
        if self.jumps.check(force_n, t_s, resolution_n):
            return True
        if not started:
            return False          # the first reading after a start waits for a second
        self.held += 1
        self.reason = f'reading {force_n:.4g} N waits for a second frame to confirm it'
        return False

    def interrupt(self) -> None:
        """A malformed frame arrived."""
        self.template.interrupt()

    def reset(self) -> None:
        self.template.reset()
        self.jumps.reset()
