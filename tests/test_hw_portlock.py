"""The port locks on a shared machine (issue 29): a lock folder another user could control
is refused naming it, a lock file is never written through a link, and a held servo or
load-cell port cannot be opened by any other program (TIOCEXCL), through the real SDK on
the emulated bus."""

import errno
import os
import stat

import pytest

from fishdrake.hardware import loadcell as lc
from fishdrake.hardware.device import TailBus
from fishdrake.hardware.portlock import PortBusy, PortLock, UnsafeLockDir, check_free, lock_dir, lock_file_for

from hw_support import ServoBusEmulator, make_rig

NOBODY = 65534


def _lock(tmp_path, monkeypatch, folder):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(folder))
    device = tmp_path / "ttyFAKE"
    device.write_text("")  # a plain file stands in for the device (its flock works; TIOCEXCL does not apply)
    return PortLock(str(device), "servo port"), str(device)


def test_lock_folder_made_private(tmp_path, monkeypatch):
    lock, device = _lock(tmp_path, monkeypatch, tmp_path / "locks")
    with lock:
        st = os.stat(tmp_path / "locks")
        assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.geteuid()
        assert stat.S_IMODE(os.stat(lock_file_for(device)).st_mode) == 0o600
        assert f"PID {os.getpid()} " in open(lock_file_for(device)).read()


def test_xdg_runtime_dir_is_used_when_set(tmp_path, monkeypatch):
    monkeypatch.delenv("FISHDRAKE_LOCK_DIR", raising=False)
    runtime = tmp_path / "run-user"
    runtime.mkdir(mode=0o700)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(runtime))
    assert lock_dir() == str(runtime / "fishdrake-locks")
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert lock_dir().endswith(f"fishdrake-locks-{os.getuid()}")


@pytest.mark.parametrize("mode", [0o777, 0o1777, 0o770, 0o720])
def test_folder_others_can_write_is_refused(tmp_path, monkeypatch, mode):
    folder = tmp_path / "locks"
    folder.mkdir()
    os.chmod(folder, mode)
    lock, device = _lock(tmp_path, monkeypatch, folder)
    with pytest.raises(UnsafeLockDir, match=rf"lock folder {folder} has mode {mode:04o}: other users can "
                                            rf"write in it; allowed: 0700"):
        lock.acquire()
    with pytest.raises(UnsafeLockDir, match="has mode"):
        check_free(device)
    assert not lock.held and list(folder.iterdir()) == []  # nothing made in it


def test_own_folder_readable_by_others_is_tightened(tmp_path, monkeypatch):
    folder = tmp_path / "locks"
    folder.mkdir()
    os.chmod(folder, 0o755)  # what older versions made: nobody else could write in it
    lock, _ = _lock(tmp_path, monkeypatch, folder)
    with lock:
        assert stat.S_IMODE(os.stat(folder).st_mode) == 0o700


def test_folder_of_another_owner_is_refused(tmp_path, monkeypatch):
    if os.geteuid() == 0:  # play the second user: their folder, private to them
        folder = tmp_path / "locks"
        folder.mkdir(mode=0o700)
        os.chown(folder, NOBODY, NOBODY)
        owner = NOBODY
    else:
        folder, owner = "/", 0  # a folder this user cannot own
    lock, _ = _lock(tmp_path, monkeypatch, folder)
    with pytest.raises(UnsafeLockDir, match=rf"lock folder {folder} is owned by uid {owner}, not by you"):
        lock.acquire()
    assert not lock.held


def test_folder_symlink_is_refused(tmp_path, monkeypatch):
    victim = tmp_path / "victims_private"
    victim.mkdir(mode=0o700)
    folder = tmp_path / "locks"
    folder.symlink_to(victim)
    lock, _ = _lock(tmp_path, monkeypatch, folder)
    with pytest.raises(UnsafeLockDir, match=rf"lock folder {folder} is a symlink"):
        lock.acquire()
    assert list(victim.iterdir()) == []


def test_symlinked_lock_file_is_never_written_through(tmp_path, monkeypatch):
    """The second user's trick: a symlink where the lock file goes, pointing at one of
    the victim's files. It is refused naming it, and the victim's file keeps every byte."""
    folder = tmp_path / "locks"
    folder.mkdir(mode=0o700)
    lock, device = _lock(tmp_path, monkeypatch, folder)
    victim = tmp_path / "thesis.tex"
    victim.write_text("five years of work")
    os.symlink(victim, lock_file_for(device))
    with pytest.raises(UnsafeLockDir, match=rf"lock file {lock_file_for(device)} is a symlink .*never writes "
                                            rf"through one"):
        lock.acquire()
    with pytest.raises(UnsafeLockDir):
        check_free(device)
    assert victim.read_text() == "five years of work"


