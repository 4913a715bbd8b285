"""Static model of the SCAN manipulator (paper Sections II-B and II-C), pure numpy/scipy.

Decisions where the paper is mistyped or inconsistent (details in each module):

* Eq. 2 ``p_1`` -> ``p_i``; Eq. 3 ``F`` -> ``F_i``; Eq. 11 ``theta`` -> ``beta_i`` (beam.py).
* Eqs. 5/6/8/10: derived from the geometry with consistent frames (joint.py).
* Eq. 14 range i = 1 ... (n-1)/2, Eq. 15 ``mu_i`` -> ``mu``; knot wrap angles from the
  deformed geometry (manipulator.py).
* Eqs. 18-19: the backbone height belongs in each joint transform and the disk translation
  inside the product (manipulator.py).
* Parallel pivots: the paper says the CCAFP's two parallel couples halve a planar CAFP's
  displacement. Taken literally (``pivots_per_joint: 2``) the joint is 109 N mm/rad, about
  twice what the paper's own FEA (45.5) and lateral-load experiment (64-67 with this model)
  show (docs/model.md). We ship ``pivots_per_joint: 1`` (one planar CAFP of the two tubes'
  beams per joint, 54.7 N mm/rad with the Eq. 11 sections at E = 67 GPa), the reading
  closest to both the FEA and the experiments with the paper's calibrated E, and keep the
  literal reading selectable.
* Cable radius: not given in the paper. With the shipped friction 0.08 and E = 67 GPa, the
  radius that reproduces the measured 172 deg at 7 N is 1.33 mm; it is a calibration
  parameter (scan_model calibrate --fit-radius).

Usage::

    from scan_ros.model import ScanModel, load_parameters
    shape = ScanModel(load_parameters()).solve(tension_a_n=7.0)
    shape.bending_angle_rad, shape.tip_position_m
"""

from scan_ros.model.manipulator import ScanModel, SolveError
from scan_ros.model.parameters import (
                                       ManipulatorParameters,
                                       ParameterError,
                                       TubeParameters,
                                       load_parameters,
                                       parameters_from_mapping,
)
from scan_ros.model.shape import Shape

__all__ = ['ManipulatorParameters', 'ParameterError', 'ScanModel', 'Shape', 'SolveError',
           'TubeParameters', 'load_parameters', 'parameters_from_mapping']
