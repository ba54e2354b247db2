"""The Parquet profile store: round trip against a run's results, a killed writer, resume,
frames and profiles against each other, the CSV on request, selective reads.

The per-frame function is test_batch's dummy, whose profile is known exactly: the image's
column means (h_cm) and twice them (h_fit_cm) against the column index (x_cm).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pandas as pd
import pytest
from support import N, W
from test_batch import dummy_fn, find_cal, media, run  # noqa: F401  (media: a fixture)

from pilevision import tables
from pilevision.batch import profile_store as ps
from pilevision.batch.run import read_frames_table
from pilevision.errors import OutputExistsError

pytestmark = pytest.mark.video


def _truth(frames, n):
    """Frame ``n``'s profile as dummy_fn makes it with ``scale=2`` (float64)."""
    cols = frames[n].astype(float).mean(axis=0)
    return np.column_stack([np.arange(W, dtype=float), cols, 2 * cols])


def test_store_round_trip_against_the_runs_results(media, tmp_path):
    d, frames = media
    s = run([d / "ok.mkv", d / "imgs"], tmp_path / "o", profiles_format="parquet",
            options={"scale": 2.0})
    out = tmp_path / "o"
    assert not (out / "profiles.csv").exists() and ps.store_path(out).is_dir()
    info = json.loads((out / "run.json").read_text())
    assert info["profiles_format"] == "parquet"
    prof = ps.read_profiles(out)
    assert tuple(prof.columns) == tables.PROFILE_STORE_COLUMNS == tables.PROFILE_COLUMNS
    assert prof["x_cm"].dtype == np.float32
    assert len(prof) == (2 * N - 1) * W                 # frame 7 of imgs failed: none
    for src in (str(d / "ok.mkv"), str(d / "imgs")):
        for n in range(N):
            got = prof[(prof.source == src) & (prof.frame == n)]
            if src.endswith("imgs") and n == 7:
                assert got.empty
                continue
            # float32: the value's nearest float32, exactly
            np.testing.assert_array_equal(got[["x_cm", "h_cm", "h_fit_cm"]].to_numpy(),
                                          _truth(frames, n).astype(np.float32))
    # the folder reads as one table with pandas too
    assert len(pd.read_parquet(ps.store_path(out))) == len(prof)
    assert s.n_frames == 2 * N


def test_frames_and_profiles_check_against_each_other(media, tmp_path):
    d, _ = media
    run([d / "ok.mkv", d / "imgs"], tmp_path / "o", profiles_format="parquet")
    out = tmp_path / "o"
    df = read_frames_table(out / "frames.csv")
    rows = set(zip(df["source"], df["frame"].astype(int)))
    assert ps.complete_frames(out) == rows            # every frame, failed ones too
    keys = ps.profile_keys(out)
    ok = set(zip(df.loc[df.status == "ok", "source"], df.loc[df.status == "ok", "frame"]))
    assert set(zip(keys["source"], keys["frame"])) == ok
    counts = ps.read_profiles(out).groupby(["source", "frame"]).size()
    assert (counts == W).all()


def test_selective_reads_read_only_the_row_groups_asked_for(tmp_path, monkeypatch):
    import pyarrow.parquet as pq

    rng = np.random.default_rng(1)
    st = ps.ProfileStore(tmp_path, part_frames=150)
    truth = {}
    for src in ("a.mp4", "b"):
        for f in range(300):
            p = None if f % 13 == 0 else rng.normal(size=(50, 3))
            truth[(src, f)] = p
            st.add(src, f, p)
    st.add("a.mp4", 5, np.full((4, 3), 7.0))          # written again: the last one counts
    truth[("a.mp4", 5)] = np.full((4, 3), 7.0)
    st.close()
    reads = []
    real = pq.ParquetFile.read_row_group
    monkeypatch.setattr(pq.ParquetFile, "read_row_group",
                        lambda self, i, **kw: reads.append(i) or real(self, i, **kw))
    got = ps.read_profiles(tmp_path, frames=[("b", 201), ("a.mp4", 5), ("a.mp4", 13)])
    assert len(reads) == 2                             # b's group of 201, the last part
    assert sorted(set(zip(got.source, got.frame))) == [("a.mp4", 5), ("b", 201)]
    np.testing.assert_array_equal(got.loc[got.frame == 5, ["x_cm", "h_cm", "h_fit_cm"]],
                                  truth[("a.mp4", 5)].astype(np.float32))
    np.testing.assert_array_equal(got.loc[got.source == "b", ["x_cm", "h_cm", "h_fit_cm"]],
                                  truth[("b", 201)].astype(np.float32))
    only = ps.read_profiles(tmp_path, frames=[1, 2], sources=["b"], columns=["h_cm"])
    assert list(only.columns) == ["source", "frame", "h_cm"]
    np.testing.assert_array_equal(only["h_cm"], np.concatenate(
        [truth[("b", 1)][:, 1], truth[("b", 2)][:, 1]]).astype(np.float32))
    with pytest.raises(ValueError, match="columns"):
        ps.read_profiles(tmp_path, columns=["y_cm"])
    assert ps.complete_frames(tmp_path) == set(truth)


