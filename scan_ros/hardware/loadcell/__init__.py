"""AT8300 load cells behind a serial force display: frame parsers, the gate that decides
which frames become readings, pyserial sensor, display emulator (with a bit-level UART
model and a fault injector), and what tension_probe uses to identify a display.

The AT8300 display's protocol is undocumented, so the framing is pluggable
(see ``docs/interfaces.md``, tension_node, and ``docs/devices.md`` for the formats and how
to find out what a display sends).
Nothing here imports rclpy.
"""
