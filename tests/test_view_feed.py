"""The live view's feed: pictures at most ``display.picture_rate_hz`` a second, numbers at every
frame, and what it left out counted."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from daemon.config import DisplayConfig
from daemon.queue_items import ViewResult
from daemon.run_summary import RunSummary, summary_text
from daemon.run_view import ViewFeed
from drivers.base import Frame


def _feed(rate: float | None) -> tuple[ViewFeed, RunSummary]:
    summary = RunSummary(mcap_path=Path("run.mcap"))
    feed = ViewFeed(None, summary=summary, display=lambda: DisplayConfig(picture_rate_hz=rate),
                    test_time=lambda t: t, unexpected=lambda err: pytest.fail(str(err)))
    return feed, summary


def _offer(feed: ViewFeed, fps: float, n: int) -> list[ViewResult]:
    image = np.zeros((4, 4), np.uint8)
    items = []
    for k in range(n):
        result = object()  # the feed passes the measurement through untouched
        # frame times as a camera stamps them: the nominal interval, a few ms of jitter
        t = 100.0 + k / fps + 0.004 * np.sin(1.7 * k)
        feed.offer(Frame(index=k, host_time=t, image=image), result)  # type: ignore[arg-type]
        while not feed.queue.empty():  # the view keeps up
            items.append(feed.queue.get_nowait())
            if items[-1].frame is not None:
                feed._pictures.release()  # drawn, as the view thread does
    return items


@pytest.mark.parametrize("fps, rate, pictures", [(30.0, 15.0, 45), (30.0, 10.0, 30),
                                                  (10.0, 15.0, 90), (30.0, None, 90)])
def test_pictures_keep_to_the_rate_and_every_frame_keeps_its_numbers(fps, rate, pictures):
    feed, summary = _feed(rate)
    items = _offer(feed, fps, 90)
    assert len(items) == 90  # every analysed frame reaches the view
    shown = [i.frame.index for i in items if i.frame is not None]
    assert len(shown) == pictures
    assert shown[0] == 0 and np.all(np.diff(shown) == 90 // pictures)  # evenly spread
    assert summary.view_pictures_thinned == 90 - pictures
    assert summary.dropped.snapshot() == {}  # by design, not a loss


def test_the_summary_says_how_many_frames_had_no_picture():
    feed, summary = _feed(15.0)
    _offer(feed, 30.0, 10)
    assert ("live view: 5 frames drawn without their picture (display.picture_rate_hz; every "
            "frame is in the MCAP)") in summary_text(summary)
    assert "DROPPED" not in summary_text(summary)