def test_a_killed_writer_leaves_a_readable_store_and_resume_redoes_the_missing(media,
                                                                              tmp_path):
    """The process dies while a part is being written (its footer never written): the
    store reads the whole parts, and a resume does exactly the frames they lack."""
    d, frames = media
    run(d / "ok.mkv", tmp_path / "ref", profiles_format="parquet")
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        sys.path.insert(0, {str(__file__.rsplit('/', 2)[0])!r})
        import pyarrow.parquet as pq
        from pilevision.batch import profile_store
        from test_batch import dummy_fn, find_cal
        from pilevision.batch.run import run_batch
        profile_store.PART_FRAMES = 3
        calls = []
        real = pq.ParquetWriter.write_table
        def dying(self, table, *a, **kw):
            real(self, table, *a, **kw)
            calls.append(1)
            if len(calls) == 3:          # the third part: a row group, no footer
                os._exit(9)
        pq.ParquetWriter.write_table = dying
        run_batch({str(d / "ok.mkv")!r}, {str(tmp_path / "o")!r}, executor="serial",
                  frame_fn=dummy_fn, calibrate_fn=find_cal, progress=False, report=False)
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, timeout=120)
    assert r.returncode == 9, r.stderr.decode()[-2000:]
    out = tmp_path / "o"
    left = list(ps.store_path(out).glob(".part-*.tmp"))
    assert len(left) == 1 and left[0].stat().st_size > 0     # the half-written part
    src = str(d / "ok.mkv")
    assert ps.complete_frames(out) == {(src, n) for n in range(6)}
    assert len(read_frames_table(out / "frames.csv")) == 8   # rows ahead of the profiles
    got = ps.read_profiles(out)
    assert sorted(set(got.frame)) == list(range(6))
    s = run(d / "ok.mkv", out, resume=True, profiles_format="parquet")
    assert s.n_skipped == 6 and s.n_processed == N - 6
    assert not list(ps.store_path(out).glob(".part-*.tmp"))
    assert (out / "frames.csv").read_text() == (tmp_path / "ref" / "frames.csv").read_text()
    pd.testing.assert_frame_equal(ps.read_profiles(out), ps.read_profiles(tmp_path / "ref"))


def test_csv_on_request_is_the_csv_and_reads_the_same(media, tmp_path):
    d, _ = media
    inputs = [d / "ok.mkv", d / "imgs"]
    run(inputs, tmp_path / "pq", profiles_format="parquet")
    run(inputs, tmp_path / "csv", profiles_format="csv")
    csv_out = tmp_path / "csv"
    assert not ps.store_path(csv_out).exists()
    text = (csv_out / "profiles.csv").read_text()
    assert text.splitlines()[0] == ",".join(tables.PROFILE_COLUMNS)
    assert json.loads((csv_out / "run.json").read_text())["profiles_format"] == "csv"
    a, b = ps.read_profiles(tmp_path / "pq"), ps.read_profiles(csv_out)
    assert b["x_cm"].dtype == np.float64
    pd.testing.assert_frame_equal(a, b.astype({c: np.float32 for c in
                                               ("x_cm", "h_cm", "h_fit_cm")}),
                                  check_dtype=False)
    sel = ps.read_profiles(csv_out, frames=[(str(d / "imgs"), 3)], columns=["h_fit_cm"])
    pd.testing.assert_frame_equal(
        sel.reset_index(drop=True),
        b.loc[(b.source == str(d / "imgs")) & (b.frame == 3), ["source", "frame",
                                                              "h_fit_cm"]]
        .reset_index(drop=True))
    pd.testing.assert_frame_equal(ps.profile_keys(tmp_path / "pq"),
                                  ps.profile_keys(csv_out), check_dtype=False)


def test_resume_refuses_another_profiles_format(media, tmp_path):
    d, _ = media
    run(d / "ok.mkv", tmp_path / "o", profiles_format="csv", stop=4)
    with pytest.raises(OutputExistsError, match="--profiles-format csv") as e:
        run(d / "ok.mkv", tmp_path / "o", resume=True, profiles_format="parquet", stop=4)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="--profiles-format"):
        run(d / "ok.mkv", tmp_path / "x", profiles_format="feather")
    # a fresh run with --force replaces the CSV run, store and all
    run(d / "ok.mkv", tmp_path / "o", force=True, profiles_format="parquet", stop=4)
    assert ps.store_path(tmp_path / "o").is_dir()
    s = run(d / "ok.mkv", tmp_path / "o", resume=True, profiles_format="parquet", stop=4)
    assert s.n_skipped == 4 and s.n_processed == 0
