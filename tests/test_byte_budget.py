"""The recorder's frame budget (recording.queue_mb): bounded memory, and waits rather than drops
while the recorder is only briefly behind."""
from __future__ import annotations

import threading
import time

import numpy as np

from daemon.queue_items import RecordFrame
from daemon.workers import ByteBudget
from drivers.base import Frame


def test_takes_until_the_limit_then_refuses_after_the_timeout():
    b = ByteBudget(100)
    assert b.take(60, timeout=0) and b.take(40, timeout=0)
    t = time.monotonic()
    assert not b.take(1, timeout=0.05)
    assert time.monotonic() - t >= 0.05
    assert b.held == 100


def test_a_take_waits_for_what_is_given_back():
    b = ByteBudget(100)
    assert b.take(100, timeout=0)
    threading.Timer(0.05, b.give_back, args=(50,)).start()
    assert b.take(50, timeout=5.0)  # the recorder wrote one: room again
    assert b.held == 100


def test_an_item_larger_than_the_budget_goes_through_alone():
    b = ByteBudget(100)
    assert b.take(500, timeout=0)  # a frame larger than queue_mb is still recorded
    assert not b.take(1, timeout=0)
    b.give_back(500)
    assert b.held == 0 and b.take(1, timeout=0)


def test_a_queued_frame_counts_its_pixels_and_the_bytes_it_arrived_in():
    image = np.zeros((2048, 2448), np.uint8)
    assert RecordFrame(Frame(0, 0.0, image)).nbytes == 2048 * 2448
    assert RecordFrame(Frame(0, 0.0, image, encoded=b"x" * 1000,
                             encoded_format="jpeg")).nbytes == 2048 * 2448 + 1000
