"""The profile store of a batch run: decimated surface profiles as Parquet parts.

``profiles.parquet/`` in the output folder is a folder of parts
(``part-000000.parquet``, ...), each a complete Parquet file with the columns of
:data:`pilevision.tables.PROFILE_STORE_COLUMNS` (types
:data:`pilevision.tables.PROFILE_STORE_TYPES`: ``x_cm``, ``h_cm``, ``h_fit_cm`` as
float32, in steps of 4e-6 cm at 45 cm, four orders of magnitude below a 1080p
pixel), sorted by ``(source, frame)``, one row group per run of at most
:data:`ROW_GROUP_FRAMES` frames of one source. A part is written to a hidden temporary
file and renamed when its footer is on disk, so a killed writer leaves only whole parts
(a part without its footer is never read; the temporary file is removed when the store
is opened again). Each part's footer lists the frames it holds, with the row group of
each (``-1``: a frame that has no profile), under the key ``pilevision.frames``: a frame
is *complete* (:func:`complete_frames`) when a part lists it. A frame written twice (a
resumed run redoing it) keeps the rows of its last part.

The folder reads as one table with ``pandas.read_parquet(out / "profiles.parquet")`` or
``pyarrow.dataset`` (hidden files are skipped); :func:`read_profiles` reads only the
parts and row groups of the frames asked for, and reads ``profiles.csv`` too (a run with
``--profiles-format csv``), in chunks.
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np

from .. import tables
from .._atomic import _umask

__all__ = ["STORE_NAME", "FORMATS", "ROW_GROUP_FRAMES", "PART_FRAMES", "ProfileStore",
           "check_format", "check_resume_format", "complete_frames", "open_for_run",
           "profile_keys", "read_profiles", "store_path"]

#: the store's folder in a run's output folder
STORE_NAME = "profiles.parquet"

#: values of ``--profiles-format``
FORMATS = ("parquet", "csv")

#: frames of one source per row group (the unit a reader reads: ~13k rows, ~40 kB)
ROW_GROUP_FRAMES = 64

#: frames buffered before a part is written (a kill loses at most these, or those of
#: the last :data:`PART_SECONDS`)
PART_FRAMES = 1000

#: a part is also written when the oldest buffered frame is this old (seconds)
PART_SECONDS = 30.0

_META_KEY = b"pilevision.frames"
_PART_RE = re.compile(r"^part-(\d{6,})\.parquet$")


def store_path(out_dir) -> Path:
    """The store's folder in ``out_dir``."""
    return Path(out_dir) / STORE_NAME


def _schema():
    import pyarrow as pa
    return pa.schema([(c, pa.type_for_alias(tables.PROFILE_STORE_TYPES[c]))
                      for c in tables.PROFILE_STORE_COLUMNS])


def _parts(folder: Path) -> list[tuple[int, Path]]:
    """``(number, path)`` of the store's whole parts, in writing order."""
    if not folder.is_dir():
        return []
    out = []
    for p in folder.iterdir():
        m = _PART_RE.match(p.name)
        if m:
            out.append((int(m.group(1)), p))
    return sorted(out)


