"""docs/interfaces.md: its parameter tables are generated from the config dataclasses."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / 'docs' / 'interfaces.md'


@pytest.fixture(scope='module')
def gen_docs():
    spec = importlib.util.spec_from_file_location('gen_docs', ROOT / 'scripts' / 'gen_docs.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_parameter_tables_match_the_dataclasses():
    done = subprocess.run([sys.executable, 'scripts/gen_docs.py', '--check'], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr.strip()


def test_check_fails_with_the_command_to_regenerate(tmp_path):
    stale = DOCS.read_text(encoding='utf-8').replace('| `cable_radius_m` |', '| `radius` |', 1)
    copy = tmp_path / 'interfaces.md'
    copy.write_text(stale, encoding='utf-8')
    done = subprocess.run([sys.executable, 'scripts/gen_docs.py', '--check', '--docs',
                           str(copy)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert 'out of date; run: bash scripts/dev.sh run python scripts/gen_docs.py' in done.stderr
    assert done.stderr.count('\n') == 1
    done = subprocess.run([sys.executable, 'scripts/gen_docs.py', '--docs', str(copy)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and copy.read_text(encoding='utf-8') == DOCS.read_text('utf-8')


def test_the_issues_examples_are_documented_as_the_code_has_them(gen_docs):
    from scan_ros.nodes.model_node import ModelNodeConfig
    table = gen_docs.table(ModelNodeConfig)
    assert '| `cable_radius_m` | double | `0.0` | 0 – 0.01 |' in table
    assert '| `sliding_deadband_n` | double | `0.02` | 0 – 1 |' in table
    assert '| `friction_coefficient` | double | `-1.0` | -1 – 0.99 |' in table
    docs = DOCS.read_text(encoding='utf-8')
    section = docs[docs.index('### model_node'):docs.index('### Simulated rig')]
    assert table in section


def test_a_new_field_shows_up_and_a_read_only_one_says_so(gen_docs):
    from scan_ros.config import setting

    @dataclasses.dataclass
    class Example:
        rate_hz: float = setting(20.0, 'reads per second', low=0.1, high=500.0)
        port: str = setting('/dev/ttyUSB0', 'serial port', read_only=True)
        mode: str = setting('a', 'which mode', choices=('a', 'b'))
        ids: list = setting([1, 2], 'ids', low=0, high=252)
        tiny_m: float = setting(2.5e-4, 'a small length [m]', low=1e-7, high=3e11)

    rows = gen_docs.table(Example).splitlines()[2:]
    assert rows == [
        '| `rate_hz` | double | `20.0` | 0.1 – 500 | reads per second |',
        '| `port` | string | `/dev/ttyUSB0` |  | serial port (read-only) |',
        '| `mode` | string | `a` | a, b | which mode |',
        '| `ids` | int[] | `[1, 2]` | 0 – 252 | ids |',
        '| `tiny_m` | double | `2.5e-4` | 1e-7 – 3e11 | a small length [m] |']


def test_bad_markers_are_one_line_errors(gen_docs):
    begin = '<!-- BEGIN parameters scan_ros.nodes.model_node:ModelNodeConfig -->\n'
    with pytest.raises(gen_docs.DocsError, match='without <!-- END parameters -->'):
        gen_docs.render('text\n' + begin + '| old |\n')
    with pytest.raises(gen_docs.DocsError, match='cannot import'):
        gen_docs.render('<!-- BEGIN parameters scan_ros.nodes:Nothing -->\n'
                        '<!-- END parameters -->\n')
    with pytest.raises(gen_docs.DocsError, match='without a BEGIN'):
        gen_docs.render('<!-- END parameters -->\n')


def _config_classes() -> list[type]:
    """Every dataclass under scan_ros/ with setting(...) fields (found in the source)."""
    out = []
    for path in sorted((ROOT / 'scan_ros').rglob('*.py')):
        tree = ast.parse(path.read_text(encoding='utf-8'))
        for node in tree.body:
            if not isinstance(node, ast.ClassDef):
                continue
            calls = [n for n in ast.walk(node) if isinstance(n, ast.Call)
                     and getattr(n.func, 'id', '') == 'setting']
            if calls:
                module = '.'.join(path.relative_to(ROOT).with_suffix('').parts)
                out.append(getattr(importlib.import_module(module), node.name))
    return out


def test_every_config_class_has_a_generated_table(gen_docs):
    documented = gen_docs.documented_classes(DOCS.read_text(encoding='utf-8'))
    classes = _config_classes()
    assert len(classes) >= 12
    for cls in classes:
        assert any(issubclass(d, cls) for d in documented), (
            f'{cls.__module__}.{cls.__name__} has no parameter table in docs/interfaces.md: '
            f'add <!-- BEGIN parameters {cls.__module__}:{cls.__name__} --> and '
            '<!-- END parameters --> where it belongs, then run '
            'bash scripts/dev.sh run python scripts/gen_docs.py')
