"""One process per serial port: a servo bus or a load cell driven by two programs at
once is refused, naming the holder, before any byte is sent.

``PortLock(device, what).acquire()`` takes two advisory locks, both released by the
kernel when the holder exits however it exits (``kill -9`` included), so a stale lock
cannot outlive its process:

- an exclusive ``flock`` on a lock file named after the device's real path, in a private
  folder (``lock_dir``); the holder writes its PID, command line and start time into it,
  which is how a refused process can name it;
- an exclusive ``flock`` on the device itself, which is what pyserial's
  ``exclusive=True`` (and other careful serial programs) take, so they, another user's
  fishdrake run, and this one exclude each other too.

Advisory locks bind only programs that ask for them, so once the port's own driver has
opened the device, ``exclusive()`` also puts the tty in exclusive mode (``TIOCEXCL``): from
then on every further ``open()`` of the device (a terminal program, a script, a second
SDK) fails with EBUSY until the lock is released. (The kernel lets a process with
CAP_SYS_ADMIN, e.g. root, open an exclusive tty all the same.)

The lock folder is private to the user, because another user who controls it could make
a run write through a symlink into the victim's own files, or block runs with a holder
message of their choosing: ``FISHDRAKE_LOCK_DIR`` when set, else
``$XDG_RUNTIME_DIR/fishdrake-locks`` when ``XDG_RUNTIME_DIR`` is set, else
``<tmp>/fishdrake-locks-<uid>``. It is made with mode 0700 if absent; an existing one must
be a real folder (not a symlink) owned by the user that no other user can write in, else
``UnsafeLockDir`` (a ``PortBusy``) names it and says how to fix it; one of the user's with
read or search bits for others (0755: what older fishdrake versions made) is tightened to
0700, since nothing in it can have come from another user. Lock files are
opened with ``O_NOFOLLOW`` and must be regular files of the user's with one link, so a
lock file is never written or truncated through a link. If the folder's parent cannot be
written (a read-only tmp), only the device lock is taken, as before.

Each ``PortLock`` holds its own descriptors, so a second lock on the same device from
the same process is refused as well. ``release()`` is idempotent.
"""

import datetime
import errno
import fcntl
import os
import stat
import sys
import tempfile
import termios


class PortBusy(ValueError):
    """The port is held by another process (or another lock of this one)."""


class UnsafeLockDir(PortBusy):
    """The lock folder or a lock file in it could be controlled by another user."""


def lock_dir():
    """The private lock folder (see the module docstring); not created here."""
    if os.environ.get("FISHDRAKE_LOCK_DIR"):
        return os.environ["FISHDRAKE_LOCK_DIR"]
    if os.environ.get("XDG_RUNTIME_DIR"):
        return os.path.join(os.environ["XDG_RUNTIME_DIR"], "fishdrake-locks")
    return os.path.join(tempfile.gettempdir(), f"fishdrake-locks-{os.getuid()}")


_FIX = ("remove it (or ask its owner to), or set FISHDRAKE_LOCK_DIR to a folder of yours with mode 0700: "
        "fishdrake keeps its port locks only in a folder no other user can write")


def open_private_dir(folder):
    """Makes ``folder`` with mode 0700 if absent and returns a descriptor of it (the caller
    closes it), opened without following a symlink, so what was checked is what the
    lock file is made in. Raises UnsafeLockDir unless it is a real folder owned by this
    user with no group or other permission bits; other OSErrors (a read-only parent)
    propagate."""
    try:
        os.mkdir(folder, 0o700)
    except FileExistsError:
        pass
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except OSError as error:
        if os.path.islink(folder):
            raise UnsafeLockDir(f"lock folder {folder} is a symlink (to {os.readlink(folder)!r}), not a "
                                f"folder; {_FIX}") from None
        if error.errno == errno.ENOTDIR:
            raise UnsafeLockDir(f"lock folder {folder} is not a folder; {_FIX}") from None
        raise
    st = os.fstat(fd)
    problem = None
    if st.st_uid != os.geteuid():
        problem = f"is owned by uid {st.st_uid}, not by you (uid {os.geteuid()})"
    elif st.st_mode & 0o022:
        problem = (f"has mode {stat.S_IMODE(st.st_mode):04o}: other users can write in it; allowed: 0700 "
                   f"(no group or other bits)")
    elif st.st_mode & 0o077:
        os.fchmod(fd, 0o700)  # yours, and nobody else could write in it (older fishdrake made it 0755)
    if problem:
        os.close(fd)
        raise UnsafeLockDir(f"lock folder {folder} {problem}; {_FIX}")
    return fd


