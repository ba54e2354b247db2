"""``--resume`` of the batch layer (private): what makes a run's rows what they are, and
the refusal to continue a run with other settings.

A run records its fingerprint (options, frame selection, per-frame function, given
calibration, the inputs' identities) in ``run.json``; a resumed run must match it, so
that rows of two settings never mix silently.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path

from ..errors import OutputExistsError, PilevisionError
from ..io.video import Source
from ..options import FrameOptions
from .lock import LOCK_NAME

__all__ = ["OUTPUTS", "ROWS_INDEX", "check_resume", "expected_profile_rows", "input_identity",
           "normalized_options", "prepare_out_dir", "profile_rows_in", "profile_rows_json",
           "recorded_run", "write_profile_rows"]

log = logging.getLogger("pilevision.batch.run")

#: the working files a run writes first (a fresh run with --force removes them)
OUTPUTS = ("frames.csv", "profiles.csv", "run.json")


def names_sha1(paths) -> str:
    return hashlib.sha1("\n".join(os.path.basename(p) for p in paths).encode()).hexdigest()


def _head_sha1(path) -> str:
    with open(path, "rb") as fh:
        return hashlib.sha1(fh.read(1 << 20)).hexdigest()


def input_identity(src: Source) -> dict:
    """What tells an input from another of the same name, for ``--resume``: a video's path,
    size, modification time and the SHA-1 of its first MiB; an image sequence's files in
    frame order, each name with its size (files appended since keep the earlier ones'
    frame numbers)."""
    if src.kind == "video":
        path = src.paths[0]
        try:
            st = os.stat(path)
            return {"kind": "video", "path": os.path.abspath(path), "bytes": st.st_size,
                    "mtime": st.st_mtime, "head_sha1": _head_sha1(path)}
        except OSError:
            return {"kind": "video", "path": os.path.abspath(path)}
    files = []
    for p in src.paths:
        try:
            size = os.path.getsize(p)
        except OSError:
            size = None
        files.append([os.path.basename(p), size])
    return {"kind": "images", "files": files}


def changed_inputs(before, now) -> list[str]:
    """What makes the inputs of a resumed run other than those of the rows written (an
    input added or dropped, a video replaced by another take of the same name, image
    files renamed, inserted or rewritten), one phrase each."""
    if not isinstance(before, dict):
        return ["inputs: not recorded"]
    out = []
    gone, new = sorted(before.keys() - now.keys()), sorted(now.keys() - before.keys())
    if gone or new:
        out.append("inputs: " + ", ".join([f"{n} then, not now" for n in gone[:2]]
                                          + [f"{n} now, not then" for n in new[:2]]))
    for name in sorted(before.keys() & now.keys()):
        a, b = before[name], now[name]
        if not isinstance(a, dict) or a.get("kind") != b.get("kind"):
            out.append(f"input {name}: another kind of input")
        elif a["kind"] == "video":
            for key, what in (("path", "path"), ("bytes", "size"), ("head_sha1", "contents"),
                              ("mtime", "modification time")):
                if key in a and a.get(key) != b.get(key):
                    out.append(f"input {name}: another {what} than the file of the rows "
                               f"written ({a.get(key)!r} then, {b.get(key)!r} now)")
                    break
        elif "files" in a and isinstance(a["files"], list):
            then, now_files = a["files"], b["files"]
            n = len(then)
            if len(now_files) < n or [list(f) for f in now_files[:n]] != \
                    [list(f) for f in then]:
                first = next((i for i, (x, y) in enumerate(zip(then, now_files))
                              if list(x) != list(y)), min(n, len(now_files)))
                was = then[first] if first < n else None
                is_ = now_files[first] if first < len(now_files) else None
                out.append(f"input {name}: its first {n} files (name, size) are not those "
                           f"of the rows written (file {first + 1}: {was} then, {is_} now)")
        elif a.get("names_sha1") is not None:       # a record of an earlier version
            n = int(a.get("files", 0))
            paths = [f[0] for f in b.get("files", [])][:n]
            if len(paths) < n or names_sha1(paths) != a.get("names_sha1"):
                out.append(f"input {name}: its first {n} files are not those of the rows "
                           "written (renamed, removed or inserted)")
    return out


def normalized_options(d):
    """Recorded pipeline options with every field (a record of an earlier version lacks
    those added since, which take their defaults); as they were if they do not read."""
    try:
        return FrameOptions.from_dict(d).to_dict()
    except (TypeError, ValueError):
        return d


def recorded_run(out: Path) -> dict | None:
    """The fingerprint ``run.json`` records, None when the folder holds no run yet (no
    run.json and no rows); :class:`OutputExistsError` when it cannot be read."""
    path = out / "run.json"
    if not path.exists():
        frames = out / "frames.csv"
        if frames.exists() and frames.stat().st_size and \
                frames.read_bytes().count(b"\n") > 1:
            raise OutputExistsError(f"{path}: missing, so the rows of frames.csv cannot be "
                                    "checked against this run's settings; run without "
                                    "--resume and with --force to start over")
        return None
    try:
        run = json.loads(path.read_text(encoding="utf-8"))["run"]
        if not isinstance(run, dict):
            raise TypeError
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise OutputExistsError(f"{path}: damaged (not a run record this version reads), so "
                                "the rows cannot be checked against this run's settings; "
                                "run without --resume and with --force to start over") \
            from None
    return run


def check_resume(out: Path, fingerprint: dict, normalize=None) -> None:
    """Refuse to resume a run with other inputs, options, frame selection or calibration
    than the rows already written (they would mix silently), or whose ``run.json`` cannot
    be read; another per-frame function is only warned about (a test's wrapper, a patched
    function). ``normalize``: applied to both runs' options before they are compared."""
    before = recorded_run(out)
    if before is None or before == fingerprint:
        return
    if before.get("frame_fn") != fingerprint.get("frame_fn"):
        log.warning("%s: resumed with another per-frame function (%s, was %s)", out,
                    fingerprint.get("frame_fn"), before.get("frame_fn"))
    diffs = changed_inputs(before.get("inputs"), fingerprint.get("inputs"))
    for part in ("options", "selection", "calibration"):
        a, b = before.get(part), fingerprint.get(part)
        if part == "options" and normalize is not None:
            a, b = normalize(a), normalize(b)
        if a == b:
            continue
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    diffs.append(f"{part} {k}: {a.get(k)!r} then, {b.get(k)!r} now")
        else:
            diffs.append(f"{part}: {a!r} then, {b!r} now")
    if not diffs:
        return
    raise OutputExistsError(f"{out}: cannot resume with other settings than the run it "
                            f"continues ({'; '.join(diffs[:4])}); run with the same "
                            "settings, or without --resume and with --force to start over")


