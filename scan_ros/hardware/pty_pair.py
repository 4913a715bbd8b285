"""A pseudo-terminal pair: the emulators hold the master, drivers open the slave path."""

from __future__ import annotations

import os
import pty
import tty


class PtyPair:
    """A raw pty; ``path`` is what a driver opens (``/dev/pts/N``).

    The emulator keeps its own slave descriptor open so reading the master does not fail
    with EIO while no driver has the port open. :meth:`close` drops both ends, which a driver
    sees as the port disappearing (how tests unplug a device).
    """

    def __init__(self) -> None:
        self.master_fd, self._slave_fd = pty.openpty()
        tty.setraw(self._slave_fd)
        self.path = os.ttyname(self._slave_fd)
        os.set_blocking(self.master_fd, False)

    def close(self) -> None:
        for fd in (self.master_fd, self._slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass
        self.master_fd = self._slave_fd = -1

    @property
    def closed(self) -> bool:
        return self.master_fd < 0