class ProfileStore:
    """Appends profiles to a run's store, a part at a time (see the module's notes).

    Parameters
    ----------
    out_dir : path
        The run's output folder (the store is ``out_dir / "profiles.parquet"``).
    part_frames, part_seconds : optional
        When a part is written: :data:`PART_FRAMES` frames buffered, or the oldest
        buffered frame :data:`PART_SECONDS` old.

    Notes
    -----
    ``add`` takes every frame of the run, also those without a profile (``None`` or no
    points), so that :func:`complete_frames` knows them; ``close`` writes the last part.
    Memory: the buffered frames (``part_frames`` x 200 points x 12 bytes), not the run.
    """

    def __init__(self, out_dir, *, part_frames: int = PART_FRAMES,
                 part_seconds: float = PART_SECONDS):
        self.folder = store_path(out_dir)
        self.folder.mkdir(parents=True, exist_ok=True)
        for p in self.folder.glob(".part-*.tmp"):         # a part a killed writer left
            p.unlink(missing_ok=True)
        parts = _parts(self.folder)
        self.next_part = parts[-1][0] + 1 if parts else 0
        self.part_frames, self.part_seconds = int(part_frames), float(part_seconds)
        self._buf: dict = {}            # (source, frame) -> (m, 3) float32 or None
        self._t0 = None

    @staticmethod
    def prefetch() -> None:
        """Import the libraries :meth:`flush` writes with (pyarrow, which imports pandas:
        about 0.45 s of one core) on a thread now, while this process waits (for the
        workers of the process executor to start), rather than after the last frame."""
        import importlib
        import threading

        def load():
            for name in ("pyarrow.parquet", "pandas"):
                try:
                    importlib.import_module(name)
                except Exception:         # (said where they are used, if they are)
                    return

        threading.Thread(target=load, name="pilevision-prefetch").start()

    def add(self, source: str, frame: int, profile) -> None:
        """Buffer one frame's profile (``(m, 3)``: x_cm, h_cm, h_fit_cm; None: none)."""
        if profile is not None:
            profile = np.asarray(profile, dtype=np.float32).reshape(-1, 3)
            if not len(profile):
                profile = None
        if self._t0 is None:
            self._t0 = time.monotonic()
        k = (str(source), int(frame))
        self._buf.pop(k, None)
        self._buf[k] = profile
        if (len(self._buf) >= self.part_frames
                or time.monotonic() - self._t0 >= self.part_seconds):
            self.flush()

    def flush(self) -> None:
        """Write the buffered frames as one part (nothing when none are buffered)."""
        if not self._buf:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        keys = sorted(self._buf)
        groups, cur = [], []
        for k in keys:                  # row groups: one source, <= ROW_GROUP_FRAMES
            if cur and (k[0] != cur[0][0] or len(cur) >= ROW_GROUP_FRAMES):
                groups.append(cur)
                cur = []
            cur.append(k)
        groups.append(cur)
        index, tabs = [], []
        for keys_g in groups:
            with_pts = [k for k in keys_g if self._buf[k] is not None]
            rg = len(tabs) if with_pts else -1
            index.extend([k[0], k[1], rg if self._buf[k] is not None else -1]
                         for k in keys_g)
            if not with_pts:
                continue
            arrs = [self._buf[k] for k in with_pts]
            n = np.array([len(a) for a in arrs])
            xyz = np.concatenate(arrs)
            frames = np.repeat(np.array([k[1] for k in with_pts], np.int64), n)
            tabs.append(pa.table({
                "source": pa.DictionaryArray.from_arrays(
                    pa.array(np.zeros(len(xyz), np.int32)), pa.array([keys_g[0][0]])
                ).cast(pa.string()),
                "frame": pa.array(frames), "x_cm": pa.array(xyz[:, 0]),
                "h_cm": pa.array(xyz[:, 1]), "h_fit_cm": pa.array(xyz[:, 2])},
                schema=_schema()))
        schema = _schema().with_metadata({_META_KEY: json.dumps(index).encode()})
        path = self.folder / f"part-{self.next_part:06d}.parquet"
        tmp = self.folder / f".{path.name}.{os.getpid()}.tmp"
        try:
            with pq.ParquetWriter(str(tmp), schema, compression="zstd",
                                  use_dictionary=["source", "frame"]) as w:
                for t in tabs:
                    w.write_table(t.replace_schema_metadata(schema.metadata),
                                  row_group_size=len(t))
                if not tabs:                    # frames without profiles only
                    w.write_table(schema.empty_table())
            fd = os.open(tmp, os.O_RDONLY)     # the footer on disk before the rename
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        self.next_part += 1
        self._buf.clear()
        self._t0 = None

    def close(self) -> None:
        """Write the last part."""
        self.flush()


# --------------------------------------------------------------------------- reading
#: the last index read: ((path, inode, mtime_ns, size) of each part, (frames, parts))
_INDEX_CACHE: list = [None, None]


def _index(folder: Path):
    """``(frames, parts)``: the frames the store's parts list, one row a frame (that of
    the last part listing it), as a DataFrame with ``source``, ``frame``, ``part`` (an
    index into ``parts``, their paths) and row group ``rg`` (-1: listed without a
    profile). The last store's index is kept while its parts stay as they are (same
    paths, inodes, sizes and modification times): a report reading its profiles a block
    at a time reads the footers once. Callers do not modify the frame returned."""
    listing = _parts(folder)
    stamp = []
    for _, path in listing:
        st = path.stat()
        stamp.append((str(path), st.st_ino, st.st_mtime_ns, st.st_size))
    stamp = (str(folder), tuple(stamp))
    if _INDEX_CACHE[0] == stamp:
        return _INDEX_CACHE[1]
    got = _read_index(listing)
    _INDEX_CACHE[:] = [stamp, got]
    return got


