"""The output folder's lock: one holder at a time, released when its process dies."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from pilevision.batch.lock import LOCK_NAME, OutputBusyError, OutputLock, holder


def test_a_second_lock_is_refused_naming_the_holder(tmp_path):
    with OutputLock(tmp_path / "out") as first:
        assert first.held
        with pytest.raises(OutputBusyError, match=rf"pid {os.getpid()}.*another --out"):
            OutputLock(tmp_path / "out").acquire()
    # released: the next run takes it
    with OutputLock(tmp_path / "out") as again:
        assert again.held
    assert holder(tmp_path / "out")["pid"] == os.getpid()


def _holding_process(out, ready):
    script = textwrap.dedent(f"""
        import time
        from pilevision.batch.lock import OutputLock
        lock = OutputLock({str(out)!r}).acquire()
        open({str(ready)!r}, "w").close()
        time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", script])
    t0 = time.monotonic()
    while not ready.exists():
        assert p.poll() is None and time.monotonic() - t0 < 30
        time.sleep(0.02)
    return p


def test_a_killed_holder_releases_the_lock(tmp_path):
    out = tmp_path / "out"
    p = _holding_process(out, tmp_path / "ready")
    try:
        with pytest.raises(OutputBusyError, match=f"pid {p.pid}"):
            OutputLock(out).acquire()
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    with OutputLock(out) as lock:        # kill -9 left no stale lock
        assert lock.held
    assert json.loads((out / LOCK_NAME).read_text())["pid"] == os.getpid()
