"""The report on a run whose profiles are in the Parquet store: the same figures' data as
from ``profiles.csv``, and only the drawn frames' profiles read."""

import shutil

import numpy as np
import pandas as pd
import pytest
from test_report import make_run

from pilevision.batch import profile_store as ps
from pilevision.report import build, plots


def _to_store(folder):
    """The run's profiles.csv written into the store through its writer, the CSV removed."""
    prof = pd.read_csv(folder / "profiles.csv")
    st = ps.ProfileStore(folder)
    for (src, frame), g in prof.groupby(["source", "frame"], sort=False):
        st.add(src, frame, g[["x_cm", "h_cm", "h_fit_cm"]].to_numpy())
    st.close()
    (folder / "profiles.csv").unlink()


@pytest.fixture
def drawn(monkeypatch):
    """The profile tables the two profile figures are handed, by figure."""
    seen = {"profiles": [], "contours": []}
    for name, key in (("plot_profiles", "profiles"), ("plot_contours", "contours")):
        real = getattr(plots, name)

        def spy(df, keys, *a, _real=real, _key=key, **kw):
            seen[_key].append((None if df is None else df.copy(), list(keys)))
            return _real(df, keys, *a, **kw)
        monkeypatch.setattr(plots, name, spy)
    return seen


def test_report_on_a_parquet_run_draws_the_same_data(tmp_path, drawn):
    csv_dir, pq_dir = tmp_path / "csv", tmp_path / "pq"
    csv_dir.mkdir()
    make_run(csv_dir, n=40)
    shutil.copytree(csv_dir, pq_dir)
    _to_store(pq_dir)
    a = build.build_report(csv_dir)
    b = build.build_report(pq_dir)
    assert a["figure_stages"] == b["figure_stages"] and len(a["figure_stages"]) == 5
    assert a["energy_fit"] == b["energy_fit"]
    for fig in ("profiles", "contours"):
        (da, ka), (db, kb) = drawn[fig]
        assert ka == kb and ka
        for src, frame in ka:
            pa_ = da[(da.source == src) & (da.frame == frame)]
            pb_ = db[(db.source == src) & (db.frame == frame)]
            assert len(pa_) == len(pb_) > 0
            cols = ["x_cm", "h_cm", "h_fit_cm"]
            np.testing.assert_array_equal(pb_[cols].to_numpy(),
                                          pa_[cols].to_numpy().astype(np.float32))
        # only the frames the figures draw were read, from either format
        drawn_keys = {tuple(k) for k in drawn["profiles"][0][1] + drawn["contours"][0][1]}
        for df in (da, db):
            assert set(zip(df.source, df.frame)) == drawn_keys
    for name in build.FIGURE_NAMES.values():
        assert (pq_dir / "figures" / name).is_file()
