"""The URDF of the manipulator: its forward kinematics reproduces the model's frames.

The URDF is parsed here with the standard library and its chain composed joint by joint
(origin xyz/rpy, then the joint's motion along or about its axis), independently of the
generator's own code.
"""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import brentq

from scan_ros import names
from scan_ros.model import ScanModel, load_parameters
from scan_ros.model.joint import joint_equilibrium, joint_geometry, joint_strain, solve_joint
from scan_ros.model.urdf import joint_names, joint_positions, joint_state_record, urdf_xml

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / 'urdf' / 'scan_manipulator.urdf'


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _about(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _floats(text: str | None, default: str = '0 0 0') -> np.ndarray:
    return np.array([float(v) for v in (text or default).split()])


class Urdf:
    """The kinematic tree of a URDF text: joints by child link, forward kinematics."""

    def __init__(self, text: str) -> None:
        self.root = ET.fromstring(text)
        self.links = [e.get('name') for e in self.root.findall('link')]
        self.joints = {}
        for e in self.root.findall('joint'):
            origin = e.find('origin')
            limit = e.find('limit')
            self.joints[e.find('child').get('link')] = {
                'name': e.get('name'), 'type': e.get('type'),
                'parent': e.find('parent').get('link'),
                'xyz': _floats(origin.get('xyz') if origin is not None else None),
                'rpy': _floats(origin.get('rpy') if origin is not None else None),
                'axis': _floats(e.find('axis').get('xyz') if e.find('axis') is not None
                                else None, '1 0 0'),
                'limit': None if limit is None else (float(limit.get('lower')),
                                                     float(limit.get('upper')))}

    @property
    def movable(self) -> dict[str, dict]:
        return {j['name']: j for j in self.joints.values() if j['type'] != 'fixed'}

    def frame(self, link: str, positions: dict[str, float]) -> np.ndarray:
        chain = []
        while link in self.joints:
            chain.append(self.joints[link])
            link = self.joints[link]['parent']
        t = np.eye(4)
        for j in reversed(chain):
            step = np.eye(4)
            step[:3, :3] = _rpy(*j['rpy'])
            step[:3, 3] = j['xyz']
            motion = np.eye(4)
            axis = j['axis'] / np.linalg.norm(j['axis'])
            q = positions.get(j['name'], 0.0) if j['type'] != 'fixed' else 0.0
            if j['type'] == 'prismatic':
                motion[:3, 3] = axis * q
            elif j['type'] in ('revolute', 'continuous'):
                motion[:3, :3] = _about(axis, q)
            t = t @ step @ motion
        return t


@pytest.fixture(scope='module')
def model():
    return ScanModel(load_parameters())


@pytest.fixture(scope='module')
def urdf():
    return Urdf(urdf_xml(load_parameters()))


LOADS = [
    dict(tension_a_n=7.0),
    dict(tension_a_n=3.0, tip_force_n=(0.3, 0.0, 0.0)),
    dict(tension_b_n=4.0, sliding=-1.0),
    dict(tension_a_n=2.0, tip_force_n=(-0.4, 0.0, -0.2), tip_moment_nm=0.002),
    dict(),
]


def test_tree_has_the_base_a_link_per_disk_and_the_tip(urdf):
    n = load_parameters().sections
    assert {names.BASE_FRAME, names.TIP_FRAME, *(f'disk_{j:02d}' for j in range(1, n + 1))} \
        <= set(urdf.links)
    assert names.BASE_FRAME not in urdf.joints            # the root
    assert set(urdf.joints) == set(urdf.links) - {names.BASE_FRAME}   # one parent each
    assert list(urdf.movable) == joint_names(n)             # 3 per CAFP joint, in order
    kinds = [urdf.movable[name]['type'] for name in joint_names(n)[:3]]
    assert kinds == ['prismatic', 'prismatic', 'revolute']


@pytest.mark.parametrize('load', LOADS, ids=lambda d: ','.join(d) or 'unloaded')
def test_forward_kinematics_gives_every_disk_frame_and_the_tip(model, urdf, load):
    shape = model.solve(**load)
    record = joint_state_record(shape)
    positions = dict(zip(record['name'], record['position'], strict=True))
    assert set(positions) == set(urdf.movable)
    for j in range(1, model.n + 1):
        got = urdf.frame(f'disk_{j:02d}', positions)
        want = shape.frames[j]
        assert np.abs(got[:3, 3] - want[:3, 3]).max() < 1e-6, f'disk {j}'
        assert np.abs(got[:3, :3] - want[:3, :3]).max() < 1e-9, f'disk {j}'
    tip = urdf.frame(names.TIP_FRAME, positions)
    assert np.abs(tip[:3, 3] - shape.tip_position_m).max() < 1e-6
    assert np.abs(tip[:3, :3] - shape.frames[-1][:3, :3]).max() < 1e-9
    if load:
        # the joint states matter: zero positions put the tip elsewhere
        straight = urdf.frame(names.TIP_FRAME, {})
        assert np.abs(straight[:3, 3] - shape.tip_position_m).max() > 1e-4


def test_limits_come_from_the_strain_limit_and_contain_the_working_range(model, urdf):
    params = load_parameters()
    g = joint_geometry(params)
    bend = urdf.movable['joint_01']['limit']
    shift_x = urdf.movable['joint_01_shift_x']['limit']
    shift_z = urdf.movable['joint_01_shift_z']['limit']
    for j in range(2, params.sections + 1):                  # identical joints
        assert urdf.movable[f'joint_{j:02d}']['limit'] == bend
    # a pure bend to the limit angle strains the beams to the strain limit (of that branch)
    def strain_at(angle: float) -> float:
        bracket = (0.0, 0.04) if angle > 0 else (-0.04, 0.0)   # about twice the limit moment
        moment = brentq(lambda m: solve_joint(g, np.array([[0.0, 0.0, m]]))[0, 2] - angle,
                        *bracket, xtol=1e-14)
        pose = solve_joint(g, np.array([[0.0, 0.0, moment]]))
        _, _, state = joint_equilibrium(g, pose, np.zeros((1, 3)), jacobian=False)
        return float(joint_strain(g, state)[0])
    assert strain_at(bend[1]) == pytest.approx(params.strain_limit, rel=1e-3)
    assert strain_at(bend[0]) == pytest.approx(params.strain_limit, rel=1e-3)
    assert -0.6 < bend[0] < -0.2 and 0.2 < bend[1] < 0.6
    # what the bench does (up to 9 N, tip forces of the stiffness test) stays inside
    for load in LOADS + [dict(tension_a_n=9.0), dict(tip_force_n=(0.4, 0.0, 0.0))]:
        shape = model.solve(**load)
        assert shape.max_peak_strain < params.strain_limit
        for name, value in zip(joint_names(model.n), joint_positions(shape), strict=True):
            lower, upper = urdf.movable[name]['limit']
            assert lower <= value <= upper, (name, value, load)
    assert shift_x[0] < 0 < shift_x[1] and shift_z[0] < 0 < shift_z[1]


def test_shipped_urdf_is_the_generators_output():
    generated = urdf_xml(load_parameters())
    assert SHIPPED.read_text() == generated, (
        'urdf/scan_manipulator.urdf is stale: regenerate it with '
        '"scan_model urdf > urdf/scan_manipulator.urdf"')


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'scan_ros.cli.scan_model', *args],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)