def forget_index() -> None:
    """Drop the index :func:`_index` keeps (a long run's: some 10 MB)."""
    _INDEX_CACHE[:] = [None, None]


def _read_index(listing):
    import pandas as pd
    import pyarrow.parquet as pq

    srcs, frames, rgs, nums, parts = [], [], [], [], []
    names: dict = {}            # (one string object a source, not one a frame)
    for _, path in listing:
        listed = json.loads((pq.read_schema(path).metadata or {}).get(_META_KEY, b"[]"))
        if not listed:
            continue
        s, f, rg = zip(*listed)
        srcs.extend(names.setdefault(x, x) for x in s)
        frames.append(np.asarray(f, np.int64))
        rgs.append(np.asarray(rg, np.int32))
        nums.append(np.full(len(listed), len(parts), np.int32))
        parts.append(path)
    if not parts:
        return pd.DataFrame({"source": pd.Series(dtype=str),
                             "frame": pd.Series(dtype=np.int64),
                             "part": pd.Series(dtype=np.int32),
                             "rg": pd.Series(dtype=np.int32)}), parts
    df = pd.DataFrame({"source": pd.Series(srcs, dtype=str),
                       "frame": np.concatenate(frames), "part": np.concatenate(nums),
                       "rg": np.concatenate(rgs)})
    return df.drop_duplicates(["source", "frame"], keep="last"), parts


def complete_frames(out_dir) -> set:
    """``(source, frame)`` of the frames whose profile the store holds whole (with or
    without points); empty when there is no store. For ``--resume``."""
    idx, _ = _index(store_path(out_dir))
    return set(zip(idx["source"], idx["frame"].tolist()))


class _Want:
    """The selection :func:`read_profiles` takes: a predicate on ``(source, frame)``, and
    the frame numbers and sources it can only be among (None: any), for vectorised
    pre-filtering."""

    def __init__(self, frames, sources):
        self.sources = None if sources is None else {str(s) for s in sources}
        self.pairs, self.frames = None, None
        if frames is not None:
            frames = list(frames)
            if frames and isinstance(frames[0], (tuple, list)):
                self.pairs = {(str(s), int(f)) for s, f in frames}
                self.frames = {f for _, f in self.pairs}
            else:
                self.frames = {int(f) for f in frames}

    def __call__(self, s, f) -> bool:
        return ((self.sources is None or s in self.sources)
                and (self.frames is None or f in self.frames)
                and (self.pairs is None or (s, f) in self.pairs))


def read_profiles(out_dir, frames=None, sources=None, columns=None):
    """The profiles of a run, as a DataFrame sorted by source and frame.

    Parameters
    ----------
    out_dir : path
        The run's output folder: its ``profiles.parquet`` store, else its
        ``profiles.csv``.
    frames : iterable, optional
        Frame numbers, or ``(source, frame)`` pairs; default all.
    sources : iterable of str, optional
        Sources to read; default all.
    columns : iterable of str, optional
        Value columns among ``x_cm``, ``h_cm``, ``h_fit_cm`` (``source`` and ``frame``
        always come); default all.

    Returns
    -------
    pandas.DataFrame or None
        Columns ``source``, ``frame`` and ``columns`` (float32 from the store, float64
        from a CSV), or None when the run has neither file.

    Notes
    -----
    From the store only the row groups holding the frames asked for are read (their
    parts' footers tell which); a CSV is read in chunks of 200,000 rows, keeping the rows
    asked for, so memory follows the rows returned, not the file.
    """
    import pandas as pd

    cols = list(tables.PROFILE_COLUMNS[2:] if columns is None else columns)
    bad = [c for c in cols if c not in tables.PROFILE_COLUMNS[2:]]
    if bad:
        raise ValueError(f"columns: not profile value columns: {bad}")
    want = _Want(frames, sources)
    folder = store_path(out_dir)
    if folder.is_dir():
        return _read_store(folder, want, cols)
    path = Path(out_dir) / "profiles.csv"
    if not path.is_file():
        return None
    parts = []
    for chunk in pd.read_csv(path, usecols=["source", "frame", *cols], chunksize=200_000,
                             dtype={"source": str}):
        chunk["source"] = chunk["source"].fillna("")
        if want.frames is not None:
            chunk = chunk.loc[chunk["frame"].isin(want.frames)]
        if want.sources is not None:
            chunk = chunk.loc[chunk["source"].isin(want.sources)]
        if want.pairs is not None and len(chunk):
            chunk = chunk.loc[[want(s, int(f)) for s, f in zip(chunk["source"],
                                                               chunk["frame"])]]
        if len(chunk):
            parts.append(chunk)
    out = (pd.concat(parts, ignore_index=True) if parts
           else pd.DataFrame(columns=["source", "frame", *cols]))
    return (out.loc[:, ["source", "frame", *cols]]
            .sort_values(["source", "frame"], kind="stable").reset_index(drop=True))


