"""The simulated rig's cable solver recovers from a stale compliance estimate.

In a tip_targets demo run the Broyden estimate of dS/dT, updated by a secant taken while
a cable went slack, ended ~300 times too compliant (0.3 m/N against ~1 mm/N). Its Newton
steps were then too short to converge in the iterations allowed: the cable pulled in 15 mm
and its simulated tension stayed at 0 N. The solver now restarts from its initial estimate
when a solve does not converge.
"""

from __future__ import annotations

import numpy as np
import pytest

from scan_ros.hardware.sim.cable_solver import CableSolver
from scan_ros.model import ScanModel, load_parameters


@pytest.fixture(scope='module')
def model():
    return ScanModel(load_parameters())


@pytest.mark.parametrize('stale', [0.3, 1.0])
def test_a_stale_compliance_estimate_does_not_stall_the_tension(model, stale):
    x = np.array([2.0e-3, 0.0])                 # cable a pulled 2 mm: well taut
    reference = CableSolver(model, 3000.0)
    expected = reference.solve(x)
    assert reference.status.converged and expected[0] > 1.0
    solver = CableSolver(model, 3000.0)
    solver._compliance = np.diag([stale, stale])     # what the slack secant left
    got = solver.solve(x)
    assert solver.status.converged, solver.status.last_error
    assert got == pytest.approx(expected, abs=1e-3)
    # and it keeps tracking the pull from there
    more = solver.solve(x + np.array([0.5e-3, 0.0]))
    assert solver.status.converged and more[0] > got[0] + 0.3