def test_cli_urdf_prints_it_and_params_change_it(tmp_path):
    out = _cli('urdf')
    assert out.returncode == 0, out.stderr
    assert out.stdout == SHIPPED.read_text()
    text = (ROOT / 'config' / 'scan_manipulator.yaml').read_text()
    other = tmp_path / 'twelve.yaml'
    other.write_text(text.replace('sections: 19', 'sections: 12'))
    out = _cli('urdf', '--params', str(other))
    assert out.returncode == 0, out.stderr
    tree = Urdf(out.stdout)
    assert 'disk_12' in tree.links and 'disk_13' not in tree.links
    bad = _cli('urdf', '--params', str(tmp_path / 'missing.yaml'))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_predict_json_carries_the_urdf_joint_states(urdf):
    out = _cli('predict', '--tension', '5', '--json')
    assert out.returncode == 0, out.stderr
    record = json.loads(out.stdout)
    states = record['joint_states']
    assert states['name'] == list(urdf.movable)
    positions = dict(zip(states['name'], states['position'], strict=True))
    assert [positions[f'joint_{j:02d}'] for j in range(1, 20)] == \
        pytest.approx(record['joint_angles_rad'], abs=1e-15)
    tip = urdf.frame(names.TIP_FRAME, positions)[:3, 3]
    assert np.abs(tip - record['tip_position_m']).max() < 1e-6
