"""Every console script answers ``--help`` with its usage and exit 0 (a bench user's first
try), without starting a node or touching a device."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

SETUP = Path(__file__).resolve().parent.parent / 'setup.py'
SCRIPTS = re.findall(r"'(\w+) = ([\w.]+):(\w+)'", SETUP.read_text())


def test_the_console_scripts_are_found():
    assert len(SCRIPTS) >= 10
    assert ('scan_demo', 'scan_ros.cli.demo', 'main') in SCRIPTS


@pytest.mark.parametrize(('name', 'module', 'func'), SCRIPTS, ids=[s[0] for s in SCRIPTS])
def test_help_prints_usage_and_exits_0(name, module, func, capsys):
    main = getattr(importlib.import_module(module), func)
    try:
        code = main(['--help'])
    except SystemExit as stop:          # argparse's --help
        code = stop.code
    out = capsys.readouterr().out
    assert code in (0, None), out
    assert out.lower().startswith('usage:'), out