def _open_lock_file(device):
    """(fd, path) of the device's lock file, or (None, path) if the folder cannot be made
    (its parent not writable). Raises UnsafeLockDir for a folder or file another user
    could control."""
    path = lock_file_for(device)
    try:
        folder_fd = open_private_dir(lock_dir())
    except UnsafeLockDir:
        raise
    except OSError:
        return None, path
    try:
        fd = os.open(os.path.basename(path), os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600,
                     dir_fd=folder_fd)
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise UnsafeLockDir(f"lock file {path} is a symlink (to {os.readlink(path)!r}); fishdrake never "
                                f"writes through one: remove it") from None
        return None, path
    finally:
        os.close(folder_fd)
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_nlink != 1:
        os.close(fd)
        raise UnsafeLockDir(f"lock file {path} is not a plain file of yours with one link (uid {st.st_uid}, "
                            f"{st.st_nlink} links, mode {st.st_mode:o}); remove it")
    return fd, path


def lock_file_for(device):
    """The lock file's path for ``device`` (its real path, resolved through symlinks, in
    ``lock_dir()``)."""
    real = os.path.realpath(device)
    return os.path.join(lock_dir(), real.strip("/").replace("/", "_") + ".lock")


def _holder_text(fd):
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
    except OSError:
        text = ""
    return text or "another process (it did not record itself)"


class PortLock:
    """One process per serial port: an advisory lock file for ``device`` (naming the holder's PID)
    and, once opened, the tty's exclusive mode (TIOCEXCL). ``acquire`` raises ``PortBusy`` naming
    the process that holds it."""
    def __init__(self, device, what="port"):
        self.device = device
        self.what = what
        self._fds = []
        self._device_fd = None
        self.exclusive_tty = False  # TIOCEXCL set by this lock (``exclusive``)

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
                holder = _holder_text(fd)
                os.close(fd)
                raise PortBusy(f"{self.what} {self.device} is in use by {holder}; stop that "
                               f"process first (lock {path})") from None
            self._fds.append(fd)
        try:
            device_fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as error:
            if error.errno == errno.EBUSY:  # another program set TIOCEXCL on it
                self.release()
                raise PortBusy(f"{self.what} {self.device} is open in exclusive mode by another program "
                               f"(another fishdrake run, the Dynamixel Wizard, a serial monitor); close it "
                               f"first") from None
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
            self._device_fd = device_fd
        if fd is not None:
            stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"PID {os.getpid()} ({' '.join(sys.argv) or sys.executable}) since {stamp}".encode(), 0)
        return self

    def exclusive(self):
        """Puts the held device in tty exclusive mode (TIOCEXCL), so any further
        ``open()`` of it fails with EBUSY. Call it after the port's own driver has opened
        the device (that open would be refused too). Returns whether it was set (False for
        a device that is not a tty)."""
        if self._device_fd is None:
            return False
        try:
            fcntl.ioctl(self._device_fd, termios.TIOCEXCL)
        except OSError:
            return False  # not a tty: the flocks still guard it
        self.exclusive_tty = True
        return True

    def release(self):
        """Clears the tty's exclusive mode if this lock set it and releases the lock file
        (idempotent)."""
        if self.exclusive_tty and self._device_fd is not None:
            try:
                fcntl.ioctl(self._device_fd, termios.TIOCNXCL)  # the driver's fd may outlive ours
            except OSError:
                pass
        self.exclusive_tty = False
        self._device_fd = None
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
        raise PortBusy(f"{what} {device} is in use by {_holder_text(fd)}; stop that process first "
                       f"(lock {path})") from None
    finally:
        os.close(fd)
