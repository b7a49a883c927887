"""One process per serial port: a servo bus or a load cell driven by two programs at
once is refused, naming the holder, before any byte is sent.

``PortLock(device, what).acquire()`` takes two advisory locks, both released by the
kernel when the holder exits however it exits (``kill -9`` included), so a stale lock
cannot outlive its process:

- an exclusive ``flock`` on a lock file named after the device's real path, in
  ``FISHDRAKE_LOCK_DIR`` (default ``<tmp>/fishdrake-locks-<uid>``, one per user); the
  holder writes its PID, command line and start time into it, which is how a refused
  process can name it (if the folder cannot be used, only the device lock is taken);
- an exclusive ``flock`` on the device itself, which is what pyserial's
  ``exclusive=True`` (and other careful serial programs) take, so they, another user's
  fishdrake run, and this one exclude each other too.

Each ``PortLock`` holds its own descriptors, so a second lock on the same device from
the same process is refused as well. ``release()`` is idempotent.
"""

import datetime
import fcntl
import os
import sys
import tempfile


class PortBusy(ValueError):
    """The port is held by another process (or another lock of this one)."""


def lock_dir():
    return (os.environ.get("FISHDRAKE_LOCK_DIR")
            or os.path.join(tempfile.gettempdir(), f"fishdrake-locks-{os.getuid()}"))


def _open_lock_file(device):
    """(fd, path) of the device's lock file, or (None, path) if it cannot be made."""
    path = lock_file_for(device)
    try:
        os.makedirs(lock_dir(), exist_ok=True)
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o644), path
    except OSError:
        return None, path


def lock_file_for(device):
    real = os.path.realpath(device)
    return os.path.join(lock_dir(), real.strip("/").replace("/", "_") + ".lock")


def _holder_text(path):
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        text = ""
    return text or "another process (it did not record itself)"


class PortLock:
    def __init__(self, device, what="port"):
        self.device = device
        self.what = what
        self._fds = []

    @property
    def held(self):
        return bool(self._fds)

    def acquire(self):
        """Takes both locks or raises PortBusy naming the holder (nothing is left held)."""
        if self._fds:
            return self
        fd, path = _open_lock_file(self.device)
        if fd is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise PortBusy(f"{self.what} {self.device} is in use by {_holder_text(path)}; stop that "
                               f"process first (lock {path})") from None
            self._fds.append(fd)
        try:
            device_fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            device_fd = None  # the port's own open will report a missing device
        if device_fd is not None:
            try:
                fcntl.flock(device_fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(device_fd)
                self.release()
                raise PortBusy(f"{self.what} {self.device} is held exclusively by another process (another "
                               f"user's fishdrake run, the Dynamixel Wizard, a serial monitor); close it "
                               f"first") from None
            except OSError:
                pass  # a device that cannot be flocked: the lock file still guards it
            self._fds.append(device_fd)
        if fd is not None:
            stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"PID {os.getpid()} ({' '.join(sys.argv) or sys.executable}) since {stamp}".encode(), 0)
        return self

    def release(self):
        fds, self._fds = self._fds, []
        for fd in reversed(fds):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()


def check_free(device, what="port"):
    """Raises PortBusy if a fishdrake process holds ``device`` now: an early check of the
    lock file alone, before a run starts (opening the device would reset an Arduino
    Uno); the device layer's own lock, taken when the port opens, guards the run."""
    fd, path = _open_lock_file(device)
    if fd is None:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise PortBusy(f"{what} {device} is in use by {_holder_text(path)}; stop that process first "
                       f"(lock {path})") from None
    finally:
        os.close(fd)
