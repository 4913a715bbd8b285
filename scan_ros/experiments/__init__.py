"""The paper's experiments: protocols (steps), the step runner, calibration and the report.

``protocols`` and ``runner`` are pure logic (no rclpy); the experiment node drives them
over ROS, and ``report`` turns a recorded run into plots and a summary.
"""
