"""Stopping a rig run on a signal without leaving torque on.

``StopSignals`` turns SIGINT, SIGTERM and SIGHUP into one ``StopRequested`` exception
in the main thread (SIGTERM and SIGHUP would otherwise end the process without running
any ``finally``). Only the first signal raises; later ones, e.g. a second Ctrl-C a few
milliseconds after the first, are noted and ignored, so the shutdown they interrupt
(torque off, logs closed) runs to the end. A signal already ignored when it is entered
(``nohup`` ignores SIGHUP; a shell's background job, SIGINT) stays ignored, as Python
itself leaves an ignored SIGINT: the user asked for the run to outlive it.

``deferred_signals()`` holds those signals back for the length of a block (used by
``TailBus.close`` for the torque-off writes) and delivers them to the handlers that
were installed before, once the block is done.

Python runs signal handlers in the main thread only, so both act only there; from
another thread they do nothing.
"""

import contextlib
import os
import signal
import threading

SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


class StopRequested(KeyboardInterrupt):
    """A stop signal (SIGINT, SIGTERM or SIGHUP). A KeyboardInterrupt, so code that
    already handles Ctrl-C handles the others the same way."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum

    @property
    def name(self):
        return signal.Signals(self.signum).name


def _on_main_thread():
    return threading.current_thread() is threading.main_thread()


class StopSignals:
    """Context manager: while active, the first stop signal raises StopRequested and
    the rest are only recorded in ``received``. ``stopping`` turns True at the first
    signal; set it yourself when the shutdown starts for another reason, so that a
    signal arriving during it no longer raises."""

    def __init__(self, signums=SIGNALS, note=None, restore=True):
        self.signums = tuple(signums)
        self.note = note  # called with a message for each ignored signal
        # restore=False (a script about to exit): leave the handlers in place, ignoring
        # further signals, so one landing while the interpreter shuts down is harmless.
        self.restore = restore
        self.received = []
        self.stopping = False
        self.ignored = []  # the signals left ignored, as they were on entry (nohup's SIGHUP)
        self._previous = {}

    def _handle(self, signum, frame):
        self.received.append(signum)
        if self.stopping:
            if self.note is not None:
                self.note(f"{signal.Signals(signum).name} received while stopping: ignored, "
                          f"shutdown (torque off) continues")
            return
        self.stopping = True
        raise StopRequested(signum)

    def __enter__(self):
        if _on_main_thread():
            for signum in self.signums:
                if signal.getsignal(signum) == signal.SIG_IGN:
                    self.ignored.append(signum)
                    continue
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc):
        self.stopping = True
        if self.restore:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)
        self._previous.clear()


@contextlib.contextmanager
def deferred_signals(signums=SIGNALS):
    """Holds stop signals back during the block; afterwards each one held back goes,
    in order, to the previously installed handler (a Python handler is called, the default
    action is re-raised on the process, an ignored signal stays ignored)."""
    if not _on_main_thread():
        yield []
        return
    held = []
    previous = {}
    try:
        for signum in signums:
            previous[signum] = signal.signal(signum, lambda s, f: held.append(s))
        yield held
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        for signum in held:  # in order; a handler that raises ends the delivery
            handler = previous.get(signum)
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)
