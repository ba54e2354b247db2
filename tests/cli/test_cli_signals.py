"""Ctrl-C and SIGTERM in the command line's process (pilevision.cli.app): a signal that
lands where Python cannot raise it (a weakref callback, as importlib's module locks run)
is not lost: the command still stops."""

import os
import signal
import time
import weakref

import pytest

from pilevision.cli.app import Stopped, _stop_on_signals


def test_a_signal_inside_a_weakref_callback_still_stops_the_command():
    restore = _stop_on_signals(process_ends=False)
    try:
        class Thing:
            pass

        def callback(_ref):
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):       # the handler runs here: its exception is dropped
                pass

        thing = Thing()
        ref = weakref.ref(thing, callback)
        with pytest.raises(Stopped) as exc:
            del thing
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                time.sleep(0.001)
        assert exc.value.signum == signal.SIGINT
        assert ref() is None
    finally:
        restore()