def _read_store(folder: Path, want, cols):
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    idx, paths = _index(folder)
    idx = idx.loc[idx["rg"].to_numpy() >= 0]
    if want.frames is not None:
        idx = idx.loc[idx["frame"].isin(want.frames)]
    if want.sources is not None:
        idx = idx.loc[idx["source"].isin(want.sources)]
    by_part: dict = {}
    for s, f, part, rg in zip(idx["source"], idx["frame"].tolist(), idx["part"].tolist(),
                              idx["rg"].tolist()):
        if want(s, f):
            by_part.setdefault(paths[part], {}).setdefault(rg, set()).add((s, f))
    tabs = []
    for path in sorted(by_part):
        pf = pq.ParquetFile(path)
        for rg, keys in sorted(by_part[path].items()):   # a row group: one source
            t = pf.read_row_group(rg, columns=["source", "frame", *cols])
            # the rows of the frames asked for whose last part this is
            mask = np.isin(t.column("frame").to_numpy(), [f for _, f in keys])
            tabs.append(t.filter(pa.array(mask)))
    if not tabs:
        return pd.DataFrame({"source": pd.Series(dtype=str),
                             "frame": pd.Series(dtype=np.int64),
                             **{c: pd.Series(dtype=np.float32) for c in cols}})
    df = pa.concat_tables(tabs).to_pandas()
    df["source"] = df["source"].astype(str)
    return df.sort_values(["source", "frame"], kind="stable").reset_index(drop=True)


def profile_keys(out_dir):
    """``(source, frame)`` of the frames with profile points, as a DataFrame with those
    two columns (one row a frame), or None when the run has no profiles. Read from the
    parts' footers alone for the store; by a chunked scan of ``profiles.csv``."""
    import pandas as pd

    folder = store_path(out_dir)
    if folder.is_dir():
        idx, _ = _index(folder)
        idx = idx.loc[idx["rg"].to_numpy() >= 0, ["source", "frame"]]
        return idx.sort_values(["source", "frame"]).reset_index(drop=True)
    path = Path(out_dir) / "profiles.csv"
    if not path.is_file():
        return None
    seen = []
    for chunk in pd.read_csv(path, usecols=["source", "frame"], chunksize=500_000,
                             dtype={"source": str}):
        chunk["source"] = chunk["source"].fillna("")
        seen.append(chunk.drop_duplicates())
    if not seen:
        return pd.DataFrame(columns=["source", "frame"])
    return (pd.concat(seen).drop_duplicates().sort_values(["source", "frame"])
            .reset_index(drop=True))


def check_resume_format(out_dir, fmt: str) -> None:
    """Refuse to resume a run whose profiles are stored in another format than ``fmt``
    (its ``run.json`` says which; for a run that does not, the files it has)."""
    from ..errors import OutputExistsError

    out = Path(out_dir)
    try:
        before = json.loads((out / "run.json").read_text()).get("profiles_format")
    except (OSError, ValueError, AttributeError):
        before = None
    if before is None:
        before = ("parquet" if store_path(out).is_dir()
                  else "csv" if (out / "profiles.csv").is_file() else None)
    if before is not None and before != fmt:
        raise OutputExistsError(f"{out}: its profiles are stored as {before}; resume with "
                                f"--profiles-format {before}, or start over with --force")


def open_for_run(out_dir, fmt: str, resume: bool, done: set):
    """``(the store a run writes or None for CSV, the frames it keeps)``: a fresh run
    starts without a store; a resumed one keeps the frames of ``done`` whose profile the
    store holds whole (the others are done again)."""
    import shutil

    folder = store_path(out_dir)
    if not resume:
        shutil.rmtree(folder, ignore_errors=True)
        done = set()
    if fmt != "parquet":
        return None, done
    if resume:
        done = done & complete_frames(out_dir)
    return ProfileStore(out_dir, part_frames=PART_FRAMES, part_seconds=PART_SECONDS), done


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS` (ValueError naming the option)."""
    if fmt not in FORMATS:
        raise ValueError(f"--profiles-format: must be one of {', '.join(FORMATS)}, "
                         f"got {fmt!r}")
    return fmt
