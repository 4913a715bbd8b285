"""AT8300 load cells behind a serial force display: frame parsers, pyserial sensor, emulator.

The AT8300 display's protocol is undocumented, so the framing is pluggable
(see ``docs/interfaces.md``, tension_node, and ``docs/devices.md`` for the formats and how
to find out what a display sends).
Nothing here imports rclpy.
"""