# --------------------------------------------------------------------------- row counts
#: the working index of a run: ``source,frame,profile_rows`` for every frame written
#: (appended before its frames.csv row), so that a damaged profiles.csv is told from a
#: whole one; run.json's ``profile_rows`` holds the same once the run is done
ROWS_INDEX = ".pilevision.rows.csv"
ROWS_COLUMNS = ("source", "frame", "profile_rows")


def expected_profile_rows(out: Path) -> dict:
    """``{(source, frame): profile rows written}`` as run.json and the working index
    record them (the index, written later, wins)."""
    counts: dict = {}
    try:
        rec = json.loads((out / "run.json").read_text(encoding="utf-8")).get("profile_rows")
    except (OSError, ValueError, AttributeError):
        rec = None
    if isinstance(rec, dict):
        for src, pairs in rec.items():
            for frame, n in pairs if isinstance(pairs, list) else ():
                counts[(src, int(frame))] = int(n)
    from .sinks import read_csv_rows
    try:
        rows = read_csv_rows(out / ROWS_INDEX, ROWS_COLUMNS)
    except PilevisionError:
        rows = []
    for src, frame, n in rows:
        try:
            counts[(src, int(frame))] = int(n)
        except ValueError:
            continue
    return counts


def write_profile_rows(out: Path, counts: dict) -> None:
    """The working index anew, with ``counts`` only (atomically)."""
    from .sinks import write_csv_atomic
    write_csv_atomic(out / ROWS_INDEX, ROWS_COLUMNS,
                     [[s, f, n] for (s, f), n in counts.items()])


def profile_rows_json(counts: dict, frames) -> dict:
    """run.json's ``profile_rows``: ``{source: [[frame, rows], ...]}`` for ``frames``."""
    out: dict = {}
    for k in frames:
        if k in counts:
            out.setdefault(k[0], []).append([k[1], counts[k]])
    return out


def profile_rows_in(path: Path) -> dict:
    """``{(source, frame): rows}`` of each frame's last block in a profiles.csv (whole
    lines only; a missing file has none)."""
    import csv

    counts: dict = {}
    if not path.exists():
        return counts
    cur, n = None, 0
    with open(path, "rb") as fh:
        fh.readline()                                     # the header
        for line in iter(fh.readline, b""):
            if not line.endswith(b"\n"):
                break                                     # torn last line
            if line.startswith(b'"'):
                src, frame = next(csv.reader([line.decode("utf-8", "replace")]))[:2]
            else:
                src_b, frame_b = line.split(b",", 2)[:2]
                src, frame = src_b.decode("utf-8", "replace"), frame_b
            try:
                k = (src, int(frame))
            except ValueError:
                continue
            if k != cur:
                if cur is not None:
                    counts[cur] = n
                cur, n = k, 0
            n += 1
    if cur is not None:
        counts[cur] = n
    return counts


def prepare_out_dir(out: Path, *, resume: bool, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise PilevisionError(f"{out}: exists and is not a folder")
    if any(p.name != LOCK_NAME for p in out.iterdir()) and not (resume or force):
        raise OutputExistsError(f"{out}: output folder is not empty; use --force to overwrite "
                              "or --resume to continue")
    out.mkdir(parents=True, exist_ok=True)
    for tmp in out.glob(".*.tmp"):       # an atomic write cut short (a disk full, a kill)
        tmp.unlink(missing_ok=True)
    if force and not resume:
        for name in (*OUTPUTS, ROWS_INDEX):
            (out / name).unlink(missing_ok=True)
