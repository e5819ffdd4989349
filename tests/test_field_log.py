"""The /field channel of a real demo run, read back with the mcap reader and its own schema."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
from rundata import RunLog, demo_config, rrd_columns, strainwatch

from daemon.field_messages import read_field_message
from daemon.mcap_log import FIELD_TOPIC, read_messages

FRAMES = 40


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """The demo in lock-step (2 s of test between frames): the field starts once the
    extensometer's reference is settled and updates whenever it is free."""
    out = tmp_path_factory.mktemp("field")
    # the grid's roi, subset 21, step 8 (~1,200 points): this test is of the log, and a field
    # over the whole specimen at nice +10 gave no update in the run beside 6 CPU hogs (the
    # whole-specimen default is tests/test_field_grid.py's)
    cfg = demo_config(out, speed=20.0, field={"enabled": True, "roi": [270, 340, 930, 460],
                                              "subset_size": 21, "step": 8})
    r = strainwatch("run", "-c", str(cfg), "--headless", "--frames", str(FRAMES),
                    "--out", str(out / "run"))
    assert r.returncode == 0, r.stdout + r.stderr
    return out / "run" / "run.mcap"


def test_field_messages_decode_with_the_schema_in_the_file(field_run):
    with open(field_run, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        decoded = [msg for _, _, _, msg in reader.iter_decoded_messages(topics=[FIELD_TOPIC])]
    schema = next(s for s in summary.schemas.values() if s.name == "strainwatch.field.FieldUpdate")
    assert schema.encoding == "protobuf" and schema.data  # the descriptor travels with the file
    assert decoded, "no /field message in the demo run"
    assert counts[FIELD_TOPIC] == len(decoded)
    events = [m for t, _, m in read_messages(field_run, [ "/events"]) if m["source"] == "field"]
    said = [int(re.match(r"full field: (\d+) updates", e["text"]).group(1)) for e in events
            if e["kind"] == "field"]
    assert said == [len(decoded)], events  # the run's own count agrees with the log
    frames = [m.frame for m in decoded]
    assert frames == sorted(set(frames))
    # the grid as the reference event says
    chosen = next(re.match(r"full field: (\d+) points, subset (\d+) px, step (\d+) px", e["text"])
                  for e in events if e["kind"] == "reference")
    n_points, subset, step = (int(g) for g in chosen.groups())
    model = RunLog(field_run).model
    for msg in decoded:
        n = len(msg.x)
        assert n == n_points > 500  # a dense grid over the gauge section, not the coarse one
        assert msg.subset_size_px == subset and msg.step_px == step
        # on the specimen: every subset reaches it
        x, y, h = np.asarray(msg.x), np.asarray(msg.y), subset // 2
        touches = np.zeros(n, dtype=bool)
        for dx in (-h, 0, h):
            for dy in (-h, 0, h):
                touches |= model.specimen_mask(x + dx, y + dy)
        assert touches.all() and model.specimen_mask(x, y).mean() > 0.85
        arrays = {k: np.asarray(getattr(msg, k)) for k in
                  ("x", "y", "u", "v", "exx", "eyy", "exy", "zncc", "status")}
        assert {len(a) for a in arrays.values()} == {n}
        ok = arrays["status"] == 0
        assert ok.mean() > 0.8
        for k in ("x", "y", "u", "v", "zncc"):
            assert np.isfinite(arrays[k][ok]).all(), k
        # strain is finite wherever the strain window held enough converged points
        assert np.isfinite(arrays["exx"][ok]).mean() > 0.95
    # our own reader gives the same numbers as the schema's decoder
    last = read_field_message(decoded[-1].SerializeToString())
    np.testing.assert_allclose(last.exx, np.asarray(decoded[-1].exx), equal_nan=True)


def _field_maps(rrd: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The strain map of every field update in a .rrd: (positions, RGBA colours)."""
    cols = rrd_columns(rrd)["/camera/field/strain"]
    colours = [np.asarray(c, dtype=np.uint32) for c in cols["Points2D:colors"]]
    return [(np.asarray(p, dtype=np.float64), c)
            for p, c in zip(cols["Points2D:positions"], colours)]


def test_replay_draws_the_same_map_from_the_log(field_run, tmp_path):
    """``strainwatch replay`` draws each /field message, not a re-analysis: the same points in
    the same colours as the live view drew them."""
    r = strainwatch("replay", str(field_run), "--save", str(tmp_path / "replay.rrd"))
    assert r.returncode == 0, r.stdout + r.stderr
    live = _field_maps(field_run.with_suffix(".rrd"))
    again = _field_maps(tmp_path / "replay.rrd")
    assert len(again) == len(live) > 0
    for (p_live, c_live), (p_again, c_again) in zip(live, again):
        assert p_live.shape == p_again.shape and len(p_live) > 500
        np.testing.assert_allclose(p_again, p_live, atol=1e-3)  # the log keeps float32
        same = np.mean(c_live == c_again)
        assert same > 0.98, f"{1 - same:.1%} of the points changed colour on replay"
