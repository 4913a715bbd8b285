"""One bench session from a :class:`~.splits.SetupSpec`: shapes, camera, lights, clutter.

:func:`build` draws everything the spec leaves open from its seed: the manipulator's
shapes (cable tensions and tip forces through the project's static model), the camera's
framing of them, tilt, roll and lens, the lights, where the distractors lie, the sensor;
then renders the static part once. :meth:`Session.frame` renders one frame with its ground
truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from scan_ros.hardware.camera.scene.backbone import Backbone, Polyline, backbone_from_shape
from scan_ros.hardware.camera.scene.background import BackgroundSpec, Ruler
from scan_ros.hardware.camera.scene.camera import PinholeCamera
from scan_ros.hardware.camera.scene.compose import Stage
from scan_ros.hardware.camera.scene.objects import Box, Canal, Manipulator, Marker, Patch
from scan_ros.hardware.camera.scene.sensor import SensorSpec, capture
from scan_ros.hardware.camera.scene.shading import (
    ALUMINIUM,
    BLACK_OXIDE,
    BLACK_PLASTIC,
    CABLE_PLASTICS,
    STEEL,
    TUBE_NOTCHES,
    TUBES,
    Light,
    Lighting,
    Material,
)
from scan_ros.hardware.camera.scene.splits import SetupSpec
from scan_ros.model import ManipulatorParameters, ScanModel, Shape, SolveError, load_parameters

LIGHTS = ('upper_left', 'overhead', 'right', 'low_grazing', 'two_lamps', 'backlit')
DISTRACTORS = ('ruler_table', 'ruler_plane', 'cable_behind', 'cable_over', 'tool_allen',
               'tool_tweezers', 'tool_screwdriver')
TABLES = ('light_table', 'wood', 'cutting_mat', 'paper')
LIGHT_COLOURS = {'warm': (1.0, 0.86, 0.70), 'neutral': (1.0, 0.98, 0.95),
                 'cool': (0.90, 0.95, 1.0)}
MAX_BEND_DEG = 215.0
MAX_TENSION_N = 8.95     # about 215 deg on one cable with the shipped model
BASE_POINT = np.array([0.0, 0.0, 0.005])


@dataclass
class Pose:
    """One frame's manipulator: the shape at mid-exposure and the poses across it."""

    tension_a_n: float
    tension_b_n: float
    tip_force_n: tuple[float, float, float]
    shape: Shape
    backbone: Backbone
    blur_mm: float = 0.0
    sweep: list[Backbone] = field(default_factory=list)   # poses across the exposure


@dataclass
class Frame:
    image: np.ndarray            # BGR uint8, as decoded from the camera's MJPG
    jpeg: bytes | None
    truth: dict


def parse_marker(text: str) -> Marker | None:
    """``none`` or ``dot|bead:colour:diameter_mm:offset_mm``."""
    if text == 'none':
        return None
    kind, colour, diameter, offset = text.split(':')
    return Marker(kind, colour, float(diameter) * 1e-3, float(offset) * 1e-3)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


# --- lights ---------------------------------------------------------------------------
def make_lighting(kind: str, rng: np.random.Generator, view_from: int, centre: np.ndarray,
                  room_up: np.ndarray) -> Lighting:
    """A lighting preset with its angles, lamp size, colour and ambient drawn."""
    def lamp(az: tuple, el: tuple, power: float) -> Light:
        a, e = np.radians(rng.uniform(*az)), np.radians(rng.uniform(*el))
        d = np.cos(e) * (np.sin(a) * np.array([1.0, 0, 0]) + np.cos(a) * np.array([0, 0, 1.0]))
        d += np.sin(e) * np.array([0.0, float(view_from), 0.0])
        colour = LIGHT_COLOURS[str(rng.choice(list(LIGHT_COLOURS)))]
        return Light(tuple(centre + rng.uniform(0.3, 0.5) * d), power * rng.uniform(0.85, 1.15),
                     colour, rng.uniform(0.006, 0.02))
    ambient = rng.uniform(0.2, 0.4)
    if kind == 'upper_left':
        lights = (lamp((-60, -30), (35, 60), 1.0),)
    elif kind == 'overhead':
        lights = (lamp((-15, 15), (40, 60), 1.0),)
    elif kind == 'right':
        lights = (lamp((30, 70), (30, 50), 1.0),)
    elif kind == 'low_grazing':
        side = float(rng.choice([-1.0, 1.0]))
        lights = (lamp(tuple(sorted((side * 70, side * 100))), (15, 25), 1.1),)
    elif kind == 'two_lamps':
        lights = (lamp((-60, -35), (35, 50), 0.7), lamp((35, 60), (30, 50), 0.5))
    elif kind == 'backlit':
        lights = (lamp((-20, 20), (55, 70), 0.25),)
        ambient = rng.uniform(0.1, 0.18)
    else:
        raise ValueError(f'unknown light preset {kind!r} (one of {", ".join(LIGHTS)})')
    return Lighting(lights, ambient, tuple(room_up), tuple(centre),
                    tuple(rng.uniform([-0.8, -0.8, 0.5], [0.8, 0.8, 1.0])))


