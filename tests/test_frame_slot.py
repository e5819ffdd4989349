"""The tracker's one-frame mailbox: a live camera's newest frame replaces one not yet taken
(counted); a recording's frames wait their turn, none skipped, and a stop ends the wait."""
from __future__ import annotations

import threading

from daemon.workers import END, LatestSlot


def test_a_live_frame_replaces_one_not_taken_and_is_counted():
    slot = LatestSlot()
    for i in range(5):
        slot.put(i)
    assert slot.get(timeout=1) == 4 and slot.skipped == 4
    assert slot.get(timeout=0.01) is None


def test_a_recording_s_frames_all_arrive_in_order_behind_a_slow_reader():
    slot, stop = LatestSlot(), threading.Event()
    got: list[int] = []

    def reader() -> None:
        while (item := slot.get(timeout=5)) is not END:
            if item is not None:
                got.append(item)
                threading.Event().wait(0.002)  # slower than the writer

    t = threading.Thread(target=reader)
    t.start()
    assert all(slot.put_when_taken(i, stop=stop) for i in range(200))
    slot.close()
    t.join(timeout=30)
    assert got == list(range(200)) and slot.skipped == 0


def test_a_stop_ends_the_wait_for_a_reader_that_never_comes():
    slot, stop = LatestSlot(), threading.Event()
    assert slot.put_when_taken("first", stop=stop)
    threading.Timer(0.2, stop.set).start()
    assert slot.put_when_taken("second", stop=stop, poll_s=0.05) is False
    assert slot.get(timeout=1) == "first"  # the one put is kept; the refused one was never put
    assert slot.get(timeout=0.01) is None
