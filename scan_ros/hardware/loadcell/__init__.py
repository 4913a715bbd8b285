"""AT8300 load cells behind a serial force display: frame parsers, pyserial sensor, emulator.

The AT8300 display's protocol is undocumented, so the framing is pluggable
(see ``docs/interfaces.md``, tension_node, and /work/shared/notes/hardware.md §5).
Nothing here imports rclpy.
"""