# --- shapes ---------------------------------------------------------------------------
class ShapeSampler:
    def __init__(self, spec: SetupSpec, params: ManipulatorParameters, holder_half_m: float,
                 rng: np.random.Generator) -> None:
        self.spec = spec
        self.params = params
        self.model = ScanModel(params)
        self.holder_half = holder_half_m
        self.rng = rng

    def _loads(self) -> tuple[float, float, tuple[float, float, float]]:
        rng, bends = self.rng, self.spec.bends
        if bends == 'curls':
            tension = rng.uniform(6.5, MAX_TENSION_N)
        elif self.spec.framing == 'tight_top':
            tension = rng.uniform(0.0, 2.5)
        else:
            tension = rng.uniform(0.0, MAX_TENSION_N)
        side = {'positive': 0, 'negative': 1}.get(bends, int(rng.integers(0, 2)))
        other = rng.uniform(0.0, 1.0) if rng.random() < 0.2 else 0.0
        ta, tb = (tension, other) if side == 0 else (other, tension)
        force = (0.0, 0.0, 0.0)
        if rng.random() < 0.3:
            force = (rng.uniform(-0.12, 0.12), 0.0, rng.uniform(-0.08, 0.04))
        return ta, tb, force

    def _acceptable(self, backbone: Backbone, shape: Shape) -> bool:
        if not shape.converged or abs(np.degrees(shape.bending_angle_rad)) > MAX_BEND_DEG:
            return False
        pts = backbone.line.points[backbone.line.s >= 0.0]
        low = pts[:, 1] < 0.0015
        r = self.params.tubes[0].outer_radius_m
        if np.any(np.abs(pts[low, 0]) < self.holder_half + r + 5e-4):
            return False    # would run into the holder
        return True

    def solve(self, ta: float, tb: float, force: tuple, initial: Shape | None = None
              ) -> tuple[Shape, Backbone]:
        shape = self.model.solve(tension_a_n=ta, tension_b_n=tb, tip_force_n=force,
                                 initial=initial)
        return shape, backbone_from_shape(shape, self.params)

    def draw(self) -> Pose:
        for _ in range(200):
            ta, tb, force = self._loads()
            try:
                shape, backbone = self.solve(ta, tb, force)
            except SolveError:
                continue
            if self._acceptable(backbone, shape):
                return Pose(ta, tb, force, shape, backbone)
        raise RuntimeError(f'{self.spec.name}: no acceptable shape in 200 draws')

    def add_blur(self, pose: Pose, blur_mm: float, poses: int) -> Pose:
        """Poses across the exposure: the driving tension swept symmetrically about the
        frame's, so that the tip moves ``blur_mm`` during it."""
        driving = 0 if pose.tension_a_n >= pose.tension_b_n else 1
        step = 0.05

        def with_tension(delta: float) -> tuple[Shape, Backbone]:
            ta = pose.tension_a_n + (delta if driving == 0 else 0.0)
            tb = pose.tension_b_n + (delta if driving == 1 else 0.0)
            return self.solve(max(ta, 0.0), max(tb, 0.0), pose.tip_force_n, pose.shape)
        try:
            drive = max(pose.tension_a_n, pose.tension_b_n)
            probe = with_tension(step if drive < MAX_TENSION_N - step else -step)[1]
            rate = np.linalg.norm(probe.tip - pose.backbone.tip) / step * 1000.0   # mm/N
            span = min(blur_mm / max(rate, 1e-6), 1.5)
            centre = float(np.clip(0.0, -drive + span / 2, MAX_TENSION_N - drive - span / 2))
            sweep = [with_tension(centre + d)[1]
                     for d in np.linspace(-span / 2, span / 2, poses)]
        except SolveError:
            return pose
        if centre != 0.0:
            mid_shape, mid = with_tension(centre)
            pose = Pose(pose.tension_a_n + (centre if driving == 0 else 0.0),
                        pose.tension_b_n + (centre if driving == 1 else 0.0),
                        pose.tip_force_n, mid_shape, mid)
        pose.sweep = sweep
        pose.blur_mm = float(np.linalg.norm(sweep[-1].tip - sweep[0].tip) * 1000.0)
        return pose


