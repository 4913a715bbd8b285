"""Materials, lights and the shading model (linear RGB radiance, arbitrary units).

Diffuse (Lambert) from every light and a hemisphere ambient; a Blinn-Phong highlight of each
light; and a reflection of the room (a bright ceiling, a window, a dark floor) weighted by
Schlick's Fresnel term: strong and tinted for metals (bare nitinol, steel), weak and white
for plastics and paint, so that plastic tubes get bright rims and metal tubes the bright and
dark bands along their length that a real metal tube shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Material:
    albedo: tuple[float, float, float]            # diffuse reflectance, linear RGB
    specular: float = 0.3                          # strength of a light's highlight
    shininess: float = 40.0                        # Blinn-Phong exponent
    reflectance: float = 0.04                      # Fresnel F0 of the room reflection
    metal: bool = False                            # highlight and reflection take the tint
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)


# tubes: sleeved (heat-shrink) in colours, bare and oxidised nitinol, black paint
TUBES = {
    'amber': Material((0.62, 0.30, 0.04), 0.45, 60.0, 0.05),
    'blue': Material((0.03, 0.12, 0.45), 0.40, 50.0, 0.05),
    'white': Material((0.78, 0.78, 0.76), 0.30, 30.0, 0.04),
    'black': Material((0.025, 0.025, 0.028), 0.50, 70.0, 0.05),
    'nitinol': Material((0.10, 0.10, 0.10), 1.6, 90.0, 0.55, True, (0.60, 0.58, 0.55)),
    'nitinol_oxide': Material((0.06, 0.05, 0.045), 1.0, 60.0, 0.35, True, (0.45, 0.38, 0.30)),
    'black_paint': Material((0.03, 0.03, 0.03), 0.35, 25.0, 0.045),
}
TUBE_NOTCHES = {'amber': 'sleeve', 'blue': 'sleeve', 'white': 'sleeve', 'black': 'sleeve',
                'nitinol': 'open', 'nitinol_oxide': 'open', 'black_paint': 'open'}

PAINTS = {
    'red': (0.60, 0.03, 0.02), 'green': (0.04, 0.42, 0.06), 'blue': (0.02, 0.07, 0.55),
    'yellow': (0.75, 0.55, 0.02), 'magenta': (0.55, 0.03, 0.35), 'orange': (0.80, 0.22, 0.01),
    'cyan': (0.02, 0.45, 0.55),
}

STEEL = Material((0.12, 0.12, 0.12), 1.2, 50.0, 0.5, True, (0.62, 0.62, 0.62))
ALUMINIUM = Material((0.22, 0.22, 0.23), 0.5, 20.0, 0.25, True, (0.70, 0.70, 0.72))
BLACK_OXIDE = Material((0.03, 0.03, 0.03), 0.6, 40.0, 0.15, True, (0.35, 0.35, 0.35))
BLACK_PLASTIC = Material((0.03, 0.03, 0.035), 0.35, 30.0, 0.045)
CABLE_PLASTICS = {
    'black': Material((0.02, 0.02, 0.02), 0.40, 40.0, 0.045),
    'grey': Material((0.25, 0.25, 0.26), 0.30, 30.0, 0.04),
    'white': Material((0.70, 0.70, 0.68), 0.25, 30.0, 0.04),
    'red': Material((0.50, 0.03, 0.03), 0.35, 40.0, 0.045),
    'brown': Material((0.13, 0.06, 0.03), 0.35, 40.0, 0.045),
    'orange': Material((0.75, 0.25, 0.02), 0.35, 40.0, 0.045),
    'yellow': Material((0.70, 0.55, 0.05), 0.35, 40.0, 0.045),
}


@dataclass(frozen=True)
class Light:
    position_m: tuple[float, float, float]
    power: float                                   # irradiance at the workspace centre
    colour: tuple[float, float, float] = (1.0, 1.0, 1.0)
    radius_m: float = 0.01                         # size of the lamp (soft shadow edges)


@dataclass(frozen=True)
class Lighting:
    lights: tuple[Light, ...]
    ambient: float = 0.15                          # hemisphere ambient irradiance
    room_up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    centre_m: tuple[float, float, float] = (0.0, 0.0, 0.02)
    window_m: tuple[float, float, float] = (-0.6, -0.4, 0.8)  # a bright window in the room

    def irradiance(self, light: Light, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Unit directions to the light (..., 3) and its irradiance (...) at points."""
        d = np.asarray(light.position_m) - points
        dist2 = np.sum(d * d, axis=-1)
        ref = np.asarray(light.position_m) - np.asarray(self.centre_m)
        e = light.power * float(np.dot(ref, ref)) / dist2
        return d / np.sqrt(dist2)[..., None], e


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    if b.ndim == 1:
        return a @ b
    return np.einsum('...d,...d->...', a, b)


