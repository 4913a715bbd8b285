# SCAN manipulator: geometry (paper Table I) and material/cable parameters of the static model.
# Keys ending in _mm are millimetres, _deg degrees; everything else is SI.
# scan_ros.model.load_parameters() reads this file and converts it to SI.
design: scan              # scan (cross-axis notch) | rectangular (the paper's comparison design)
sections: 19              # joints (backbone + disk each)
base_height_mm: 5.0       # robot base below the first joint
backbone_height_mm: 1.6   # h_b
disk_height_mm: 0.4       # h_d
tubes:                    # i = 1 outer tube, i = 2 inner tube
  - name: outer
    outer_diameter_mm: 3.2
    inner_diameter_mm: 2.9
    tilt_deg: 31.9        # beta_i
    beam_length_mm: 1.89  # L_i
    beam_offset_mm: 0.50  # w_i: lower beam end to the central axis
    beam_thickness_mm: 0.4   # t_i, in-plane
    beam_depth_mm: 0.15      # d_i, radial
  - name: inner
    outer_diameter_mm: 2.8
    inner_diameter_mm: 2.5
    tilt_deg: 45.0
    beam_length_mm: 2.26
    beam_offset_mm: 0.80
    beam_thickness_mm: 0.4
    beam_depth_mm: 0.15
section_inertia: elliptical   # elliptical (paper Eq. 11, averaged) | rectangular (d t^3 / 12)
pivots_per_joint: 1           # planar CAFPs acting in parallel per joint (see the model docs)
youngs_modulus_gpa: 80.2      # fitted with the cable radius to the paper's 172 deg at 7 N and lateral
                              # tip displacements 23.87 / 26.61 mm at 0.3 / 0.4 N (config/paper_points.csv)
friction_coefficient: 0.08    # routing knots, paper's calibrated value (kept: one angle cannot fit it too)
cable_radius_mm: 1.61         # cable distance from the axis: not in the paper, fitted with E (see above)
cables: [1.0, -1.0]           # lateral side of cable a and b (+1 = +x side)
knot_every: 2                 # cable passes a routing knot every other disk ...
first_knot: 1                 # ... starting at disk 1 (so the knots are disks 1, 3, ..., 19)
strain_limit: 0.05            # design peak strain of nitinol
cable_axial_stiffness_n: 1571.0  # E*A of the 0.1 mm stainless cable (200 GPa * 7.85e-9 m^2)