# --- the session ----------------------------------------------------------------------
@dataclass
class Session:
    spec: SetupSpec
    params: ManipulatorParameters
    camera: PinholeCamera
    lighting: Lighting
    background: BackgroundSpec
    statics: list
    poses: list[Pose]
    sensor: SensorSpec
    marker: Marker | None
    samples: int
    noise_seed: int
    stage: Stage | None = None
    front_cables: list = field(default_factory=list)

    @property
    def material(self) -> Material:
        return TUBES[self.spec.material]

    def manipulator(self, backbone: Backbone) -> Manipulator:
        return Manipulator(backbone, self.params, self.material, TUBE_NOTCHES[self.spec.material],
                           self.marker, view_dir=self.camera.forward)

    def ensure_stage(self) -> Stage:
        if self.stage is None:
            self.stage = Stage(self.camera, self.lighting, self.background, self.statics,
                               self.samples)
        return self.stage

    def frame(self, index: int, sensor: SensorSpec | None = None) -> Frame:
        """Render frame ``index`` with its ground truth."""
        stage = self.ensure_stage()
        pose = self.poses[index]
        sweep = pose.sweep or [pose.backbone]
        radiance = stage.radiance([[self.manipulator(b)] for b in sweep])
        rng = np.random.default_rng([self.noise_seed, index])
        image, jpeg = capture(radiance, sensor or self.frame_sensor(index), self.camera.fx, rng)
        return Frame(image, jpeg, self.truth(index))

    def frame_sensor(self, index: int) -> SensorSpec:
        rng = np.random.default_rng([self.noise_seed, index, 1])
        q = int(rng.integers(self.spec.jpeg[0], self.spec.jpeg[1] + 1))
        return SensorSpec(**{**self.sensor.__dict__, 'jpeg_quality': q})

    def truth(self, index: int) -> dict:
        pose = self.poses[index]
        bb = pose.backbone
        man = self.manipulator(bb)
        cam = self.camera
        tip3 = np.array([bb.tip[0], 0.0, bb.tip[1]])
        out = {
            'tip_m': [float(v) for v in bb.tip],
            'tip_tangent': [float(v) for v in bb.tip_tangent],
            'backbone_m': np.round(bb.truth_polyline(), 9).tolist(),
            'backbone_39_m': np.round(bb.evenly(39), 9).tolist(),
            'length_m': float(bb.length),
            'tip_px': [float(v) for v in cam.project(tip3.reshape(1, 3))[0]],
            'base_px': [float(v) for v in cam.project(BASE_POINT.reshape(1, 3))[0]],
            'bending_deg': float(np.degrees(pose.shape.bending_angle_rad)),
            'tension_a_n': float(pose.tension_a_n),
            'tension_b_n': float(pose.tension_b_n),
            'tip_force_n': [float(v) for v in pose.tip_force_n],
            'motion_blur_mm': float(pose.blur_mm),
            'marker': None,
        }
        out.update(border_distances(cam, bb, self.params.tubes[0].outer_radius_m))
        if self.marker is not None:
            centre = man.marker_axis_point()
            out['marker'] = {
                'kind': self.marker.kind, 'colour': self.marker.colour,
                'diameter_m': self.marker.diameter_m, 'offset_m': self.marker.offset_m,
                'centre_m': [float(v) for v in centre],
                'surface_centre_m': [float(v) for v in man.marker_centre3],
                'centre_px': [float(v) for v in cam.project(man.marker_centre3.reshape(1, 3))[0]],
            }
        return out


def silhouette_points(backbone: Backbone, radius: float) -> np.ndarray:
    """(k, 3) points on the tube's outline in the bending plane, both sides and the end."""
    line = backbone.line
    keep = line.s[:-1] >= 0.0
    pts = line.points[:-1][keep]
    nrm = line.normals[keep]
    tip = backbone.tip
    t = backbone.tip_tangent
    end = tip + np.outer(np.linspace(-1, 1, 9), [t[1], -t[0]]) * radius
    xz = np.vstack([pts + radius * nrm, pts - radius * nrm, end])
    return np.column_stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]])