def test_hard_linked_lock_file_is_refused(tmp_path, monkeypatch):
    folder = tmp_path / "locks"
    folder.mkdir(mode=0o700)
    lock, device = _lock(tmp_path, monkeypatch, folder)
    victim = tmp_path / "notes.txt"
    victim.write_text("keep me")
    os.link(victim, lock_file_for(device))
    with pytest.raises(UnsafeLockDir, match="not a plain file of yours with one link"):
        lock.acquire()
    assert victim.read_text() == "keep me"


def test_run_tail_refuses_an_unsafe_lock_folder_before_any_motion(tmp_path, monkeypatch, capsys):
    import importlib.util
    import pathlib

    from fishdrake.hardware.rig import save_rig
    from hw_support import run_into

    repo = pathlib.Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("run_tail", repo / "hw" / "run_tail.py")
    run_tail = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_tail)
    folder = tmp_path / "locks"
    folder.mkdir()
    os.chmod(folder, 0o777)
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(folder))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        rig = make_rig(emu.device_path)
        rig.load_cell.port = ""
        save_rig(rig, tmp_path / "rig.yaml")
        code, folders = run_into(run_tail, tmp_path, tmp_path / "rig.yaml", "--duration", "1")
        assert code == 2 and folders == [] and emu.transactions == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"lock folder {folder} has mode 0777" in err[0], err


# TIOCEXCL ------------------------------------------------------------------------------

def _open_as_another_program(device):
    """errno of a plain open() of ``device`` by another process (0 if it opened). As root
    the child drops to ``nobody`` first, since the kernel lets CAP_SYS_ADMIN open an
    exclusive tty; the device is made world-writable for it (a tty another user could
    open, as a dialout-group user can a serial adapter)."""
    if os.geteuid() == 0:
        os.chmod(device, 0o666)

    def open_it():
        try:
            os.close(os.open(device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK))
            return 0
        except OSError as error:
            return error.errno

    return _exit_code_in_another_process(open_it)


def _exit_code_in_another_process(action):
    """The exit code of ``action()`` (an int) run in a forked child, as ``nobody`` when this
    process is root (so the kernel's exclusive-tty rule applies to it); 100 if it raised.
    The child leaves with ``os._exit``, without Python's clean-up."""
    pid = os.fork()
    if pid == 0:
        code = 100
        try:
            if os.geteuid() == 0:
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
            code = action()
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def test_held_servo_port_cannot_be_opened_by_another_program(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        assert _open_as_another_program(emu.device_path) == 0  # before: an open() succeeds
        bus = TailBus.from_rig(make_rig(emu.device_path), log=None).open(torque=True)
        try:
            assert bus.lock.exclusive_tty
            assert _open_as_another_program(emu.device_path) == errno.EBUSY
            bus.cycle(bus.position.copy())  # the run's own port still works
        finally:
            bus.close()
        assert _open_as_another_program(emu.device_path) == 0  # released with the port
        with TailBus.from_rig(make_rig(emu.device_path), log=None) as again:  # and fishdrake can reopen it
            assert again.is_open


def test_held_load_cell_port_cannot_be_opened_by_another_program(tmp_path, monkeypatch):
    monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(tmp_path / "locks"))
    with lc.LoadCellEmulator(rate_hz=50) as emu:
        assert _open_as_another_program(emu.device_path) == 0
        with lc.LoadCellReader(emu.device_path) as reader:
            reader.wait_for_samples(1)
            assert _open_as_another_program(emu.device_path) == errno.EBUSY
            count = reader.total
            reader.wait_for_samples(count + 1)  # still reading
        assert _open_as_another_program(emu.device_path) == 0


def test_port_in_exclusive_mode_elsewhere_is_refused_as_busy(tmp_path, monkeypatch):
    """Another program set TIOCEXCL on the port: a fishdrake lock on it is refused naming
    that, not taken for a missing device. (As root the lock is tried as ``nobody``, whose
    open the kernel does not let through.)"""
    import fcntl
    import termios
    with ServoBusEmulator(ids=(1, 2, 3), baud=1_000_000) as emu:
        fd = os.open(emu.device_path, os.O_RDWR | os.O_NOCTTY)
        try:
            fcntl.ioctl(fd, termios.TIOCEXCL)
            folder = tmp_path / "locks"
            folder.mkdir(mode=0o700)
            if os.geteuid() == 0:
                os.chmod(tmp_path, 0o755)
                os.chown(folder, NOBODY, NOBODY)
                os.chmod(emu.device_path, 0o666)
            monkeypatch.setenv("FISHDRAKE_LOCK_DIR", str(folder))

            def lock_it():
                try:
                    PortLock(emu.device_path, "servo port").acquire()
                    return 0
                except PortBusy as error:
                    return 1 if "exclusive mode by another program" in str(error) else 2

            assert _exit_code_in_another_process(lock_it) == 1
        finally:
            os.close(fd)
