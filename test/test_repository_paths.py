"""No file of the repository names a place outside it.

A bench user's machine has none of the development machine's folders, so a path into them
(a home or scratch folder, the research notes the project was written from) is a dead
reference: what a reader needs must be in the project's own docs. Device paths of the
bench (/dev/..., /sys/..., /opt/ros/..., /etc/...) are the bench's and are fine.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# top-level folders of a development machine that no bench machine shares
MACHINE_FOLDERS = ('work', 'tmp', 'root', 'home', 'Users', 'mnt')
MACHINE_PATH = re.compile(r'(?<![\w.~/-])/(?:' + '|'.join(MACHINE_FOLDERS) + r')/')
NOTE_NAMES = ('hardware', 'models', 'ros2')
NOTES = re.compile(r'\bshared' + r'/notes\b|\b(?:' + '|'.join(NOTE_NAMES) + r')\.md\b')


def tracked_files() -> list[Path]:
    done = subprocess.run(['git', 'ls-files', '-z', '--cached', '--others',
                           '--exclude-standard'], cwd=ROOT, capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr.decode()
    return [ROOT / name for name in done.stdout.decode().split('\0')
            if name and (ROOT / name).is_file()]


def offending_lines(path: Path) -> list[str]:
    try:
        text = path.read_text(encoding='utf-8')
    except UnicodeDecodeError:
        return []                                           # binary data (images)
    own_names = {p.name for p in ROOT.rglob('*.md')}
    out = []
    for number, line in enumerate(text.splitlines(), 1):
        notes = [m for m in NOTES.finditer(line) if m.group(0) not in own_names]
        if MACHINE_PATH.search(line) or notes:
            out.append(f'{path.relative_to(ROOT)}:{number}: {line.strip()[:120]}')
    return out


def test_the_patterns_catch_what_they_should():
    machine = '/' + 'work' + '/shared/x.md', '/' + 'tmp' + '/runs', '/' + 'home' + '/me/ws'
    assert all(MACHINE_PATH.search(p) for p in machine)
    assert NOTES.search('see ' + 'hardware' + '.md §5') and NOTES.search('shared' + '/notes')
    for fine in ('/dev/ttyUSB0', '/opt/ros/jazzy/setup.bash', '/etc/pip.conf', 'tmp_path/x',
                 '~/scan_ws', 'https://example.org/home/page', 'sysfs_root/bus'):
        assert not MACHINE_PATH.search(fine), fine


def test_no_file_names_a_path_outside_the_repository():
    files = tracked_files()
    assert len(files) > 50
    found = [line for path in files for line in offending_lines(path)]
    assert not found, ('paths outside the repository (write what the reader needs into '
                       'docs/ instead):\n' + '\n'.join(found))