def border_distances(cam: PinholeCamera, backbone: Backbone, radius: float) -> dict:
    """How close the tube comes to the image border, in mm at the plane."""
    px = cam.project(silhouette_points(backbone, radius))
    margin = np.minimum.reduce([px[:, 0] + 0.5, cam.width - 0.5 - px[:, 0],
                                px[:, 1] + 0.5, cam.height - 0.5 - px[:, 1]])
    tip3 = np.array([backbone.tip[0], 0.0, backbone.tip[1]])
    mm_per_px = 1000.0 / cam.px_per_m_at(tip3)
    return {'border_mm': float(margin.min() * mm_per_px),
            'tip_border_mm': float(margin[-9:].min() * mm_per_px)}


def _front_ok(cam: PinholeCamera, backbone: Backbone, cables: list[Canal]) -> bool:
    """A cable in front may hide a middle stretch of the tube (up to 7 mm), never its
    first 2 mm or its last 4 mm."""
    if not cables:
        return True
    line = backbone.line
    keep = line.s >= 0.0
    s = line.s[keep]
    tube = cam.project(line.points3d()[keep])
    hidden = np.zeros(len(s), bool)
    for cable in cables:
        c = cam.project(cable.line.points3d())
        r_px = cable.radius * cam.px_per_m_at(cable.line.points3d()[len(c) // 2]) + 3.0
        for start in range(0, len(c) - 1, 256):
            seg_a, seg_b = c[start:start + 256], c[start + 1:start + 257]
            n = min(len(seg_a), len(seg_b))
            a, b = seg_a[:n], seg_b[:n]
            ab = b - a
            rel = tube[:, None, :] - a[None]
            t = np.clip(np.einsum('mkd,kd->mk', rel, ab) / np.maximum((ab * ab).sum(1), 1e-12),
                        0, 1)
            d = np.linalg.norm(rel - t[..., None] * ab[None], axis=2).min(axis=1)
            hidden |= d < r_px
    if not hidden.any():
        return True
    hs = s[hidden]
    return hs.min() > 0.002 and hs.max() < backbone.length - 0.004 and np.ptp(hs) < 0.007


def _smooth_curve(rng: np.random.Generator, anchor: np.ndarray, direction: np.ndarray,
                  half_length: float, sag: float, step: float = 2.5e-4) -> np.ndarray:
    """A gently curved cable through ``anchor``."""
    d = _unit(direction)
    n = np.array([d[1], -d[0]])
    u = np.arange(-half_length, half_length + step, step)
    phase = rng.uniform(0, 2 * np.pi)
    bend = sag * np.sin(u / half_length * rng.uniform(1.0, 2.5) + phase)
    bend -= sag * np.sin(phase)
    return anchor + np.outer(u, d) + np.outer(bend, n)


def _place_distractors(spec: SetupSpec, rng: np.random.Generator, poses: list[Pose],
                       y_bg: float, view_centre: np.ndarray, view_size: np.ndarray,
                       front_sign: float) -> tuple[list, list[Ruler], list[Canal]]:
    """Objects for the distractor kinds of the spec; rulers on the table go into the
    background texture. ``front_sign``: the sign of y on the camera's side."""
    objects, rulers, front = [], [], []
    half = float(np.hypot(*view_size))
    behind = -front_sign
    for kind in spec.distractors:
        pose = poses[int(rng.integers(len(poses)))]
        line = pose.backbone.line
        if kind == 'ruler_table':
            cx = view_centre[0] + rng.uniform(-0.35, 0.35) * view_size[0]
            cz = view_centre[1] + rng.uniform(-0.3, 0.3) * view_size[1]
            angle = rng.uniform(60, 120) if rng.random() < 0.6 else rng.uniform(-25, 25)
            rulers.append(Ruler((cx, cz), angle, kind=str(rng.choice(['steel', 'white',
                                                                       'yellow']))))
        elif kind == 'ruler_plane':
            width, length = 0.016, 0.06
            x0 = rng.uniform(-0.015, 0.01)
            texture = _ruler_card(width, length)
            objects.append(Patch(np.array([x0, behind * rng.uniform(0.0028, 0.004), 0.0005]),
                                 np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]),
                                 (width, length), texture))
        elif kind in ('cable_behind', 'cable_over'):
            r = rng.uniform(0.001, 0.002)
            if kind == 'cable_over':
                y = front_sign * rng.uniform(0.004, 0.010)
                s = rng.uniform(0.012, 0.026)
                anchor = line.at([s])[0]
                tan = line.tangent_at(s)
                a = np.radians(rng.uniform(60, 120))
                direction = np.array([np.cos(a) * tan[0] - np.sin(a) * tan[1],
                                      np.sin(a) * tan[0] + np.cos(a) * tan[1]])
            else:
                y = behind * rng.uniform(0.0016 + r + 0.001, abs(y_bg) - r - 0.0005)
                anchor = line.at([rng.uniform(0.0, line.s[-1])])[0] + rng.uniform(-0.004, 0.004, 2)
                direction = rng.normal(size=2)
            pts = _smooth_curve(rng, anchor, direction, half, rng.uniform(0.002, 0.008))
            colour = str(rng.choice(list(CABLE_PLASTICS)))
            cable = Canal(Polyline(pts, y), r, CABLE_PLASTICS[colour], flat_ends=False)
            objects.append(cable)
            if kind == 'cable_over':
                front.append(cable)
        elif kind.startswith('tool_'):
            objects += _tool(kind, rng, pose.backbone, y_bg)
        else:
            raise ValueError(f'unknown distractor {kind!r} (one of {", ".join(DISTRACTORS)})')
    return objects, rulers, front


