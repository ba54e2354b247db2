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

__all__ = ["OUTPUTS", "check_resume", "input_identity", "normalized_options",
           "prepare_out_dir"]

log = logging.getLogger("pilevision.batch.run")

#: the working files a run writes first (a fresh run with --force removes them)
OUTPUTS = ("frames.csv", "profiles.csv", "run.json")


def names_sha1(paths) -> str:
    return hashlib.sha1("\n".join(os.path.basename(p) for p in paths).encode()).hexdigest()


def input_identity(src: Source) -> dict:
    """What tells an input from another of the same name, for ``--resume``: a video's
    size and the hash of its first MiB; an image sequence's count of files and the hash
    of their names in order (files appended since keep the earlier ones' frame numbers)."""
    if src.kind == "video":
        path = src.paths[0]
        try:
            with open(path, "rb") as fh:
                head = hashlib.sha1(fh.read(1 << 20)).hexdigest()
            size = os.path.getsize(path)
        except OSError:
            return {"kind": "video"}
        return {"kind": "video", "bytes": size, "head_sha1": head}
    return {"kind": "images", "files": len(src.paths), "names_sha1": names_sha1(src.paths)}


def changed_inputs(before, now, sources) -> list[str]:
    """The inputs a resumed run reads that are not those of the rows written (a video
    replaced by another take of the same name; image files renamed or inserted)."""
    if not (isinstance(before, dict) and isinstance(now, dict)):
        return []                # a run from before inputs were recorded
    paths = {s.name: s.paths for s in sources}
    out = []
    for name in sorted(before.keys() & now.keys()):
        a, b = before[name], now[name]
        if not (isinstance(a, dict) and isinstance(b, dict)) or a.get("kind") != b.get("kind"):
            continue
        if a["kind"] == "video":
            if "bytes" in a and "bytes" in b and a != b:
                out.append(f"input {name}: not the file of the rows written (its size or "
                           "contents differ)")
        else:
            n = int(a.get("files", 0))
            if b.get("files", 0) < n or names_sha1(paths.get(name, ())[:n]) != \
                    a.get("names_sha1"):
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


def check_resume(out: Path, fingerprint: dict, sources=(), normalize=None) -> None:
    """Refuse to resume a run with other options, frame selection or calibration than the
    rows already written (they would mix silently); another per-frame function is only
    warned about (a test's wrapper, a patched function). ``normalize``: applied to both
    runs' options before they are compared."""
    try:
        before = json.loads((out / "run.json").read_text()).get("run")
    except (OSError, ValueError):
        return                       # nothing recorded (a run from before this check)
    if not isinstance(before, dict) or before == fingerprint:
        return
    if before.get("frame_fn") != fingerprint.get("frame_fn"):
        log.warning("%s: resumed with another per-frame function (%s, was %s)", out,
                    fingerprint.get("frame_fn"), before.get("frame_fn"))
    diffs = changed_inputs(before.get("inputs"), fingerprint.get("inputs"), sources)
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


def prepare_out_dir(out: Path, *, resume: bool, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise PilevisionError(f"{out}: exists and is not a folder")
    if any(p.name != LOCK_NAME for p in out.iterdir()) and not (resume or force):
        raise OutputExistsError(f"{out}: output folder is not empty; use --force to overwrite "
                              "or --resume to continue")
    out.mkdir(parents=True, exist_ok=True)
    if force and not resume:
        for name in OUTPUTS:
            (out / name).unlink(missing_ok=True)
