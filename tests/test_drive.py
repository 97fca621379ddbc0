"""The one tick loop: it stops for the step's reason, its budget or a signal, and paces real time."""

from __future__ import annotations

import os
import signal
import time

import pytest

from qpctrl.teleop.drive import StopFlag, drive


def test_the_loop_runs_until_the_step_says_why():
    seen = []

    def step(k):
        seen.append(k)
        return "script finished" if k == 4 else None

    r = drive(step, 0.01, max_ticks=100)
    assert (r.ticks, r.reason, seen) == (5, "script finished", [0, 1, 2, 3, 4])


def test_the_budget_ends_the_loop_with_its_reason():
    r = drive(lambda k: None, 0.01, max_ticks=7, limit_reason="task duration")
    assert (r.ticks, r.reason, r.signal) == (7, "task duration", None)


def test_progress_gets_each_tick():
    steps = []
    drive(lambda k: None, 0.02, max_ticks=3, progress=steps.append)
    assert steps == [0.02] * 3


def test_a_signal_ends_the_loop_after_its_tick():
    def step(k):
        if k == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return None

    before = signal.getsignal(signal.SIGTERM)
    with StopFlag() as flag:
        r = drive(step, 0.01, max_ticks=50, stop=flag)
    assert (r.ticks, r.reason, r.signal) == (3, "signal SIGTERM", signal.SIGTERM)
    # the handler is restored: the one before the flag is back
    assert signal.getsignal(signal.SIGTERM) is before


def test_without_a_flag_ctrl_c_raises_out_of_the_loop():
    def step(k):
        if k == 1:
            os.kill(os.getpid(), signal.SIGINT)
        return None

    # Python's own handler, as in a plain process (a pytest-xdist worker ignores SIGINT)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            drive(step, 0.01, max_ticks=50)
    finally:
        signal.signal(signal.SIGINT, before)


def test_a_flag_of_the_caller_is_used_and_left_installed():
    with StopFlag() as flag:
        r = drive(lambda k: os.kill(os.getpid(), signal.SIGINT) if k == 0 else None, 0.01,
                  max_ticks=10, stop=flag)
        assert r.reason == "signal SIGINT" and r.ticks == 1
        assert signal.getsignal(signal.SIGINT) == flag._set


def test_real_time_paces_the_ticks_on_the_wall_clock():
    t0 = time.monotonic()
    r = drive(lambda k: None, 0.02, max_ticks=10, realtime=True)
    elapsed = time.monotonic() - t0
    assert elapsed >= 9 * 0.02 - 1e-3  # ten ticks start 0.02 s apart
    assert r.wall[-1] >= 9 * 0.02 - 5e-3


def test_as_fast_as_possible_does_not_wait():
    r = drive(lambda k: None, 1.0, max_ticks=5)
    assert r.wall[-1] < 0.5


def test_a_bad_tick_is_refused():
    with pytest.raises(ValueError, match="dt must be positive"):
        drive(lambda k: None, 0.0, max_ticks=1)
