"""Logging to a pipe whose reader has gone does not stop the work."""

import logging
import os

from pilevision._logging import PipeSafeHandler


def test_a_closed_pipe_makes_the_handler_quiet_not_fatal():
    r, w = os.pipe()
    stream = os.fdopen(w, "w", buffering=1)
    os.close(r)                                   # the reader (head -1) has exited
    h = PipeSafeHandler(stream)
    log = logging.getLogger("pilevision.test_pipe")
    log.addHandler(h)
    log.propagate = False
    try:
        for i in range(3):
            log.warning("line %d", i)             # raises BrokenPipeError without the handler
        assert h.closed_pipe
    finally:
        log.removeHandler(h)
        log.propagate = True


def test_an_open_stream_gets_every_line(tmp_path):
    path = tmp_path / "log.txt"
    with open(path, "w") as f:
        h = PipeSafeHandler(f)
        log = logging.getLogger("pilevision.test_pipe2")
        log.addHandler(h)
        log.propagate = False
        log.warning("one")
        log.warning("two")
        log.removeHandler(h)
    assert path.read_text().splitlines() == ["one", "two"]
    assert not h.closed_pipe


def test_a_stream_whose_reader_has_gone_swallows_writes_and_points_at_devnull():
    from pilevision._logging import PipeSafeStream

    r, w = os.pipe()
    raw = os.fdopen(w, "w")
    os.close(r)
    s = PipeSafeStream(raw)
    assert s.write("lost\n") == 5                 # no BrokenPipeError
    assert s.closed_pipe
    s.write("after\n")
    s.flush()
    raw.write("the interpreter's flush at exit\n")
    raw.flush()                                   # fd now os.devnull: no error either
    raw.close()
