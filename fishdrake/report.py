"""Plain-text reporting helpers shared by the ``fishdrake`` commands.

Reports print in the thesis's units (mm, degrees, mN, cm/s); the code underneath stays
SI. These helpers only format: they never convert units on their own.
"""

import contextlib
import math
import numbers
import pathlib
import tempfile

#: What an empty cell (``None``) prints as.
MISSING = "—"

#: A steady speed whose period mean still changes by more than this over a run's last
#: period [% of it] is reported unsettled (``simulate``'s summary, a sweep's table). A 60 s
#: trevally run changes 0.2 %; 26 s: 1.2 % (4 % below the 60 s speed); 20 s: 3.3 % (11 %).
SPEED_SETTLED_PERCENT = 1.0


def format_cell(value, float_format=".2f"):
    """One cell as text: None → "—", floats with ``float_format``, the rest with str()."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        value = float(value)
        if math.isnan(value):
            return "nan"
        text = format(value, float_format)
        if text.startswith("-") and not any(c in "123456789" for c in text):
            text = text[1:]  # "-0.00" reads as a sign that is not there
        return text
    return str(value)


def _is_numeric(value):
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def format_table(headers, rows, float_format=".2f", title=None):
    """A text table: one header line, a rule, then one line per row.

    ``rows`` is a sequence of sequences, one value per header. Numeric cells are
    right-aligned, text cells left-aligned; ``None`` prints as "—". A row may be
    shorter than the header (the rest is left empty), never longer.

    >>> print(format_table(["N", "S_sum (mm²)"], [[1, 1234.5], [2, None]]))
    N  S_sum (mm²)
    -  -----------
    1      1234.50
    2            —
    """
    headers = [str(h) for h in headers]
    width = len(headers)
    cells, numeric = [], []
    for index, row in enumerate(rows):
        row = list(row)
        if len(row) > width:
            raise ValueError(f"row {index} has {len(row)} cells for {width} columns")
        row += [""] * (width - len(row))
        cells.append([format_cell(v, float_format) for v in row])
        numeric.append([_is_numeric(v) or v is None for v in row])
    widths = [max([len(headers[j])] + [len(r[j]) for r in cells]) for j in range(width)]

    def line(texts, right):
        parts = [t.rjust(w) if r else t.ljust(w) for t, w, r in zip(texts, widths, right)]
        return "  ".join(parts).rstrip()

    # A column whose cells are all numeric gets a right-aligned header too.
    numeric_column = [bool(cells) and all(n[j] for n in numeric) for j in range(width)]
    out = [] if title is None else [str(title)]
    out.append(line(headers, numeric_column))
    out.append(line(["-" * w for w in widths], [False] * width))
    out.extend(line(r, n) for r, n in zip(cells, numeric))
    return "\n".join(out)


def format_key_values(pairs, separator=": "):
    """Aligned "key: value" lines from (key, value) pairs."""
    pairs = [(str(k), v) for k, v in pairs]
    if not pairs:
        return ""
    width = max(len(k) for k, _ in pairs)
    return "\n".join(f"{k.ljust(width)}{separator}{v}" for k, v in pairs)


def prepare_output_folder(path, flag="--out"):
    """Creates the folder ``path`` (and its parents) and checks that a file can be written
    in it, so a run never finds out after its work that it cannot save it. ValueError
    naming ``flag`` and the reason otherwise. Returns the folder as a Path."""
    folder = pathlib.Path(path)
    if folder.exists() and not folder.is_dir():
        raise ValueError(f"{flag} {path}: is a file, not a folder; give a folder (created if missing)")
    missing = _missing_folders(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".fishdrake-write-check-"):
            pass
    except OSError as error:
        _remove_if_empty(missing)
        raise ValueError(f"{flag} {path}: cannot write there ({error.strerror or error})") from None
    return folder


def _missing_folders(folder):
    """The folders a mkdir of ``folder`` would create, innermost first."""
    return [p for p in [folder, *folder.parents] if not p.exists()]


def _remove_if_empty(folders):
    for created in folders:  # innermost first
        try:
            created.rmdir()  # only if still empty
        except OSError:
            break


#: The lock file in an output folder while a fishdrake command writes into it.
FOLDER_LOCK_NAME = ".fishdrake.lock"


def lock_output_folder(folder, flag="--out"):
    """Takes an exclusive advisory lock (``flock``) on ``folder``'s ``FOLDER_LOCK_NAME`` and
    records the holder (PID, command line, start) in it; the kernel releases it when the
    holder exits however it exits. Returns the open descriptor (close it to release), or
    None where the folder does not support locks. ValueError naming ``flag``, the folder and
    the holder when another run holds it: two runs into one folder would clobber each other's
    files (and two sweeps compute every point twice)."""
    import datetime
    import fcntl
    import os
    import sys

    path = pathlib.Path(folder) / FOLDER_LOCK_NAME
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        try:
            holder = os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
        finally:
            os.close(fd)
        raise ValueError(f"{flag} {folder}: another fishdrake run is writing into it ({holder}); wait for it, or "
                         "give another folder") from None
    except OSError:
        os.close(fd)
        return None
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"PID {os.getpid()}, {' '.join(sys.argv) or sys.executable}, since {stamp}".encode(), 0)
    return fd


def folder_lock_holder(folder):
    """Who holds ``folder``'s ``FOLDER_LOCK_NAME`` lock (``lock_output_folder``) right now: the
    holder's record (PID, command line, start), or None when nobody does (no lock file, or
    its holder has exited, however it exited). Never takes or blocks on the lock."""
    import fcntl
    import os

    path = pathlib.Path(folder) / FOLDER_LOCK_NAME
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:
        return None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return os.pread(fd, 4096, 0).decode(errors="replace").strip() or "another process"
        except OSError:
            return None
        return None
    finally:
        os.close(fd)  # releases the shared lock taken just to look


@contextlib.contextmanager
def output_folder(path, flag="--out"):
    """``prepare_output_folder`` as a context, holding the folder's lock
    (``lock_output_folder``) for the block: the folders it created are removed again if
    the block raises a ValueError (a refusal) before anything was written into them.
    An empty ``path`` is refused (it is not the default folder); a leading ``~`` is the
    home folder, as the shell would expand it unquoted."""
    import os

    if not str(path).strip():
        raise ValueError(f"{flag} {path!r} is empty; give a folder, or leave out {flag} for the default")
    folder = pathlib.Path(path).expanduser()  # "~/x" given in quotes means the home folder's x, as unquoted
    missing = _missing_folders(folder)
    prepare_output_folder(folder, flag)
    try:
        lock = lock_output_folder(folder, flag)
    except ValueError:
        _remove_if_empty(missing)
        raise
    try:
        yield folder
    except ValueError:
        if lock is not None:
            os.close(lock)
            lock = None
            (folder / FOLDER_LOCK_NAME).unlink(missing_ok=True)
        _remove_if_empty(missing)
        raise
    finally:
        if lock is not None:
            os.close(lock)


def check_output_file(path, flag):
    """Checks, before any work, that the file ``path`` can be written: its folder exists or
    can be made, it is not a folder, and (for a figure) matplotlib knows its extension.
    ValueError naming ``flag`` otherwise. Returns the path."""
    target = pathlib.Path(path)
    if target.is_dir():
        raise ValueError(f"{flag} {path}: is a folder; give a file name, e.g. {target / 'figure.png'}")
    from matplotlib.figure import Figure

    formats = Figure().canvas.get_supported_filetypes()
    suffix = target.suffix.lstrip(".").lower()
    if suffix not in formats:
        raise ValueError(f"{flag} {path}: {'no extension' if not suffix else repr('.' + suffix) + ' is not a figure format'}; "
                         f"use one of {', '.join('.' + f for f in sorted(formats))}")
    prepare_output_folder(target.parent if str(target.parent) else ".", flag=f"{flag} {path}: its folder")
    return target
