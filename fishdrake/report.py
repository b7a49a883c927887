"""Plain-text reporting helpers shared by the ``fishdrake`` commands.

Reports print in the thesis's units (mm, degrees, mN, cm/s); the code underneath stays
SI. These helpers only format: they never convert units on their own.
"""

import math
import numbers

#: What an empty cell (``None``) prints as.
MISSING = "—"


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
