"""Rewrite the generated parameter tables of docs/interfaces.md from the config dataclasses.

Each table sits between a begin marker that names its dataclass and an end marker:

    <!-- BEGIN parameters scan_ros.nodes.model_node:ModelNodeConfig -->
    | parameter | type | default | range | meaning |
    ...
    <!-- END parameters -->

and is made from the fields' ``setting(...)`` metadata (description, range or choices,
read-only), so the dataclass is the one source. To document a new parameter, add the field
(with a good description) and rerun; to document a new config class, add a marker pair where
its table belongs and rerun:

    bash scripts/dev.sh run python scripts/gen_docs.py           # rewrite the tables
    bash scripts/dev.sh run python scripts/gen_docs.py --check   # exit 1 if out of date

Text outside the markers is never touched.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import math
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / 'docs' / 'interfaces.md'
COMMAND = 'bash scripts/dev.sh run python scripts/gen_docs.py'

BEGIN = re.compile(r'^<!-- BEGIN parameters (?P<spec>[\w.]+:\w+) -->$')
END = '<!-- END parameters -->'
HEADER = ('| parameter | type | default | range | meaning |\n'
          '|---|---|---|---|---|\n')
TYPES = {'bool': 'bool', 'int': 'int', 'float': 'double', 'str': 'string',
         'list[float]': 'double[]', 'list[int]': 'int[]', 'list[str]': 'string[]'}


class DocsError(Exception):
    """The docs file's markers are wrong (unbalanced, or name no config class)."""


def config_class(spec: str) -> type:
    """``package.module:Class`` -> the dataclass."""
    module, name = spec.split(':')
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise DocsError(f'{spec}: cannot import ({exc})') from None
    if not dataclasses.is_dataclass(cls):
        raise DocsError(f'{spec}: not a dataclass')
    return cls


def number(value: float | int, compact: bool = False) -> str:
    """A number as a reader would write it: 0.5, 1e-7, 3e11 (``compact``: 20 for 20.0)."""
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    if math.isinf(value):
        return 'inf' if value > 0 else '-inf'
    if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
        mantissa, exponent = f'{value:.6e}'.split('e')
        return f"{mantissa.rstrip('0').rstrip('.')}e{int(exponent)}"
    if compact and value.is_integer():
        return str(int(value))
    return repr(value)


def value_text(value) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (int, float)):
        return number(value)
    if isinstance(value, str):
        return value if value else "''"
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(value_text(v) for v in value) + ']'
    return str(value)


def type_text(f: dataclasses.Field, default) -> str:
    annotation = f.type if isinstance(f.type, str) else getattr(f.type, '__name__', str(f.type))
    if annotation in TYPES:
        return TYPES[annotation]
    if isinstance(default, list):
        if default:
            return TYPES.get(type(default[0]).__name__, 'list') + '[]'
        return 'list'
    return TYPES.get(type(default).__name__, annotation)


def range_text(meta) -> str:
    low, high, choices = meta.get('low'), meta.get('high'), meta.get('choices')
    if choices:
        return ', '.join(choices)
    if low is not None and high is not None:
        return f'{number(low, True)} – {number(high, True)}'
    if low is not None:
        return f'≥ {number(low, True)}'
    if high is not None:
        return f'≤ {number(high, True)}'
    return ''


def cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def ordered_fields(cls: type) -> list:
    """(field, default) of ``cls``: its own fields first, then each base's, in MRO order
    (a node's config before the device or tracker settings it inherits)."""
    from scan_ros.config import field_info
    fields = dict((f.name, (f, d)) for f, d in field_info(cls))
    order = []
    for klass in cls.__mro__:
        for name in vars(klass).get('__annotations__', {}):
            if name in fields and name not in order:
                order.append(name)
    return [fields[name] for name in order]


def table(cls: type) -> str:
    """The markdown table of every field of ``cls`` (inherited ones included), in order."""
    rows = []
    for f, default in ordered_fields(cls):
        meta = f.metadata
        if 'description' not in meta:
            raise DocsError(f'{cls.__name__}.{f.name} is not a setting(...) field')
        meaning = meta['description'].strip()
        if meta.get('read_only'):
            meaning += ' (read-only)'
        rows.append(f'| `{f.name}` | {type_text(f, default)} | `{cell(value_text(default))}` '
                    f'| {cell(range_text(meta))} | {cell(meaning)} |\n')
    return HEADER + ''.join(rows)


def render(text: str) -> str:
    """``text`` with every marked table regenerated."""
    out, lines, i = [], text.splitlines(keepends=True), 0
    while i < len(lines):
        line = lines[i]
        out.append(line)
        match = BEGIN.match(line.strip())
        i += 1
        if not match:
            if line.strip() == END:
                raise DocsError(f'line {i}: {END} without a BEGIN marker')
            continue
        start = i
        while i < len(lines) and lines[i].strip() != END:
            if BEGIN.match(lines[i].strip()):
                raise DocsError(f'line {i + 1}: BEGIN marker inside the table begun on '
                                f'line {start}')
            i += 1
        if i == len(lines):
            raise DocsError(f'line {start}: BEGIN marker without {END}')
        out.append(table(config_class(match['spec'])))
        out.append(lines[i])
        i += 1
    return ''.join(out)


def documented_classes(text: str) -> list[type]:
    """The config classes that have a generated table in ``text``."""
    return [config_class(m['spec']) for line in text.splitlines()
            if (m := BEGIN.match(line.strip()))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--check', action='store_true',
                        help='change nothing; exit 1 if the tables are out of date')
    parser.add_argument('--docs', type=Path, default=DOCS, help='markdown file to rewrite')
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    try:
        text = args.docs.read_text(encoding='utf-8')
        new = render(text)
    except OSError as exc:
        print(f'gen_docs: {args.docs}: {exc.strerror}', file=sys.stderr)
        return 2
    except DocsError as exc:
        print(f'gen_docs: {args.docs}: {exc}', file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f'gen_docs: {args.docs.name} parameter tables are out of date; '
                  f'run: {COMMAND}', file=sys.stderr)
            return 1
        return 0
    if new != text:
        args.docs.write_text(new, encoding='utf-8')
        print(f'gen_docs: rewrote the parameter tables of {args.docs}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
