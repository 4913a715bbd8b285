"""Which display format a captured byte stream is, and what a Modbus register pair holds.

Pure functions for ``tension_probe`` (no I/O). :func:`fit_stream` runs one format's parser
over the bytes that arrived and measures how well it fits: a format *fits* only with at
least :data:`MIN_CONSECUTIVE` frames in a row of one template (:class:`.gate.TemplateLock`,
the same shapes tension_node locks onto). :func:`register_layouts` lists the ways four
register bytes can be read as a number and says which one is plausible, or that it cannot
tell (an all-zero pair, say): never a guess.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from scan_ros.hardware.loadcell.parsers import (
    CONTINUOUS_FORMATS,
    WORD_ORDERS,
    Frame,
    FrameError,
    make_parser,
    reorder_words,
)

MIN_CONSECUTIVE = 5
# (format, checksum) pairs a stream is tried against
STREAM_CANDIDATES: tuple[tuple[str, str], ...] = (
    ('ascii_line', 'none'), ('ascii_line', 'xor_hex'),
    *((fmt, 'none') for fmt in CONTINUOUS_FORMATS if fmt != 'ascii_line'))
CHECKSUMMED = {('ascii_line', 'xor_hex'), ('xk3190_stx', 'none')}


@dataclass
class StreamFit:
    """How one format reads a captured stream."""

    format: str
    checksum: str
    frames: int = 0                # frames that parsed
    errors: int = 0                # malformed frames and checksum failures
    consecutive: int = 0           # longest run of frames in a row with one template
    template: str = ''             # the shape of that run
    decimals: int | None = None
    unit: str | None = None        # the unit in the frames, None when they name none
    stable_seen: set[bool] = field(default_factory=set)
    net_seen: set[bool] = field(default_factory=set)
    overload_seen: bool = False
    last_value: float | None = None    # display units; None if the last frame was overload
    repeats: float = 0.0           # share of frames equal to the frame before them

    @property
    def fits(self) -> bool:
        return self.consecutive >= MIN_CONSECUTIVE

    @property
    def has_checksum(self) -> bool:
        return (self.format, self.checksum) in CHECKSUMMED

    def as_dict(self) -> dict[str, object]:
        return {'format': self.format, 'checksum': self.checksum, 'fits': self.fits,
                'frames': self.frames, 'errors': self.errors,
                'consecutive': self.consecutive, 'template': self.template,
                'decimals': self.decimals, 'unit_in_frame': self.unit,
                'stable_seen': sorted(self.stable_seen), 'net_seen': sorted(self.net_seen),
                'overload_seen': self.overload_seen, 'repeats': round(self.repeats, 3)}


def fit_stream(data: bytes, fmt: str, checksum: str = 'none') -> StreamFit:
    """Read ``data`` as ``fmt`` and measure the fit (see :class:`StreamFit`)."""
    fit = StreamFit(fmt, checksum)
    parser = make_parser(fmt, checksum)
    run_shape, run = None, 0
    previous: float | None = None
    equal = 0
    for event in parser.feed(data):
        if isinstance(event, FrameError):
            fit.errors += 1
            run_shape, run = None, 0
            continue
        assert isinstance(event, Frame)
        fit.frames += 1
        if event.overload:
            fit.overload_seen = True
            fit.last_value = None
            previous, run_shape, run = None, None, 0
            continue
        run = run + 1 if event.shape == run_shape else 1
        run_shape = event.shape
        if run > fit.consecutive:
            fit.consecutive, fit.template = run, event.shape
            fit.decimals = event.decimals
        if event.unit is not None:
            fit.unit = event.unit
        if event.stable is not None:
            fit.stable_seen.add(event.stable)
        if event.net is not None:
            fit.net_seen.add(event.net)
        equal += previous is not None and event.value == previous
        previous = fit.last_value = event.value
    fit.repeats = equal / max(1, fit.frames - 1)
    return fit


def fit_all(data: bytes) -> list[StreamFit]:
    """Every candidate format's fit, best first (longest run of one template, then the
    most frames, then fewest errors)."""
    fits = [fit_stream(data, fmt, checksum) for fmt, checksum in STREAM_CANDIDATES]
    return sorted(fits, key=lambda f: (-f.consecutive, -f.frames, f.errors))


def best_fit(fits: list[StreamFit]) -> tuple[StreamFit | None, list[StreamFit]]:
    """The format that fits, and the others that fit just as well (ambiguous when any)."""
    fitting = [f for f in fits if f.fits]
    if not fitting:
        return None, []
    best = fitting[0]
    ties = [f for f in fitting[1:] if (f.consecutive, f.frames) == (best.consecutive,
                                                                    best.frames)]
    return best, ties


# ---- Modbus register pairs ---------------------------------------------------------------

STANDARD_ORDERS = ('ABCD', 'CDAB')    # each register high byte first, as Modbus sends it
INT32_PLAUSIBLE = 10 ** 7             # a display shows at most 7 digits
FLOAT_PLAUSIBLE = (1e-4, 1e7)


@dataclass(frozen=True)
class Layout:
    value_type: str
    word_order: str
    value: float                  # int32: the raw integer; float32: the float

    def as_dict(self) -> dict[str, object]:
        value = self.value if math.isfinite(self.value) else None
        return {'value_type': self.value_type, 'word_order': self.word_order, 'value': value}


def register_layouts(data: bytes) -> list[Layout]:
    """Every reading of four register bytes (wire order) as int32 or float32."""
    out = []
    for order in WORD_ORDERS:
        abcd = reorder_words(data, order)
        out.append(Layout('int32', order, float(struct.unpack('>i', abcd)[0])))
        out.append(Layout('float32', order, struct.unpack('>f', abcd)[0]))
    return out


def plausible(layout: Layout) -> bool:
    """A number a force display could be showing."""
    v = abs(layout.value)
    if not math.isfinite(v) or v == 0.0:
        return False
    if layout.value_type == 'int32':
        return v < INT32_PLAUSIBLE
    return FLOAT_PLAUSIBLE[0] <= v <= FLOAT_PLAUSIBLE[1]


def choose_layout(data: bytes) -> tuple[Layout | None, str]:
    """The one plausible reading of a register pair in a standard word order, or None and
    why not. Byte-swapped orders (BADC, DCBA) break the Modbus rule that a register is
    sent high byte first; they are listed, never chosen."""
    if data == b'\x00\x00\x00\x00':
        return None, 'the registers read 0: load the cable and probe again to tell the layout'
    layouts = [la for la in register_layouts(data)
               if la.word_order in STANDARD_ORDERS and plausible(la)]
    if not layouts:
        return None, 'no int32 or float32 reading of these bytes looks like a display value'
    layouts.sort(key=lambda la: abs(la.value))
    if len(layouts) > 1 and abs(layouts[1].value) < 100 * abs(layouts[0].value):
        names = ', '.join(f'{la.value_type} {la.word_order} = {la.value:g}' for la in layouts)
        return None, f'several readings are plausible ({names}): load the cable and probe again'
    return layouts[0], ''
