"""The two splits of the realistic validation set: what each camera set-up looks like.

A set-up is one bench session: a camera that stays put (and is calibrated once), one
manipulator (tube material, marker), one background, lights and clutter; its frames show
the manipulator in different shapes. Everything not fixed here (light angles within the
preset, tilt direction, tensions, distractor placement, noise) is drawn from the set-up's
seed, so the whole set is reproducible.

``tune`` is for tuning the tracker. ``held_out`` must never be tuned on: it has its own
seeds and, on purpose, conditions that do not occur in ``tune`` at all:

* tube material. tune: amber, white, black (sleeved), bare nitinol (open notches).
  held_out: blue (sleeved), oxidised nitinol, a black-painted notched tube; amber and white
  only on backgrounds tune never has.
* background. tune: light table, dark cloth, wood, grey foam. held_out: cutting mat (grid
  lines), optical breadboard (hole pattern), printed paper, a back-lit light box.
* key light. tune: upper left or overhead, 35-60 deg above the plane. held_out: from the
  right, low and grazing (15-25 deg), two lamps (two shadows), back light.
* camera. tune: tilted 0-2.5 deg, rolled +-2 deg, from the -y side; lens undistorted or mild
  barrel. held_out: tilted 2.5-5 deg, rolled +-4 deg, one rolled 90 deg (the tube across
  the image), one from the +y side (+x on the left); strong barrel or pincushion lens.
* distractors. tune: ruler on the table, a cable behind the tube, a hex key on the table.
  held_out: a cable over the tube (hiding part of it), a ruler in the bending plane next
  to the tube, tweezers, a screwdriver, two cables.
* holder. tune: aluminium block, collar. held_out: black 3D-printed block.
* markers. tune: red or green dot 2 mm, 1 mm behind the tip; red bead 3 mm.
  held_out: yellow or magenta dot 1.5 mm, 0.7 mm behind; green or cyan bead 2.5 mm.
* motion blur. tune: 25 % of frames, 0.3-0.8 mm. held_out: 35 %, 0.6-1.2 mm.
* sensor. tune: JPEG quality 80-92, low noise. held_out: JPEG quality 65-80, high gain.
* framing. tune: centred, or the tip near the right border. held_out: near the left or
  the top border.
"""

from __future__ import annotations

from dataclasses import dataclass

SPLITS = ('tune', 'held_out')


@dataclass(frozen=True)
class SetupSpec:
    """One camera set-up (a bench session). Ranges are (low, high) drawn per set-up."""

    name: str
    seed: int
    frames: int
    resolution: tuple[int, int]
    material: str                      # scene.shading.TUBES
    background: str                    # scene.background.KINDS
    light: str                         # session.LIGHTS
    tilt_deg: tuple[float, float]      # magnitude of the camera's tilt from square
    roll_deg: float = 0.0              # roll of the image about the optical axis (+- jitter)
    roll_jitter_deg: float = 2.0
    view_from: int = -1                # -1: camera on the -y side (+x right), +1: +y side
    lens: str = 'none'                 # none | mild | strong | pincushion
    distractors: tuple[str, ...] = ()  # session.DISTRACTORS
    holder: str = 'aluminium'          # aluminium | collar | black_pla
    marker: str = 'none'               # none | dot:colour:diameter_mm:offset_mm | bead:...
    bends: str = 'both'                # both | positive | negative | curls
    framing: str = 'centred'           # centred | tight_right | tight_left | tight_top
    blur_fraction: float = 0.25
    blur_mm: tuple[float, float] = (0.3, 0.8)
    jpeg: tuple[int, int] = (80, 92)
    noise: str = 'low'                 # low | high
    background_offset_mm: tuple[float, float] = (8.0, 30.0)


_T = dict(tilt_deg=(0.0, 2.5), roll_jitter_deg=2.0, blur_fraction=0.25, blur_mm=(0.3, 0.8),
          jpeg=(80, 92), noise='low')
_H = dict(tilt_deg=(2.5, 5.0), roll_jitter_deg=4.0, blur_fraction=0.35, blur_mm=(0.6, 1.2),
          jpeg=(65, 80), noise='high')