def _ruler_card(width: float, length: float) -> np.ndarray:
    from scan_ros.hardware.camera.scene.background import _ruler_texture
    tex = _ruler_texture(Ruler((0.0, 0.0), 90.0, length, width, 'white'), 10000.0)
    # texture rows run along v (the ruler's length, up the image)
    return np.ascontiguousarray(np.transpose(tex, (1, 0, 2))[::-1])


def _tool(kind: str, rng: np.random.Generator, backbone: Backbone, y_bg: float) -> list:
    """A tool lying on the background near the tip."""
    near = backbone.tip + rng.uniform(-0.008, 0.008, 2)
    a = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([d[1], -d[0]])
    sign = np.sign(y_bg)
    if kind == 'tool_allen':
        r = rng.uniform(0.001, 0.00125)
        long_arm, short_arm, bend_r = rng.uniform(0.03, 0.045), rng.uniform(0.012, 0.016), 0.003
        u = np.linspace(0, long_arm, 200)
        arm1 = near + np.outer(u, d)
        ang = np.linspace(0, np.pi / 2, 30)
        corner = near + long_arm * d + bend_r * (np.outer(np.sin(ang), d)
                                                  + np.outer(1 - np.cos(ang), n))
        end = corner[-1] + np.outer(np.linspace(0, short_arm, 60), n)
        pts = np.vstack([arm1[:-1], corner[:-1], end])
        return [Canal(Polyline(pts, y_bg - sign * r), r, BLACK_OXIDE)]
    if kind == 'tool_tweezers':
        r = 0.0006
        length = rng.uniform(0.07, 0.1)
        out = []
        for side in (-1.0, 1.0):
            u = np.linspace(0, length, 300)
            spread = side * (0.0006 + 0.006 * np.clip(u / length, 0, 1) ** 0.8)
            pts = near + np.outer(u, d) + np.outer(spread, n)
            out.append(Canal(Polyline(pts, y_bg - sign * r), r, STEEL))
        return out
    if kind == 'tool_screwdriver':
        r_shaft, r_handle = 0.0015, rng.uniform(0.005, 0.0065)
        shaft_len, handle_len = rng.uniform(0.04, 0.06), 0.05
        shaft = near + np.outer(np.linspace(0, shaft_len, 200), d)
        handle = near + np.outer(np.linspace(shaft_len, shaft_len + handle_len, 120), d)
        colour = str(rng.choice(['red', 'yellow', 'orange', 'black']))
        plastic = CABLE_PLASTICS[colour]
        return [Canal(Polyline(shaft, y_bg - sign * r_handle), r_shaft, STEEL),
                Canal(Polyline(handle, y_bg - sign * r_handle), r_handle, plastic)]
    raise ValueError(f'unknown tool {kind!r}')