def environment(lighting: Lighting, r: np.ndarray) -> np.ndarray:
    """Radiance of the room seen along unit directions ``r`` (..., 3) -> (...)."""
    up = np.asarray(lighting.room_up, np.float32)
    h = _dot(r, up)
    sky = 0.35 * lighting.ambient / 0.15 * np.clip(0.15 + 0.85 * h, 0.03, 1.0)
    w = np.asarray(lighting.window_m, np.float32)
    w = w / np.linalg.norm(w)
    window = 2.5 * np.clip((_dot(r, w) - 0.85) / 0.1, 0.0, 1.0)
    return sky + window


def shade(normal: np.ndarray, view: np.ndarray, points: np.ndarray, albedo: np.ndarray,
          mat: Material, lighting: Lighting, visibility: list[np.ndarray] | None = None,
          specular_scale: np.ndarray | float = 1.0) -> np.ndarray:
    """Radiance (..., 3) of surface points with unit ``normal`` seen along ``view`` (unit,
    toward the camera). ``visibility``: per light, 0-1 arrays (shadowing)."""
    normal = np.asarray(normal, np.float32)
    view = np.asarray(view, np.float32)
    albedo = np.asarray(albedo, np.float32)
    up = np.asarray(lighting.room_up, np.float32)
    n_dot_v = np.clip(_dot(normal, view), 0.0, 1.0)
    amb = lighting.ambient * (0.55 + 0.45 * _dot(normal, up))
    diffuse = np.repeat(amb[..., None], 3, axis=-1)
    spec = np.zeros(normal.shape[:-1] + (3,), np.float32)
    for k, light in enumerate(lighting.lights):
        ldir, e = lighting.irradiance(light, points)
        ldir, e = ldir.astype(np.float32), e.astype(np.float32)
        vis = 1.0 if visibility is None else visibility[k]
        colour = np.asarray(light.colour, np.float32)
        n_dot_l = np.clip(_dot(normal, ldir), 0.0, None)
        diffuse += (e * n_dot_l * vis)[..., None] * colour
        half = ldir + view
        half /= np.linalg.norm(half, axis=-1, keepdims=True)
        n_dot_h = np.clip(_dot(normal, half), 0.0, 1.0)
        norm = (mat.shininess + 8.0) / 8.0
        spec += (e * vis * norm * n_dot_h ** mat.shininess * (n_dot_l > 0))[..., None] * colour
    refl = 2.0 * n_dot_v[..., None] * normal - view
    fresnel = mat.reflectance + (1.0 - mat.reflectance) * (1.0 - n_dot_v) ** 5
    env = environment(lighting, refl) * fresnel
    tint = np.asarray(mat.tint if mat.metal else (1.0, 1.0, 1.0), np.float32)
    body = albedo * diffuse
    scale = np.asarray(specular_scale, np.float32)
    gloss = mat.specular * (scale[..., None] if scale.ndim else scale) * spec
    return body + (gloss + env[..., None]) * tint
