"""A signal that reaches the CLI disguised: rclpy's bindings turn an exception raised while
they convert a call's argument into their own RuntimeError, so a Ctrl-C at that instant would
read as a failed graph (exit 1, "error: Unable to convert call argument '0' to Python object",
seen once in a loaded suite) instead of an interruption (exit 130, "how to resume")."""
from __future__ import annotations

import signal

import pytest

from ehs_app.cli import common

pytestmark = pytest.mark.pure


def test_an_error_after_a_signal_is_the_signal_and_before_it_is_not() -> None:
    seen = list(common._signals_seen)
    common._signals_seen.clear()
    try:
        assert common.interrupted_inside(RuntimeError('a graph failed')) is None
        with pytest.raises(common.Interrupted):
            common.raise_interrupted(signal.SIGINT, None)
        stop = common.interrupted_inside(RuntimeError("Unable to convert call argument '0'"))
        assert stop is not None and stop.exit_code == 128 + signal.SIGINT
        own = common.Interrupted(signal.SIGTERM)
        assert common.interrupted_inside(own) is own
    finally:
        common._signals_seen[:] = seen