def _holder(kind: str) -> tuple[list, float]:
    """The holder objects and the half width of the block below z = 0."""
    if kind == 'aluminium':
        return [Box(np.array([-0.006, -0.006, -0.03]), np.array([0.006, 0.006, 0.0]),
                    ALUMINIUM, 'brushed')], 0.006
    if kind == 'black_pla':
        return [Box(np.array([-0.007, -0.007, -0.03]), np.array([0.007, 0.007, 0.0]),
                    BLACK_PLASTIC, 'layers')], 0.007
    if kind == 'collar':
        axis = np.column_stack([np.zeros(21), np.linspace(0.0, 0.005, 21)])
        collar = Canal(Polyline(axis, 0.0), 0.0035, ALUMINIUM, flat_ends=True,
                       hole_radius=0.0016)
        return [Box(np.array([-0.006, -0.006, -0.03]), np.array([0.006, 0.006, 0.0]),
                    ALUMINIUM, 'brushed'), collar], 0.006
    raise ValueError(f'unknown holder {kind!r} (aluminium, black_pla, collar)')


def _lens(kind: str, rng: np.random.Generator) -> tuple:
    if kind == 'none':
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    if kind == 'mild':
        return (rng.uniform(-0.08, -0.03), rng.uniform(0.0, 0.04), 0.0, 0.0, 0.0)
    if kind == 'strong':
        return (rng.uniform(-0.25, -0.15), rng.uniform(0.03, 0.09), rng.uniform(-5e-4, 5e-4),
                rng.uniform(-5e-4, 5e-4), 0.0)
    if kind == 'pincushion':
        return (rng.uniform(0.06, 0.12), rng.uniform(-0.02, 0.02), 0.0, 0.0, 0.0)
    raise ValueError(f'unknown lens {kind!r} (none, mild, strong, pincushion)')


def _frame_camera(spec: SetupSpec, rng: np.random.Generator, poses: list[Pose], radius: float
                  ) -> PinholeCamera:
    """Aim the camera so every frame's tube is in view (the tip close to one border when
    the framing says so)."""
    w, h = spec.resolution
    pts = np.vstack([silhouette_points(p.backbone, radius)[:, [0, 2]] for p in poses]
                    + [np.array([[-0.006, -0.008], [0.006, 0.006]])])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    roll = spec.roll_deg + rng.uniform(-spec.roll_jitter_deg, spec.roll_jitter_deg)
    sideways = abs(((spec.roll_deg + 45) % 180) - 45) > 45       # tube across the image
    img_w, img_h = (h, w) if sideways else (w, h)                # along x, along z
    ppm_range = (11000.0, 17000.0) if w >= 1000 else (7000.0, 11000.0)
    ppm = rng.uniform(*ppm_range)
    pad = rng.uniform(0.004, 0.008)
    tight = rng.uniform(0.0008, 0.003)
    need = (hi - lo) + 2 * pad
    ppm = min(ppm, img_w / need[0], img_h / need[1])
    tilt_mag = rng.uniform(*spec.tilt_deg)
    tilt_dir = rng.uniform(0, 2 * np.pi)
    tilt = (tilt_mag * np.cos(tilt_dir), tilt_mag * np.sin(tilt_dir))
    dist = _lens(spec.lens, rng)
    distance = rng.uniform(0.18, 0.35)
    offset_px = tuple(rng.uniform(-12, 12, 2))
    for _ in range(40):
        view = np.array([img_w, img_h]) / ppm
        centre = (lo + hi) / 2
        if spec.framing == 'tight_right':
            centre[0] = hi[0] + tight - view[0] / 2
        elif spec.framing == 'tight_left':
            centre[0] = lo[0] - tight + view[0] / 2
        elif spec.framing == 'tight_top':
            centre[1] = hi[1] + tight - view[1] / 2
        cam = PinholeCamera.aimed(w, h, np.array([centre[0], 0.0, centre[1]]), distance,
                                  w / ppm, spec.view_from, tilt, roll, dist, offset_px)
        margins = [border_distances(cam, p.backbone, radius)['border_mm'] for p in poses]
        if min(margins) > 0.5:
            return cam
        if spec.framing != 'centred' and min(margins) > 0.0:
            tight += 0.0004
        else:
            ppm *= 0.97
    raise RuntimeError(f'{spec.name}: cannot frame the shapes in the image')


