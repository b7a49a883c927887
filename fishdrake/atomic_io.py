"""Whole-file stores written so that a kill at any instant leaves the old file or the new
one, never an empty or half-written one.

Every JSON, CSV, YAML or text file the package writes whole (a summary, a results table,
a run record, a rig file) goes through here: the content is written to a temporary file
in the same folder (so the rename cannot cross file systems), flushed and ``fsync``-ed,
then ``os.replace``-d over the target, and the folder is ``fsync``-ed so the rename
itself survives a power cut. Logs whose rows are written as produced (``samples.csv``,
the executor's record stream) are appended and flushed instead: they are never rewritten.

- ``write_text_atomic(path, text)``: UTF-8 text.
- ``write_json_atomic(path, obj, **json_kwargs)``: ``json.dumps(obj, **json_kwargs)``, with a
  final newline. The text is made before the file is touched, so an object that cannot be
  encoded leaves the old file in place.
- ``open_atomic(path, newline="")``: a context manager yielding a text file (for
  ``csv.writer``); the file replaces ``path`` only if the block ends without an exception.
- ``atomic_path(path)``: a context manager yielding a temporary path in the same folder
  for a writer that takes a file name (``pyarrow.parquet.write_table``, ``savefig``,
  ``RunLogs.write_csv``); what was written there replaces ``path`` the same way.

The new file gets the old file's permission bits when it replaces one, else the mode a
plain ``open(path, "w")`` would give (0666 less the umask); a symlink at ``path`` is
replaced by the file, never written through. A kill between the temporary file's
creation and the rename can leave a ``.<name>.<random>.tmp`` file beside the target;
it is never read back by the package.
"""

import contextlib
import json
import os
import tempfile

__all__ = ["write_text_atomic", "write_json_atomic", "open_atomic", "atomic_path"]


def _umask():
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # no /proc: read it the only other way (and put it back)
    os.umask(mask)
    return mask


def _target_mode(path):
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return 0o666 & ~_umask()
    if os.path.islink(path):
        return 0o666 & ~_umask()
    return st.st_mode & 0o7777


def _fsync_folder(folder):
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some file systems cannot sync a folder; the rename is still atomic
    finally:
        os.close(fd)


@contextlib.contextmanager
def _temporary_beside(path, prefix, suffix):
    """Yields (fd, name, mode) of a new temporary file in ``path``'s folder and the mode the
    result should have; when the block exits normally the temporary replaces ``path`` and
    the folder is fsync-ed, on an exception it is removed and ``path`` left as it was. The
    block writes, sets the mode and fsyncs the file itself."""
    folder = os.path.dirname(os.path.abspath(path))
    mode = _target_mode(path)
    fd, temporary = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=folder)
    try:
        yield fd, temporary, mode
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temporary)
        raise
    _fsync_folder(folder)


@contextlib.contextmanager
def open_atomic(path, newline=""):
    """Yields a UTF-8 text file that replaces ``path`` when the block exits normally; on
    an exception (or a kill) ``path`` is left as it was and the temporary file removed."""
    path = os.fspath(path)
    with _temporary_beside(path, f".{os.path.basename(path)}.", ".tmp") as (fd, _, mode):
        with os.fdopen(fd, "w", encoding="utf-8", newline=newline) as f:
            yield f
            f.flush()
            os.fchmod(f.fileno(), mode)
            os.fsync(f.fileno())


@contextlib.contextmanager
def atomic_path(path):
    """Yields a temporary file name beside ``path`` (same suffix, so writers that pick a
    format from it still do); when the block exits normally, the file written there is
    fsync-ed and replaces ``path``; on an exception it is removed and ``path`` left as it was."""
    path = os.fspath(path)
    base, suffix = os.path.splitext(os.path.basename(path))
    with _temporary_beside(path, f".{base}.", f".tmp{suffix}") as (fd, temporary, mode):
        os.close(fd)
        yield temporary
        fd = os.open(temporary, os.O_RDONLY | os.O_NOFOLLOW)
        try:
            os.fchmod(fd, mode)
            os.fsync(fd)
        finally:
            os.close(fd)


def write_text_atomic(path, text):
    """Writes ``text`` (str) to ``path`` as UTF-8: the old file or the new one, whole."""
    if not isinstance(text, str):
        raise TypeError(f"write_text_atomic({os.fspath(path)!r}): text must be str, not {type(text).__name__}")
    with open_atomic(path, newline="") as f:
        f.write(text)


def write_json_atomic(path, obj, **json_kwargs):
    """Writes ``json.dumps(obj, **json_kwargs)`` and a newline to ``path`` atomically."""
    text = json.dumps(obj, **json_kwargs)
    write_text_atomic(path, text + "\n")
