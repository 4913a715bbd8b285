"""A physically motivated renderer of the bench as a USB camera sees it, and the realistic
validation set of the camera tracker built with it (pure numpy/OpenCV, no rclpy).

Written independently of the tracker and of the simulated camera (``camera/render.py``):
it shares none of their assumptions about how the manipulator looks. A 3D scene (the
notched tube swept along the model's backbone, markers, holder, cables, tools, rulers, a
textured background plane with cast shadows, lamps) is ray-cast per sub-pixel sample
through a pinhole camera with lens distortion, then goes through a sensor model (blur,
vignetting, Bayer noise, demosaicing, tone curve, sharpening, JPEG).

* :mod:`.camera`: the pinhole camera. :mod:`.backbone`: centrelines, the backbone of a
  model shape. :mod:`.shading`: materials and lights. :mod:`.objects`: the scene objects
  and their ray intersections. :mod:`.background`: the textured plane behind.
  :mod:`.compose`: visibility, shadows, motion blur. :mod:`.sensor`: the camera pipeline.
* :mod:`.splits`: the ``tune`` and ``held_out`` set-ups (what differs between them).
  :mod:`.session`: one set-up drawn from its seed. :mod:`.calibrate`: checkerboard images
  and the project's ``camera_calibrate``. :mod:`.dataset`: cases, writing and reading a set.

``python -m scan_ros.hardware.camera.scene OUT`` writes the set to a folder.
"""
