"""A small explicit planar stand-in for ScanModel, to test the simulated rig's logic fast.

Linear joints, cables at a fixed offset, friction as a linear loss of tension along the
cable whose sign follows ``sliding``, and a tip force with straight-geometry lever arms.
It is not the paper's model (test_sim_world.py also runs the physics on the real one); it
only has to be monotonic, hysteretic and able to fail on demand.
"""

from __future__ import annotations

import numpy as np

from scan_ros.model.shape import Shape


class FakeSolveError(ValueError):
    pass


class FakeModel:
    def __init__(self, joints: int = 19, joint_stiffness_nm: float = 0.06,
                 cable_offset_m: float = 1.6e-3, pitch_m: float = 2.0e-3,
                 friction: float = 0.08, fail_above_n: float = float('inf')) -> None:
        self.n = joints
        self.k = joint_stiffness_nm
        self.r = cable_offset_m
        self.h = pitch_m
        self.mu = friction
        self.fail_above_n = fail_above_n
        self.calls = 0
        self.straight_cable_lengths_m = np.full(2, joints * pitch_m)

    def solve(self, tension_a_n: float, tension_b_n: float, tip_force_n=(0.0, 0.0, 0.0),
              tip_moment_nm: float = 0.0, sliding: int = 1, initial=None) -> Shape:
        self.calls += 1
        if max(tension_a_n, tension_b_n) > self.fail_above_n:
            raise FakeSolveError(f'fake model: tension above {self.fail_above_n} N')
        i = np.arange(1, self.n + 1)
        slide = np.broadcast_to(np.asarray(sliding, dtype=float), (2,))
        ta = tension_a_n * (1.0 - self.mu * slide[0] * i / self.n)
        tb = tension_b_n * (1.0 - self.mu * slide[1] * i / self.n)
        fx = float(tip_force_n[0])
        moment = self.r * (ta - tb) + fx * (self.n - i + 1) * self.h + tip_moment_nm
        theta = moment / self.k
        chord = 2.0 * self.r * np.sin(theta / 2.0)
        lengths = self.straight_cable_lengths_m + np.array([-chord.sum(), chord.sum()])
        frames = np.tile(np.eye(4), (self.n + 1, 1, 1))
        phi, pos = 0.0, np.zeros(3)
        for j, th in enumerate(theta, start=1):
            phi += th
            pos = pos + self.h * np.array([np.sin(phi), 0.0, np.cos(phi)])
            c, s = np.cos(phi), np.sin(phi)
            frames[j, :3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
            frames[j, :3, 3] = pos
        seg = np.vstack([ta[::2][:10], tb[::2][:10]])
        return Shape(joint_angles_rad=theta, joint_offsets_m=np.zeros((self.n, 2)),
                     frames=frames, segment_tensions_n=seg,
                     peak_strain=np.abs(theta) * 0.01, cable_lengths_m=lengths)
