"""The manipulator as a URDF, and the joint states that place it like a model prediction.

A CAFP joint does not turn about a fixed axis: its output link (the disk) rotates by theta
and its reference point C, the centre of the disk's lower face, shifts by (db, da) from
where it sits undeformed (:mod:`scan_ros.model.joint`). The chain (:mod:`scan_ros.model.
manipulator`, paper Eqs. 18-20 corrected) places disk j's top on disk j-1's top by

    T(db_j, 0, h_b + da_j) . R_y(theta_j) . T(0, 0, h_d)

so each CAFP becomes three movable URDF joints and one fixed one, with three massless
links in between (j = 01 ... n):

    disk_{j-1} --joint_jj_shift_x (prismatic, x, origin z = h_b)--> pivot_jj_x
               --joint_jj_shift_z (prismatic, z)-------------------> pivot_jj
               --joint_jj         (revolute, y)--------------------> disk_jj_face
               --disk_jj_fixed    (fixed, origin z = h_d)----------> disk_jj

disk_00 is ``scan_base`` with the first joint's origin at z = h_0 + h_b (h_0 the base
height), so the TF frame ``disk_jj`` is exactly the model's frame j (the top of disk j,
``Shape.frames[j]``, ``model/joint_frames`` pose j) and ``scan_tip`` (fixed on the last
disk) the tip. The bending joint keeps the name ``joint_jj`` of ``model/joint_angles``.

Limits come from the strain limit: each coordinate's range while a pure moment, a pure
axial or a pure lateral force on the joint's output (either sign) takes the beams to the
strain limit (:func:`joint_limits`). ``effort`` is the load at that limit (N m for the
revolute joint, N for the shifts); the URDF requires ``velocity`` too, which a passive
flexure does not have: it is written as 0.

Pure numpy; the XML is written with the standard library.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from scan_ros import names
from scan_ros.model.joint import (
    JointGeometry,
    closed_form_stiffness,
    joint_equilibrium,
    joint_geometry,
    joint_strain,
    solve_joint,
)
from scan_ros.model.parameters import ManipulatorParameters
from scan_ros.model.shape import Shape

BASE_LINK = names.BASE_FRAME
TIP_LINK = names.TIP_FRAME
ROBOT_NAME = 'scan_manipulator'


def disk_link(j: int) -> str:
    return BASE_LINK if j == 0 else f'disk_{j:02d}'


def joint_names(n: int) -> list[str]:
    """Names of the movable joints: per CAFP j the lateral shift, the axial shift, the bend."""
    out = []
    for j in range(1, n + 1):
        out += [f'joint_{j:02d}_shift_x', f'joint_{j:02d}_shift_z', f'joint_{j:02d}']
    return out


def joint_positions(shape: Shape) -> list[float]:
    """Positions for :func:`joint_names`: db [m], da [m], theta [rad] of every joint."""
    out = []
    for (db, da), theta in zip(shape.joint_offsets_m, shape.joint_angles_rad, strict=True):
        out += [float(db), float(da), float(theta)]
    return out


def joint_state_record(shape: Shape) -> dict[str, list]:
    """``{"name": [...], "position": [...]}``: the sensor_msgs/JointState of a shape."""
    return {'name': joint_names(len(shape.joint_angles_rad)), 'position': joint_positions(shape)}


# --------------------------------------------------------------------------- limits
@dataclass(frozen=True)
class Limit:
    lower: float
    upper: float
    effort: float


def _strain(g: JointGeometry, pose: np.ndarray) -> float:
    _, _, state = joint_equilibrium(g, pose[None], np.zeros((1, 3)), jacobian=False)
    return float(joint_strain(g, state)[0])


def _ray_to_strain_limit(g: JointGeometry, unit: np.ndarray, limit: float
                         ) -> tuple[float, np.ndarray]:
    """Scale s and pose of the joint under the load s * unit where its strain hits ``limit``.

    Continuation from the unloaded joint (each solve warm-started from the last accepted
    pose, steps grown while they converge, halved when a step fails or passes the limit).
    """
    pose, scale, step = np.zeros(3), 0.0, 1.0
    for _ in range(400):
        trial = scale + step
        load = trial * unit
        new = solve_joint(g, load[None], initial=pose[None])[0]
        residual, _, _ = joint_equilibrium(g, new[None], load[None], jacobian=False)
        converged = (np.all(np.isfinite(new))
                     and float(np.abs(residual).max()) < 1e-9 * max(1.0, float(np.abs(load).max()))
                     and float(np.abs(new - pose).max()) < 0.05)
        if converged and _strain(g, new) <= limit:
            scale, pose = trial, new
            step *= 1.5
        else:
            step *= 0.5
            if step < 1e-10 * max(scale, 1.0):
                break
    return scale, pose


def joint_limits(params: ManipulatorParameters) -> dict[str, Limit]:
    """Range of (shift_x, shift_z, bend) within the strain limit (see the module docs)."""
    g = joint_geometry(params)
    moment = closed_form_stiffness(g) * 0.01     # a load unit: 0.01 rad of small bending
    force = moment / params.backbone_height_m
    # each coordinate's own load (W_a axial, W_b lateral, W_M), and where it sits in a pose
    # (da, db, theta)
    rays = {'shift_x': ((0.0, force, 0.0), 1), 'shift_z': ((force, 0.0, 0.0), 0),
            'bend': ((0.0, 0.0, moment), 2)}
    poses, efforts = [], {}
    for name, (unit, _) in rays.items():
        for sign in (1.0, -1.0):
            scale, pose = _ray_to_strain_limit(g, sign * np.array(unit), params.strain_limit)
            poses.append(pose)
            efforts[name] = max(efforts.get(name, 0.0), scale * max(unit))
    poses = np.array(poses)
    return {name: Limit(float(poses[:, col].min()), float(poses[:, col].max()), efforts[name])
            for name, (_, col) in rays.items()}


# --------------------------------------------------------------------------- XML
def _num(value: float) -> str:
    return f'{value:.9g}'


def _xyz(*values: float) -> str:
    return ' '.join('0' if v == 0 else _num(v) for v in values)


def _cylinder(link: ET.Element, radius: float, length: float, centre_z: float,
              material: str) -> None:
    visual = ET.SubElement(link, 'visual')
    ET.SubElement(visual, 'origin', xyz=_xyz(0.0, 0.0, centre_z), rpy='0 0 0')
    geometry = ET.SubElement(visual, 'geometry')
    ET.SubElement(geometry, 'cylinder', radius=_num(radius), length=_num(length))
    ET.SubElement(visual, 'material', name=material)


def _joint(robot: ET.Element, name: str, kind: str, parent: str, child: str,
           origin_z: float = 0.0, axis: tuple[int, int, int] | None = None,
           limit: Limit | None = None) -> None:
    joint = ET.SubElement(robot, 'joint', name=name, type=kind)
    ET.SubElement(joint, 'parent', link=parent)
    ET.SubElement(joint, 'child', link=child)
    ET.SubElement(joint, 'origin', xyz=_xyz(0.0, 0.0, origin_z), rpy='0 0 0')
    if axis is not None:
        ET.SubElement(joint, 'axis', xyz=' '.join(str(a) for a in axis))
    if limit is not None:
        ET.SubElement(joint, 'limit', lower=_num(limit.lower), upper=_num(limit.upper),
                      effort=_num(limit.effort), velocity='0')


def urdf_xml(params: ManipulatorParameters, source: str = 'config/scan_manipulator.yaml'
             ) -> str:
    """The URDF of the manipulator described by ``params`` (``source`` names the file)."""
    limits = joint_limits(params)
    radius = max(t.outer_radius_m for t in params.tubes)
    h0, hb, hd = params.base_height_m, params.backbone_height_m, params.disk_height_m
    robot = ET.Element('robot', name=ROBOT_NAME)
    robot.append(ET.Comment(
        f' Generated by "scan_model urdf" from {source}; do not edit, regenerate. '
        f'{params.sections} CAFP joints, each: lateral and axial pivot shift (prismatic), '
        'bend (revolute); limits from the strain limit '
        f'{params.strain_limit:g}; effort = load at that limit; velocity is not modelled. '))
    for name, rgba in (('base', '0.35 0.35 0.38 1'), ('notched', '0.72 0.74 0.78 0.6'),
                       ('disk', '0.85 0.86 0.9 1')):
        material = ET.SubElement(robot, 'material', name=name)
        ET.SubElement(material, 'color', rgba=rgba)
    base = ET.SubElement(robot, 'link', name=BASE_LINK)
    if h0 > 0:
        _cylinder(base, radius, h0, h0 / 2, 'base')
    for j in range(1, params.sections + 1):
        tag = f'{j:02d}'
        shifted_x, pivot, face, disk = (f'pivot_{tag}_x', f'pivot_{tag}', f'disk_{tag}_face',
                                        disk_link(j))
        ET.SubElement(robot, 'link', name=shifted_x)
        notched = ET.SubElement(robot, 'link', name=pivot)   # the notched section below C
        _cylinder(notched, radius, hb, -hb / 2, 'notched')
        ET.SubElement(robot, 'link', name=face)
        disk_el = ET.SubElement(robot, 'link', name=disk)
        if hd > 0:
            _cylinder(disk_el, radius, hd, -hd / 2, 'disk')
        _joint(robot, f'joint_{tag}_shift_x', 'prismatic', disk_link(j - 1), shifted_x,
               origin_z=(h0 if j == 1 else 0.0) + hb, axis=(1, 0, 0), limit=limits['shift_x'])
        _joint(robot, f'joint_{tag}_shift_z', 'prismatic', shifted_x, pivot, axis=(0, 0, 1),
               limit=limits['shift_z'])
        _joint(robot, f'joint_{tag}', 'revolute', pivot, face, axis=(0, 1, 0),
               limit=limits['bend'])
        _joint(robot, f'disk_{tag}_fixed', 'fixed', face, disk, origin_z=hd)
    ET.SubElement(robot, 'link', name=TIP_LINK)
    _joint(robot, 'scan_tip_fixed', 'fixed', disk_link(params.sections), TIP_LINK)
    ET.indent(robot, space='  ')
    return '<?xml version="1.0"?>\n' + ET.tostring(robot, encoding='unicode') + '\n'

