"""Static model of the SCAN manipulator (paper Sections II-B and II-C), pure numpy/scipy.

Decisions where the paper is mistyped or inconsistent (details in each module):

* Eq. 2 ``p_1`` -> ``p_i``; Eq. 3 ``F`` -> ``F_i``; Eq. 11 ``theta`` -> ``beta_i`` (beam.py).
* Eqs. 5/6/8/10: derived from the geometry with consistent frames (joint.py).
* Eq. 14 range i = 1 ... (n-1)/2, Eq. 15 ``mu_i`` -> ``mu``; knot wrap angles from the
  deformed geometry (manipulator.py).
* Eqs. 18-19: the backbone height belongs in each joint transform and the disk translation
  inside the product (manipulator.py).
* Parallel pivots: the paper says the CCAFP's two parallel couples halve a planar CAFP's
  displacement. Taken literally (``pivots_per_joint: 2``) the joint is 109 N mm/rad at the
  paper's E = 67 GPa, far stiffer than its FEA (45.5) and its experiments (about 65) show
  (docs/model.md). We ship ``pivots_per_joint: 1`` (one planar CAFP of the two tubes' beams
  per joint: 65.4 N mm/rad with the Eq. 11 sections at the fitted E); the literal reading
  stays selectable and, with half the modulus (40.1 GPa), predicts exactly the same.
* E and cable radius: the paper gives no cable radius, and its E = 67 GPa was calibrated
  with its own model. Both are fitted, friction kept at the paper's 0.08, to its 172 deg at
  7 N and its lateral tip displacements (along the force, the paper's "X displacement")
  23.87 / 26.61 mm at 0.3 / 0.4 N (``scan_model calibrate config/paper_points.csv --fit
  modulus,radius``): E = 80.2 GPa, r = 1.61 mm give 172.2 deg and 24.04 / 26.42 mm
  (+0.7 % / -0.7 %). One angle cannot tell friction from the radius (calibrate says so).
* The inverse (inverse.py): the tensions for a bending angle or the reachable tip nearest to
  a point, within the tension and strain limits.

Usage::

    from scan_ros.model import InverseModel, ScanModel, load_parameters
    model = ScanModel(load_parameters())
    shape = model.solve(tension_a_n=7.0)
    shape.bending_angle_rad, shape.tip_position_m
    inverse = InverseModel(model, tension_limit_n=10.0)
    goal = inverse.for_angle(1.5, inverse.load_case(pretension_n=0.5))
    goal.tension_a_n, goal.tension_b_n
"""

from scan_ros.model.inverse import InverseModel, InverseSolution, LoadCase, UnreachableGoalError
from scan_ros.model.manipulator import ScanModel, SolveError, TensionSensitivity
from scan_ros.model.parameters import (
                                       ManipulatorParameters,
                                       ParameterError,
                                       TubeParameters,
                                       load_parameters,
                                       parameters_from_mapping,
)
from scan_ros.model.shape import Shape

__all__ = ['InverseModel', 'InverseSolution', 'LoadCase', 'ManipulatorParameters',
           'ParameterError', 'ScanModel', 'Shape', 'SolveError', 'TensionSensitivity',
           'TubeParameters', 'UnreachableGoalError', 'load_parameters',
           'parameters_from_mapping']