TUNE = (
    SetupSpec('t01_amber_table', 1001, 10, (1280, 720), 'amber', 'light_table', 'upper_left',
              distractors=('ruler_table',), **_T),
    SetupSpec('t02_white_cloth', 1002, 9, (640, 480), 'white', 'dark_cloth', 'overhead',
              distractors=('cable_behind',), holder='collar', **_T),
    SetupSpec('t03_nitinol_table', 1003, 9, (1280, 720), 'nitinol', 'light_table', 'overhead',
              lens='mild', **_T),
    SetupSpec('t04_black_wood', 1004, 9, (640, 480), 'black', 'wood', 'upper_left',
              distractors=('tool_allen',), **_T),
    SetupSpec('t05_amber_foam_dot', 1005, 9, (1280, 720), 'amber', 'grey_foam', 'upper_left',
              marker='dot:red:2.0:-1.0', distractors=('cable_behind',), **_T),
    SetupSpec('t06_nitinol_cloth', 1006, 9, (640, 480), 'nitinol', 'dark_cloth', 'upper_left',
              bends='curls', holder='collar', **_T),
    SetupSpec('t07_white_wood_dot', 1007, 9, (640, 480), 'white', 'wood', 'overhead',
              marker='dot:green:2.0:-1.0', lens='mild', **_T),
    SetupSpec('t08_black_table_bead', 1008, 9, (1280, 720), 'black', 'light_table', 'overhead',
              marker='bead:red:3.0:1.0', distractors=('ruler_table', 'cable_behind'), **_T),
    SetupSpec('t09_amber_cloth_edge', 1009, 9, (640, 480), 'amber', 'dark_cloth', 'upper_left',
              bends='positive', framing='tight_right', **_T),
    SetupSpec('t10_nitinol_wood_bead', 1010, 9, (640, 480), 'nitinol', 'wood', 'upper_left',
              marker='bead:red:3.0:1.0', distractors=('tool_allen',), **_T),
    SetupSpec('t11_white_foam_curls', 1011, 9, (1280, 720), 'white', 'grey_foam', 'overhead',
              bends='curls', distractors=('ruler_table',), holder='collar', **_T),
    SetupSpec('t12_black_cloth_dot', 1012, 9, (640, 480), 'black', 'dark_cloth', 'overhead',
              marker='dot:green:2.0:-1.0', distractors=('cable_behind',), **_T),
    SetupSpec('t13_amber_table_edge', 1013, 11, (1280, 720), 'amber', 'light_table',
              'upper_left', bends='positive', framing='tight_right', lens='mild', **_T),
)

HELD_OUT = (
    SetupSpec('h01_blue_mat', 5001, 10, (1280, 720), 'blue', 'cutting_mat', 'right',
              distractors=('cable_over',), holder='black_pla', **_H),
    SetupSpec('h02_oxide_breadboard', 5002, 9, (640, 480), 'nitinol_oxide', 'breadboard',
              'low_grazing', lens='strong', holder='black_pla', **_H),
    SetupSpec('h03_amber_paper', 5003, 9, (1280, 720), 'amber', 'paper', 'two_lamps',
              distractors=('ruler_plane',), holder='black_pla', **_H),
    SetupSpec('h04_blackpaint_lightbox', 5004, 9, (640, 480), 'black_paint', 'lightbox',
              'backlit', holder='black_pla', **_H),
    SetupSpec('h05_blue_paper_dot', 5005, 9, (640, 480), 'blue', 'paper', 'right',
              marker='dot:yellow:1.5:-0.7', distractors=('tool_tweezers',), holder='black_pla',
              **_H),
    SetupSpec('h06_white_breadboard_rolled', 5006, 9, (1280, 720), 'white', 'breadboard',
              'two_lamps', roll_deg=90.0, distractors=('cable_over',), holder='black_pla', **_H),
    SetupSpec('h07_oxide_mat_bead', 5007, 9, (640, 480), 'nitinol_oxide', 'cutting_mat',
              'right', marker='bead:green:2.5:0.8', lens='pincushion', holder='black_pla', **_H),
    SetupSpec('h08_amber_breadboard_back', 5008, 9, (1280, 720), 'amber', 'breadboard',
              'low_grazing', view_from=1, distractors=('tool_screwdriver',), holder='black_pla',
              **_H),
    SetupSpec('h09_blue_lightbox_edge', 5009, 9, (640, 480), 'blue', 'lightbox', 'backlit',
              bends='negative', framing='tight_left', holder='black_pla', **_H),
    SetupSpec('h10_blackpaint_paper_curls', 5010, 9, (1280, 720), 'black_paint', 'paper',
              'right', bends='curls', distractors=('cable_over', 'cable_behind'),
              holder='black_pla', **_H),
    SetupSpec('h11_white_mat_dot', 5011, 9, (640, 480), 'white', 'cutting_mat', 'two_lamps',
              marker='dot:magenta:1.5:-0.7', lens='strong', holder='black_pla', **_H),
    SetupSpec('h12_blue_breadboard_bead', 5012, 9, (1280, 720), 'blue', 'breadboard', 'right',
              marker='bead:cyan:2.5:0.8', distractors=('ruler_plane',), holder='black_pla', **_H),
    SetupSpec('h13_amber_mat_top', 5013, 11, (640, 480), 'amber', 'cutting_mat', 'low_grazing',
              framing='tight_top', distractors=('tool_tweezers',), holder='black_pla', **_H),
)


def setups(split: str) -> tuple[SetupSpec, ...]:
    if split == 'tune':
        return TUNE
    if split == 'held_out':
        return HELD_OUT
    raise ValueError(f'unknown split {split!r} (one of {", ".join(SPLITS)})')