def _sensor(spec: SetupSpec, rng: np.random.Generator, lighting: Lighting) -> SensorSpec:
    noisy = spec.noise == 'high'
    colour = np.mean([np.asarray(light.colour) for light in lighting.lights], axis=0)
    wb = tuple(float(v) for v in (colour[1] / colour) ** 0.8 * rng.uniform(0.97, 1.03, 3))
    return SensorSpec(
        exposure=1.0, lens_blur_px=rng.uniform(0.45, 0.85), chromatic_px=rng.uniform(0.1, 0.5),
        vignetting=rng.uniform(0.15, 0.45),
        full_well=rng.uniform(1200, 2200) if noisy else rng.uniform(4000, 8000),
        read_noise=rng.uniform(6, 10) if noisy else rng.uniform(2, 4), white_balance=wb,
        saturation=rng.uniform(1.0, 1.3), sharpen=rng.uniform(0.3, 0.9),
        jpeg_quality=int(np.mean(spec.jpeg)))


def _auto_exposure(stage: Stage, sensor: SensorSpec, rng: np.random.Generator) -> SensorSpec:
    """Exposure as a camera's auto exposure settles on the empty scene: the mean of the
    image centre at mid grey, within the camera's gain range."""
    img = stage.static_bg
    h, w = img.shape[:2]
    centre = img[h // 5: 4 * h // 5, w // 5: 4 * w // 5]
    weights = np.array([0.2126, 0.7152, 0.0722], np.float32)
    lum = float(np.mean(centre @ weights))
    key = stage.lighting.lights[0].power + stage.lighting.ambient
    white = 0.8 * key
    if stage.background.spec.kind == 'lightbox':    # the brightest thing is the panel
        white = max(white, float(np.percentile(centre @ weights, 99)))
    target = rng.uniform(0.16, 0.24)
    exposure = float(np.clip(target / max(lum, 1e-6), 0.45 / white, 2.2 / white))
    return SensorSpec(**{**sensor.__dict__, 'exposure': exposure})


def build(spec: SetupSpec, samples: int = 8, params: ManipulatorParameters | None = None,
          render: bool = True) -> Session:
    """Draw a session from its spec (deterministic in ``spec.seed``)."""
    params = params or load_parameters()
    rng = np.random.default_rng(spec.seed)
    radius = params.tubes[0].outer_radius_m
    holder, holder_half = _holder(spec.holder)
    sampler = ShapeSampler(spec, params, holder_half, rng)
    poses = [sampler.draw() for _ in range(spec.frames)]
    cam = _frame_camera(spec, rng, poses, radius)
    for i, pose in enumerate(poses):
        if rng.random() < spec.blur_fraction:
            poses[i] = sampler.add_blur(pose, rng.uniform(*spec.blur_mm), min(samples, 8))
    y_bg = -spec.view_from * rng.uniform(*spec.background_offset_mm) * 1e-3
    front_sign = float(spec.view_from)
    room_up = np.array([0.0, front_sign, 0.0]) if spec.background in TABLES else \
        np.array([0.0, 0.0, 1.0])
    centre = np.array([0.0, 0.0, 0.02])
    lighting = make_lighting(spec.light, rng, spec.view_from, centre, room_up)
    pts = np.vstack([p.backbone.line.points for p in poses])
    view_size = np.array([cam.width, cam.height]) / cam.px_per_m_at(np.array([0.0, 0.0, 0.02]))
    view_centre = (pts.min(axis=0) + pts.max(axis=0)) / 2
    objects, rulers, front = _place_distractors(spec, rng, poses, y_bg, view_centre, view_size,
                                                front_sign)
    for i, pose in enumerate(poses):
        for _ in range(100):
            if _front_ok(cam, pose.backbone, front) and \
                    border_distances(cam, pose.backbone, radius)['border_mm'] > 0.5:
                break
            pose = sampler.draw()
        poses[i] = pose
    tint = tuple(rng.uniform(0.92, 1.06, 3))
    background = BackgroundSpec(spec.background, y_bg, int(rng.integers(1 << 30)), tint,
                                tuple(rulers))
    sensor = _sensor(spec, rng, lighting)
    marker = parse_marker(spec.marker)
    session = Session(spec, params, cam, lighting, background, holder + objects, poses, sensor,
                      marker, samples, int(rng.integers(1 << 30)), front_cables=front)
    if render:
        stage = session.ensure_stage()
        session.sensor = _auto_exposure(stage, sensor, rng)
    return session
