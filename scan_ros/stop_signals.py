"""Which signals end a scan_ros executable, and how: always through its safe stop.

A signal whose default action ends the process would otherwise kill it on the spot, with
the servos' torque still on (closing the terminal sends SIGHUP, a dropped ssh connection
too). Every executable that owns hardware or starts servo_node (every node's ``main``
through :func:`scan_ros.nodes.runner.run_node`, bringup, experiment_node, the demo, the
virtual bench) installs :class:`StopSignals`, so each of these signals takes the same path
as Ctrl-C: spinning stops, each node's safe shutdown runs (torque off, run aborted,
recording closed), the process exits 0.

Decisions, signal by signal (:data:`SIGNAL_TABLE` for the ones that stop; the rest here):

* SIGPIPE stays ignored (Python ignores it from the start): a closed pipe or terminal makes
  a write fail, it does not end the process, so there is nothing to stop.
* SIGHUP that was already ignored when the process started (``nohup``) stays ignored: the
  user asked the process to outlive its terminal.
* SIGTSTP, SIGTTIN, SIGTTOU (Ctrl-Z, background terminal I/O) and SIGSTOP pause the
  process with torque on; on Protocol 2.0 the servos' bus watchdog stops them after
  ``bus_watchdog_s``, and the loop re-arms it when the process continues.
* SIGKILL cannot be caught, and after SIGSEGV, SIGBUS, SIGFPE, SIGILL, SIGABRT, SIGTRAP or
  SIGSYS (a crash in native code) Python code cannot run: only the Protocol 2.0 bus watchdog
  stops the servos then. Protocol 1.0 servos keep their last goal and torque.
* Signals ignored by default (SIGCHLD, SIGURG, SIGWINCH, SIGCONT) are left alone.

A second signal while the safe stop runs is ignored, so it cannot interrupt the torque-off.

A signal that comes before the handlers are in place (a node still importing when bringup
stops the graph) would end the process with a traceback. ``bringup --processes`` therefore
starts its nodes with these signals blocked (:func:`held_stop_signals`; the blocked set
survives fork and exec), and :class:`StopSignals` unblocks them once its handlers are in:
a signal held back until then acts at that moment, before the program has started anything.

Nothing here imports rclpy (the virtual bench uses it too).
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator

# Signals that end the process by default, with the usual reason they arrive.
SIGNAL_TABLE: dict[str, str] = {
    'SIGINT': 'Ctrl-C',
    'SIGTERM': 'kill, ros2 launch, systemd stopping the process',
    'SIGHUP': 'the terminal closed or the ssh connection dropped (unless started ignored: nohup)',
    'SIGQUIT': 'Ctrl-\\ (no core dump)',
    'SIGUSR1': 'sent by hand or by a supervisor',
    'SIGUSR2': 'sent by hand or by a supervisor',
    'SIGALRM': 'an alarm timer nobody in scan_ros sets',
    'SIGVTALRM': 'a virtual timer nobody in scan_ros sets',
    'SIGPROF': 'a profiling timer nobody in scan_ros sets',
    'SIGXCPU': 'the CPU time limit (ulimit -t) ran out',
    'SIGXFSZ': 'the file size limit (ulimit -f) was exceeded',
    'SIGIO': 'asynchronous I/O nobody in scan_ros asks for (also SIGPOLL)',
    'SIGPWR': 'power failure reported by a UPS daemon',
    'SIGSTKFLT': 'coprocessor stack fault (unused on Linux)',
    'SIGRTMIN..SIGRTMAX': 'real-time signals, sent by hand or by a supervisor',
}


def stop_signals() -> list[int]:
    """The signal numbers of :data:`SIGNAL_TABLE` this platform has."""
    found: list[int] = []
    for name in SIGNAL_TABLE:
        if '..' in name:
            low, high = (getattr(signal, n, None) for n in name.split('..'))
            if low is not None and high is not None:
                found.extend(range(int(low), int(high) + 1))
        elif hasattr(signal, name):
            found.append(int(getattr(signal, name)))
    return found


def signal_name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        low = getattr(signal, 'SIGRTMIN', None)
        return f'SIGRTMIN+{signum - low}' if low is not None else f'signal {signum}'


@contextlib.contextmanager
def held_stop_signals() -> Iterator[None]:
    """Block the signals of :func:`stop_signals` in this thread while the block runs.

    A process started inside the block inherits them blocked: one sent to it stays pending
    until its :class:`StopSignals` is active, instead of interrupting its start-up. Here a
    signal that arrives meanwhile acts when the block ends.
    """
    if not hasattr(signal, 'pthread_sigmask'):
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, stop_signals())
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


class StopSignals:
    """While active, each signal of :func:`stop_signals` stops the program once.

    ``on_stop(signum)`` is called in the main thread; without one the signal raises
    KeyboardInterrupt there, so code written for Ctrl-C handles every signal the same way.
    The handlers can only be installed from the main thread; elsewhere (a node run inside
    a test's thread) this does nothing. The previous handlers come back on exit.

    Stop signals the process started with blocked (:func:`held_stop_signals`) are unblocked
    once the handlers are in; one that was pending acts then: ``on_stop`` is called, or
    KeyboardInterrupt is raised from the ``with`` statement itself (nothing has started).
    """

    def __init__(self, on_stop: Callable[[int], None] | None = None) -> None:
        self.on_stop = on_stop
        self.received: int | None = None
        self._previous: dict[int, object] = {}
        self._deferring = False
        self._pending = False

    @property
    def received_name(self) -> str | None:
        return None if self.received is None else signal_name(self.received)

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is not threading.main_thread():
            return self
        for sig in stop_signals():
            current = signal.getsignal(sig)
            if sig == getattr(signal, 'SIGHUP', None) and current == signal.SIG_IGN:
                continue           # nohup: the user wants the process to outlive the terminal
            try:
                self._previous[sig] = signal.signal(sig, self._handle)
            except (OSError, ValueError):    # reserved on this platform
                continue
        try:
            self._release_held()
        except KeyboardInterrupt:            # a stop that was held back: acts now
            self.__exit__()
            raise
        return self

    def _release_held(self) -> None:
        """Unblock the stop signals this thread has blocked; a pending one is handled
        inside this call."""
        if not hasattr(signal, 'pthread_sigmask'):
            return
        held = signal.pthread_sigmask(signal.SIG_BLOCK, []) & set(self._previous)
        if held:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, held)

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            try:
                signal.signal(sig, handler)
            except (OSError, ValueError, TypeError):
                pass
        self._previous.clear()

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """A signal that arrives inside this block acts when the block ends (building a
        node that starts a hardware thread: the node must exist to be shut down)."""
        self._deferring = True
        try:
            yield
        finally:
            self._deferring = False
        if self._pending:
            self._pending = False
            self._act()

    def _handle(self, signum: int, _frame) -> None:
        if self.received is not None:
            return                 # already stopping: let the safe stop finish
        self.received = signum
        if self._deferring:
            self._pending = True
            return
        self._act()

    def _act(self) -> None:
        if self.on_stop is not None:
            self.on_stop(self.received)
            return
        raise KeyboardInterrupt(signal_name(self.received))


def say(text: str, stream=None) -> None:
    """Print one line (to stderr by default); a closed terminal or pipe (after SIGHUP) is
    not an error: the safe stop must go on."""
    try:
        print(text, file=stream or sys.stderr, flush=True)
    except (OSError, ValueError):
        pass
