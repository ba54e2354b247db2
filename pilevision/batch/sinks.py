"""CSV and JSON sinks of the batch layer (private): appended, flushed, atomic finals.

Cells are written so that they read back exactly: floats with ``repr`` (round-trip), or
with six decimals for profiles on the 1e-6 grid; None and NaN as empty cells, booleans as
``True``/``False``.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable
from dataclasses import asdict, is_dataclass
from pathlib import Path

import numpy as np

from .._atomic import atomic_open, atomic_write_text
from .._json import dumps, json_clean
from ..errors import PilevisionError

__all__ = ["fmt_cell", "fmt_float_rows", "profile_csv_text", "CsvAppender", "read_csv_rows",
           "sort_csv_blocks", "write_csv_atomic", "write_json_atomic", "calibration_dict",
           "read_frames_table", "status_counts", "csv_sorted"]


def fmt_cell(value) -> str:
    """One CSV cell: None/NaN empty, floats with full precision (round-trip exact)."""
    if value is None:
        return ""
    if isinstance(value, (bool, np.bool_)):
        return "True" if value else "False"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return "" if math.isnan(v) else repr(v)
    return str(value).replace("\r", " ").replace("\n", " ")


def fmt_float_rows(a) -> list[list[str]]:
    """Cells of a 2-D float array, as :func:`fmt_cell` writes floats (NaN empty,
    round-trip ``repr``), without its per-cell type dispatch (profiles have ~600 cells a
    frame)."""
    return [["" if v != v else repr(v) for v in row] for row in np.asarray(a, float).tolist()]


#: Profiles on this grid (cm) are written with six decimals: exact, and fast.
PROFILE_GRID = 1e-6


def on_grid(a) -> bool:
    """Whether every value of ``a`` but NaN is a multiple of :data:`PROFILE_GRID` (as
    ``np.round(v, 6)`` makes it) below 1e9 in magnitude (so no infinity): its six-decimal
    text then reads back as exactly that float (both are the double nearest to k / 10**6)."""
    from ._kernels import on_grid6
    a = np.atleast_2d(np.asarray(a, dtype=float))
    if not a.size:
        return True
    return bool(on_grid6(np.ascontiguousarray(a.reshape(-1, a.shape[-1]))))


def profile_csv_text(source: str, frame: int, profile) -> str:
    """The profiles.csv lines of one frame (``profile``: ``(m, 3)`` floats); read back, the
    cells give exactly these floats (NaN empty; on the grid path -0.0 comes back as 0.0).

    A profile on the 1e-6 grid (:func:`on_grid`; the pipeline's are) is written with six
    decimals by a compiled loop, about 0.03 ms for 200 points. Any other is written as
    :func:`fmt_cell` writes floats (shortest round-trip ``repr``): through one ``repr`` of
    the nested list, the list punctuation then made CSV (about 0.8 ms for 200 points)."""
    a = np.asarray(profile, dtype=float)
    if a.ndim != 2 or not len(a):
        return ""
    buf = io.StringIO()
    csv.writer(buf, lineterminator="").writerow([source, int(frame)])
    prefix = buf.getvalue() + ","
    if on_grid(a):
        from ._kernels import fixed6_rows
        pre = np.frombuffer(prefix.encode("utf-8", "surrogateescape"), np.uint8)
        return fixed6_rows(np.ascontiguousarray(a), pre).tobytes().decode(
            "utf-8", "surrogateescape")
    body = repr(a.tolist())[2:-2].replace(", ", ",").replace("],[", "\n" + prefix)
    return prefix + body.replace("nan", "") + "\n"


class CsvAppender:
    """Append rows to a CSV file, flushed after every write (header when the file is new).

    Written in binary, so that each write's byte range is known: ``write`` and
    ``write_text`` return ``(start, end)`` (for ordering the blocks at the end without
    reading the file again).
    """

    def __init__(self, path: Path, columns: tuple[str, ...]):
        self.path, self.columns = path, columns
        new = not path.exists() or path.stat().st_size == 0
        self._fh = open(path, "ab")
        self.pos = path.stat().st_size
        if new:
            self.write([columns])

    def write(self, rows: Iterable) -> tuple[int, int]:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(rows)
        return self.write_text(buf.getvalue())

    def write_text(self, text: str) -> tuple[int, int]:
        data = text.encode("utf-8", "backslashreplace")   # (a path that is not UTF-8)
        start = self.pos
        self._fh.write(data)
        self._fh.flush()
        self.pos += len(data)
        return start, self.pos

    def close(self) -> None:
        self._fh.close()


def read_csv_rows(path: Path, columns: tuple[str, ...]) -> list[list[str]]:
    """Rows of a working CSV, without a torn last line (a kill mid-write)."""
    if not path.exists() or path.stat().st_size == 0:
        return []
    with open(path, newline="", encoding="utf-8") as fh:
        text = fh.read()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(text.splitlines()))
    if not rows:
        return []
    if tuple(rows[0]) != tuple(columns):
        raise PilevisionError(f"{path}: columns differ from this version's "
                              f"{path.name}; use --force to start again")
    return [r for r in rows[1:] if len(r) == len(columns)]


def sort_csv_blocks(path: Path, columns: tuple[str, ...], key, keep=None,
                    blocks: dict | None = None) -> dict:
    """Rewrite a working CSV sorted by ``key(source, frame)`` (None: file order), streaming,
    in O(frames) memory; returns the blocks of the file as written, ``{(source, frame):
    (start, end)}`` in file order.

    The rows of one frame stand together (a frame's rows are appended in one write), so
    the file is a sequence of blocks; only the blocks' keys and byte ranges are held, then
    copied in order. A frame written twice keeps its last block; ``keep(source, frame)``
    drops the blocks it rejects; a torn last line is dropped. The rewrite is atomic, and
    skipped when the file is already in order. ``blocks``: the byte ranges the writer
    recorded, in writing order (then the file is not scanned).
    """
    if not path.exists() or path.stat().st_size == 0:
        return {}
    with open(path, "rb") as fh:
        header = fh.readline()
        if tuple(next(csv.reader([header.decode("utf-8")]), ())) != tuple(columns):
            raise PilevisionError(f"{path}: columns differ from this version's "
                                  f"{path.name}; use --force to start again")
        if blocks is None:
            blocks, end = _scan_blocks(fh)
        else:
            end = max((b for _, b in blocks.values()), default=len(header))
    keys = [k for k in blocks if keep is None or keep(*k)]   # file order of last blocks
    if key is not None:
        keys.sort(key=lambda k: key(k[0], k[1]))
    spans = [blocks[k] for k in keys]
    # already in order, every block once, nothing dropped or torn: leave the file as it is
    if ((not spans or spans[0][0] == len(header)) and end == path.stat().st_size
            and all(a[1] == b[0] for a, b in zip(spans, spans[1:]))
            and (not spans or spans[-1][1] == end)):
        return {k: blocks[k] for k in keys}
    out_blocks = {}
    with open(path, "rb") as src_fh, atomic_open(path, "wb") as out:
        out.write(header)
        pos = len(header)
        for k in keys:
            a, b = blocks[k]
            src_fh.seek(a)
            out.write(src_fh.read(b - a))
            out_blocks[k] = (pos, pos + b - a)
            pos += b - a
    return out_blocks


def _scan_blocks(fh) -> tuple[dict, int]:
    """Blocks ``{(source, frame): (start, end)}`` (a frame's last block; dict order = order
    of last blocks) of a CSV whose header was read, and the end of its last whole line."""
    blocks: dict = {}
    cur, start, pos = None, fh.tell(), fh.tell()
    for line in iter(fh.readline, b""):
        if not line.endswith(b"\n"):
            break                                       # torn last line
        if line.startswith(b'"'):                         # a quoted source name
            src, frame = next(csv.reader([line.decode("utf-8")]))[:2]
        else:
            src_b, frame_b = line.split(b",", 2)[:2]
            src, frame = src_b.decode("utf-8"), frame_b
        k = (src, int(frame))
        if k != cur:
            if cur is not None:
                blocks.pop(cur, None)  # re-insert: dict order = order of last blocks
                blocks[cur] = (start, pos)
            cur, start = k, pos
        pos += len(line)
    if cur is not None:
        blocks.pop(cur, None)
        blocks[cur] = (start, pos)
    return blocks, pos


def status_counts(path: Path) -> dict:
    """Rows of a frames table by ``status`` (its fourth column), read line by line."""
    counts: dict[str, int] = {}
    if not path.exists():
        return counts
    with open(path, newline="", encoding="utf-8", errors="surrogateescape") as fh:
        rows = csv.reader(fh)
        next(rows, None)
        for r in rows:
            if len(r) > 3:
                counts[r[3]] = counts.get(r[3], 0) + 1
    return counts


def csv_sorted(path: Path, key) -> bool:
    """Whether a working CSV's rows are one a frame, in strictly increasing
    ``key(source, frame)`` order, with no torn last line (then it needs no sorting);
    streamed, in constant memory."""
    if not path.exists() or path.stat().st_size == 0:
        return True
    with open(path, "rb") as fh:
        fh.seek(-1, os.SEEK_END)
        if fh.read(1) != b"\n":
            return False
    prev = None
    with open(path, newline="", encoding="utf-8", errors="surrogateescape") as fh:
        rows = csv.reader(fh)
        next(rows, None)
        for r in rows:
            if len(r) < 2:
                return False
            k = key(r[0], int(r[1]))
            if prev is not None and not prev < k:
                return False
            prev = k
    return True


def write_csv_atomic(path: Path, columns, rows) -> None:
    """A whole CSV (header ``columns``, then ``rows``), written atomically."""
    with atomic_open(path, "w", newline="", encoding="utf-8",
                     errors="backslashreplace") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(columns)
        w.writerows(rows)


def write_json_atomic(path: Path, obj) -> None:
    """Strict JSON (NaN and infinities as null), written atomically."""
    atomic_write_text(path, dumps(obj, indent=2, default=_jsonable) + "\n")


def _jsonable(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (tuple, set, frozenset)):
        return list(obj)
    if hasattr(obj, "to_dict"):
        return obj.to_dict()
    if is_dataclass(obj) and not isinstance(obj, type):
        return asdict(obj)
    return repr(obj)


def calibration_dict(cal):
    if cal is None:
        return None
    if hasattr(cal, "to_json"):
        try:
            return json_clean(json.loads(cal.to_json()))
        except (TypeError, ValueError):
            pass
    return json_clean(cal, _jsonable)


def read_frames_table(path: str | os.PathLike):
    """``frames.csv`` as a DataFrame with the documented dtypes (source, status, error str)."""
    import pandas as pd

    return pd.read_csv(path, dtype={"source": str, "status": str, "error": str},
                       keep_default_na=True)
