"""Camera tracking of the manipulator, pure OpenCV/numpy (no rclpy).

* :mod:`.calibration`: pixel <-> bending plane (x, z) of scan_base, checkerboard and
  two-point calibrations, YAML storage, the pinhole :class:`CameraModel`.
* :mod:`.profiles`: the tube in one cross profile (colour edge pairs, one edge, its look).
* :mod:`.tracer`: the walk along the tube from the base point to its end, in pixels.
* :mod:`.marker`: the coloured tip bead.
* :mod:`.tracker`: :class:`BackboneTracker` (tip and backbone in metres, plausibility
  checks, confidence, lost-track reasons) and its :class:`TrackerConfig`.
* :mod:`.annotate`: the debug overlay.
"""
