"""The writer thread (fte.io.background.BackgroundWriter): calls run in submission order, the
first failure reaches the caller's thread (the same exception), and a cancelled or failed writer
leaves no call running, so the caller's writers can be aborted with nothing published."""

from __future__ import annotations

import threading
import time

import pytest

from fte.io.background import BackgroundWriter


def test_calls_run_in_submission_order_in_one_other_thread():
    seen, threads = [], set()

    def call(i, delay):
        time.sleep(delay)
        seen.append(i)
        threads.add(threading.get_ident())

    with BackgroundWriter(depth=2) as bg:
        for i in range(30):
            bg.submit(call, i, 0.002 * (i % 3))  # uneven durations
    assert seen == list(range(30))
    assert threads and threading.get_ident() not in threads and len(threads) == 1


def test_submit_blocks_while_depth_calls_wait():
    gate = threading.Event()
    bg = BackgroundWriter(depth=2)
    bg.submit(gate.wait)  # running
    bg.submit(lambda: None)
    bg.submit(lambda: None)  # two waiting: the queue is full
    t = threading.Thread(target=bg.submit, args=(lambda: None,))
    t.start()
    t.join(0.3)
    assert t.is_alive()  # the fourth waits for room
    gate.set()
    t.join(5)
    assert not t.is_alive()
    bg.close()


def test_the_first_failure_is_raised_in_the_callers_thread_and_later_calls_are_dropped():
    ran = []
    err = OSError(28, "No space left on device")

    def fail():
        raise err

    bg = BackgroundWriter(depth=1)
    bg.submit(ran.append, 1)
    bg.submit(fail)
    with pytest.raises(OSError) as e:
        for i in range(2, 100):  # raised by a later submit (or by close)
            bg.submit(ran.append, i)
            time.sleep(0.01)
        bg.close()
    assert e.value is err  # the same object: callers can still tell a full disk (errno) from other errors
    with pytest.raises(OSError):
        bg.close()  # and again at close
    assert ran == [1]  # nothing submitted after the failing call ran
    assert not bg._thread.is_alive()


def test_cancel_waits_for_the_running_call_and_drops_the_rest():
    started, finished, ran = threading.Event(), threading.Event(), []

    def slow():
        started.set()
        time.sleep(0.2)
        finished.set()

    bg = BackgroundWriter(depth=5)
    bg.submit(slow)
    for i in range(5):
        bg.submit(ran.append, i)
    started.wait(5)
    bg.cancel()
    assert finished.is_set()  # the call in progress completed before cancel returned
    assert ran == [] and not bg._thread.is_alive()


def test_an_exception_in_the_callers_thread_cancels_and_is_not_masked():
    ran = []

    def fail():
        raise ValueError("writer failed too")

    with pytest.raises(KeyError), BackgroundWriter(depth=1) as bg:
        bg.submit(fail)
        time.sleep(0.05)
        raise KeyError("the caller failed")
    with pytest.raises(RuntimeError, match="after close"):
        bg.submit(ran.append, 1)
