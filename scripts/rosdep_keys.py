"""Write test/data/rosdep_keys.yaml: where ros/rosdistro defines each rosdep key of package.xml.

    python3 scripts/rosdep_keys.py ROSDISTRO [--commit SHA]

ROSDISTRO is a checkout of the ros/rosdistro repository (or a folder holding its
rosdep/base.yaml, rosdep/python.yaml and jazzy/distribution.yaml). Every key that
package.xml depends on must resolve there for Ubuntu 24.04 (noble), which is what
``rosdep install --from-paths src`` does on the bench; an unknown key is an error here.
The output holds only facts about each key (the file that defines it, the package it
installs on noble, the release version of a ROS package) and the Python modules that key
provides, so test/test_package_dependencies.py can check package.xml and the imports of
the code offline. Rerun this after adding a dependency to package.xml.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
OUTPUT = ROOT / 'test' / 'data' / 'rosdep_keys.yaml'
DISTRO = 'jazzy'
UBUNTU = 'noble'
DEPEND_TAGS = ('depend', 'build_depend', 'buildtool_depend', 'build_export_depend',
               'exec_depend', 'test_depend', 'doc_depend')
ROSDEP_FILES = ('rosdep/base.yaml', 'rosdep/python.yaml')
INSTALLERS = ('apt', 'pip', 'source')
# Python modules (top-level import names) that a system key provides. A ROS package
# provides the module of its own name (rclpy, std_msgs, launch_ros, dynamixel_sdk, ...).
MODULES = {
    'python3-numpy': ['numpy'],
    'python3-scipy': ['scipy'],
    'python3-yaml': ['yaml'],
    'python3-serial': ['serial'],
    'python3-opencv': ['cv2'],
    'python3-matplotlib': ['matplotlib'],
    'python3-pytest': ['pytest'],
    'mcap-ros2-support': ['mcap_ros2', 'mcap'],    # the pip package depends on mcap
}


class UnknownKeyError(Exception):
    """A key of package.xml does not resolve (message names the key)."""


def package_keys(package_xml: Path) -> dict[str, list[str]]:
    """{key: [tags it appears under]} of package.xml, in file order."""
    root = ET.parse(package_xml).getroot()
    keys: dict[str, list[str]] = {}
    for element in root:
        if element.tag in DEPEND_TAGS and element.text:
            keys.setdefault(element.text.strip(), []).append(element.tag)
    return keys


def noble_rule(rule) -> str | None:
    """'apt: pkg ...' / 'pip: pkg ...' for Ubuntu noble from a rosdep rule, or None."""
    if rule is None:
        return None
    if isinstance(rule, str):
        return f'apt: {rule}'
    if isinstance(rule, list):
        return 'apt: ' + ' '.join(rule) if rule else None
    if isinstance(rule, dict):
        if rule and all(k in INSTALLERS for k in rule):
            installer, spec = next(iter(rule.items()))
            packages = spec.get('packages') if isinstance(spec, dict) else spec
            return f'{installer}: ' + ' '.join(packages) if packages else None
        for codename in (UBUNTU, '*'):
            if codename in rule:
                return noble_rule(rule[codename])
    return None


def ros_packages(distribution: dict) -> dict[str, dict]:
    """{package: {repository, version}} of every released package of the distribution."""
    out = {}
    for repo, entry in (distribution.get('repositories') or {}).items():
        release = (entry or {}).get('release')
        if not release:
            continue
        for package in release.get('packages', [repo]):
            out[package] = {'repository': repo, 'version': release.get('version')}
    return out


def resolve(keys: list[str], rosdistro: Path) -> dict[str, dict]:
    """Facts about each key; raises UnknownKeyError for one that rosdistro does not resolve."""
    def load(name: str):
        path = rosdistro / name
        try:
            return yaml.safe_load(path.read_text(encoding='utf-8')) or {}
        except OSError as exc:
            raise UnknownKeyError(f'{path}: {exc.strerror}') from None
    released = ros_packages(load(f'{DISTRO}/distribution.yaml'))
    rules = [(name, load(name)) for name in ROSDEP_FILES]
    out = {}
    for key in keys:
        if key in released:
            facts = {'defined_in': f'{DISTRO}/distribution.yaml',
                     'repository': released[key]['repository'],
                     'version': released[key]['version'],
                     'ubuntu_noble': f"apt: ros-{DISTRO}-{key.replace('_', '-')}",
                     'imports': [key]}
        else:
            found = next(((name, data[key]) for name, data in rules if key in data), None)
            if found is None:
                raise UnknownKeyError(f'{key}: no such rosdep key in {DISTRO}/distribution.yaml, '
                                f'{", ".join(ROSDEP_FILES)}')
            name, entry = found
            rule = noble_rule((entry or {}).get('ubuntu'))
            if rule is None:
                raise UnknownKeyError(f'{key}: {name} has no rule for Ubuntu {UBUNTU}')
            facts = {'defined_in': name, 'ubuntu_noble': rule,
                     'imports': MODULES.get(key, [])}
        out[key] = facts
    return out


def git_commit(folder: Path) -> str | None:
    try:
        done = subprocess.run(['git', '-C', str(folder), 'rev-parse', 'HEAD'],
                              capture_output=True, text=True, timeout=10)
    except OSError:
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('rosdistro', type=Path, help='checkout of ros/rosdistro')
    parser.add_argument('--commit', help='rosdistro commit to record (default: git HEAD)')
    parser.add_argument('--output', type=Path, default=OUTPUT)
    args = parser.parse_args(argv)
    keys = package_keys(ROOT / 'package.xml')
    try:
        facts = resolve(list(keys), args.rosdistro)
    except UnknownKeyError as exc:
        print(f'rosdep_keys: {exc}', file=sys.stderr)
        return 2
    commit = args.commit or git_commit(args.rosdistro) or 'unknown'
    header = ('# Generated by scripts/rosdep_keys.py from ros/rosdistro; do not edit.\n'
              '# Each rosdep key of package.xml: the rosdistro file that defines it, what it\n'
              f'# installs on Ubuntu {UBUNTU} (ROS 2 {DISTRO}) and the Python modules it '
              'provides.\n')
    data = {'rosdistro_commit': commit, 'distro': DISTRO, 'ubuntu': UBUNTU,
            'keys': {k: facts[k] for k in sorted(facts)}}
    args.output.write_text(header + yaml.safe_dump(data, sort_keys=False, width=100),
                           encoding='utf-8')
    print(f'rosdep_keys: {len(facts)} keys written to {args.output}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
