"""Hostile and damaged logs (issue 10): bounded memory whatever the input, every problem one line
naming where it is in the file, and everything readable still read.

The logs are real MCAP files written with the mcap writer, then damaged (bytes flipped, a CRC
rewritten, cut short) or written with hostile content (decompression bombs as chunk data, wrong
schemas, protobuf garbage, results without their keys, a path in an image format).
"""
from __future__ import annotations

import json
import random
import re
import sys
import textwrap

import numpy as np
import pytest
from mcap.reader import make_reader

from daemon.cli import main
from daemon.export import export_run
from daemon.mcap_log import (IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, ProblemKind, read_messages)
from daemon.recover import recover
from daemon.log_images import ImageSchema
from hostile_files import (GIB, chunk_offsets, image_message, lz4_zeros, measure, png_zeros,
                           raw_image_message, result_payload, small_png, write_bomb_log, write_log,
                           write_run_log, zstd_zeros)
from rundata import csv_rows

STEPS = 12  # write_bomb_log: each step one frame, five loads, one result
TOTAL = STEPS * 7


def _cli(capsys, *args: str) -> tuple[int, str, str]:
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def _lost(text: str) -> int:
    return sum(int(n) for n in re.findall(r"(\d+) messages lost", text))


_CHILD = textwrap.dedent("""
    import json, sys
    from daemon.cli import main
    codes = [main(argv) for argv in json.loads(sys.argv[1])]
    print(json.dumps(codes))
""")


def test_bombs_and_a_huge_frame_are_read_in_bounded_memory(tmp_path):
    """A 98 KB zstd bomb (3 GiB decoded, declared as such), a 4 MB lz4 bomb (1 GiB decoded,
    declared as the real chunk's 4 KB) and a 60000 x 60000 PNG frame: recover, replay and export
    in a child process peak under 1 GiB (before: 3.2 GiB and 2.2 GiB after 60 s, still running)."""
    zstd, lz4, huge = tmp_path / "zstd.mcap", tmp_path / "lz4.mcap", tmp_path / "huge.mcap"
    write_bomb_log(zstd, zstd_zeros(3 * GIB), declared_size=3 * GIB)
    write_bomb_log(lz4, lz4_zeros(GIB), codec="lz4")
    write_run_log(huge, frames=2, image=png_zeros(60000, 60000), chunk_size=1 << 20)
    assert zstd.stat().st_size < 110_000 and lz4.stat().st_size < 4_400_000
    runs = [["recover", str(zstd), "-o", str(tmp_path / "z.fixed.mcap")],
            ["replay", str(zstd), "--save", str(tmp_path / "z.rrd")],
            ["export", str(lz4), "--csv", str(tmp_path / "l.csv"), "--frames", str(tmp_path / "l")],
            ["recover", str(lz4), "-o", str(tmp_path / "l.fixed.mcap")],
            ["replay", str(huge), "--save", str(tmp_path / "h.rrd")]]
    m = measure(sys.executable, "-c", _CHILD, json.dumps(runs), timeout=240)
    assert "Traceback" not in m.stderr, m.stderr
    assert json.loads(m.stdout.splitlines()[-1]) == [0, 1, 1, 0, 1], m.stderr  # problems: 1
    assert m.max_rss_bytes <= GIB, f"peak RSS {m.max_rss_bytes / 2**20:.0f} MiB"
    # what was lost is said, and nothing else is: one chunk of 23 messages, out of 84
    assert f"{zstd} byte {chunk_offsets(zstd)[1]}: a chunk (zstd, 98310 bytes)" in m.stdout
    assert "declares 3221225472 bytes uncompressed" in m.stdout
    assert "decompresses past its declared" in m.stderr
    with open(tmp_path / "z.fixed.mcap", "rb") as f:
        kept = sum(make_reader(f).get_summary().statistics.channel_message_counts.values())
    first_report = m.stdout.split("recovered ")[1]  # of the zstd bomb
    assert kept + _lost(first_report) == TOTAL and 0 < _lost(first_report) < TOTAL
    rows = csv_rows(tmp_path / "l.csv")
    lost = re.search(rf"{lz4} byte \d+: a chunk \(lz4, \d+ bytes\).*\(/camera/image (\d+), /load \d+, "
                     r"/results (\d+)\)", m.stderr)
    assert lost, m.stderr
    assert len(rows) + int(lost.group(2)) == STEPS and 0 < len(rows) < STEPS
    assert len(list((tmp_path / "l").iterdir())) + int(lost.group(1)) == STEPS
    assert "60000 x 60000 px (3600 Mpx) is larger than strainwatch decodes" in m.stderr


def test_a_chunk_with_a_bad_crc_is_reported_and_skipped(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run_log(path, frames=STEPS, chunk_size=4096)
    offsets = chunk_offsets(path)
    data = bytearray(path.read_bytes())
    data[offsets[2] + 1 + 8 + 24] ^= 0x5A  # the uncompressed CRC of the third chunk
    path.write_bytes(bytes(data))
    problems = []
    loads = [m["load_n"] for t, _, m in read_messages(path, [LOAD_TOPIC], on_problem=problems.append)]
    assert [p.kind for p in problems] == [ProblemKind.BAD_CRC]
    assert problems[0].offset == offsets[2] and "does not match its CRC" in problems[0].detail
    lost = _lost(problems[0].lost)
    assert lost > 0 and "/load" in problems[0].lost
    everything = sorted(10.0 * k + j for k in range(STEPS) for j in range(5))
    assert set(loads) < set(everything) and loads == sorted(loads)  # a subset, in log-time order
    rc, out, err = _cli(capsys, "recover", path, "-o", tmp_path / "fixed.mcap")
    assert rc == 0 and f"byte {offsets[2]}" in out and "CRC" in out
    got = [m["load_n"] for t, _, m in read_messages(tmp_path / "fixed.mcap", [LOAD_TOPIC])]
    assert got == loads


def test_flipped_bytes_never_crash_export_and_invent_nothing(tmp_path):
    path = tmp_path / "run.mcap"
    write_run_log(path, frames=8, chunk_size=2048)
    original = path.read_bytes()
    good_rows = {json.dumps(r, sort_keys=True) for r in _rows(path, tmp_path / "all.csv")}
    assert len(good_rows) == 8
    rng = random.Random(10)
    damaged_runs = 0
    for trial in range(120):
        data = bytearray(original)
        for _ in range(rng.choice((1, 1, 3))):
            data[rng.randrange(8, len(data))] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(data))
        problems = []
        rows = _rows(path, tmp_path / "out.csv", on_problem=problems.append,
                     frames=tmp_path / f"f{trial}")
        assert {json.dumps(r, sort_keys=True) for r in rows} <= good_rows, trial
        assert all(str(p).startswith(str(path)) for p in problems)
        damaged_runs += bool(problems)
    assert damaged_runs > 40  # most flips land in chunk data, and are found


def _rows(path, out, *, on_problem=None, frames=None) -> list[dict]:
    export_run(path, csv_path=out, frames_dir=frames, on_problem=on_problem or (lambda p: None))
    return csv_rows(out)


def test_wrong_schema_garbage_and_missing_keys_each_one_line(tmp_path, capsys):
    good = image_message(small_png())
    deep = ("[" * 5000 + "]" * 5000).encode()
    msgs = [(IMAGE_TOPIC, good), (RESULTS_TOPIC, json.dumps(result_payload(0, 100.0)).encode()),
            (IMAGE_TOPIC, b"\xff" * 40),                         # protobuf garbage
            (RESULTS_TOPIC, b"{not json"),                          # JSON garbage
            (RESULTS_TOPIC, deep),                                  # 5000-deep JSON
            (RESULTS_TOPIC, json.dumps({"frame": 2}).encode()),   # keys missing
            (RESULTS_TOPIC, json.dumps({"points": {}}).encode()),  # no frame at all
            (RESULTS_TOPIC, json.dumps(result_payload(3, 100.3)).encode()),
            ("/status", b"[1, 2]"), (LOAD_TOPIC, b"{}")]
    path = tmp_path / "garbage.mcap"
    write_log(path, msgs, channels={LOAD_TOPIC: ("protobuf", "foxglove.CompressedImage", "protobuf")})
    rc, out, err = _cli(capsys, "export", path, "--csv", tmp_path / "g.csv",
                        "--frames", tmp_path / "frames")
    assert rc == 1
    lines = [ln for ln in err.splitlines() if ln.startswith("strainwatch: ")]
    assert any("not a valid CompressedImage" in ln for ln in lines)
    assert any("is not valid JSON (JSONDecodeError)" in ln for ln in lines)
    assert any("is not valid JSON (RecursionError)" in ln for ln in lines)
    assert any("lacks or garbles test_time, host_time, points.status" in ln
               and "cells are left empty" in ln for ln in lines)
    assert any("lacks or garbles frame" in ln and "row is skipped" in ln for ln in lines)
    rows = csv_rows(tmp_path / "g.csv")
    assert [r["frame"] for r in rows] == ["0", "2", "3"]
    assert rows[2]["extensometer_strain_pct"] == "0.3" and rows[1]["points_total"] == ""
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["frame_000000.png"]
    # a wrong schema on a strainwatch topic: one line for the channel, other topics still read
    problems = []
    got = list(read_messages(path, on_problem=problems.append))
    wrong = [p for p in problems if p.kind is ProblemKind.WRONG_SCHEMA]
    assert len(wrong) == 1 and "channel /load has schema 'foxglove.CompressedImage'" in str(wrong[0])
    assert [t for t, _, _ in got].count(RESULTS_TOPIC) == 4
    assert any("/status message" in str(p) and "holds a JSON list, not an object" in str(p)
               for p in problems)


_GOOD_RAW = bytes(range(12))  # a 4 x 3 mono8 frame


@pytest.mark.parametrize("message, said", [
    (raw_image_message(4, 3, _GOOD_RAW[:10]), "10 bytes of data, not 3 rows of 4 bytes (12)"),
    (raw_image_message(60000, 60000, _GOOD_RAW),
     "3600 Mpx is larger than strainwatch decodes (67 Mpx)"),
    (raw_image_message(4, 3, _GOOD_RAW, encoding="rgb8"),
     "encoding 'rgb8' is not one of mono8, 8UC1, mono16, 16UC1"),
    (raw_image_message(4, 3, _GOOD_RAW, step=3),
     "a row step of 3 bytes, not a whole number of samples of at least 4 bytes"),
    (raw_image_message(2, 3, _GOOD_RAW, encoding="mono16", step=3),
     "a row step of 3 bytes, not a whole number of samples of at least 4 bytes"),
    (raw_image_message(0, 3, b""), "an empty image"),
    (b"\xff" * 40, "is not a valid RawImage (DecodeError)"),
])
def test_a_raw_frame_that_lies_is_one_line_and_the_good_one_is_read(tmp_path, message, said):
    """A RawImage whose size, step or encoding do not fit its data, or that declares 3600 Mpx,
    is an undecodable message (one line, skipped): nothing is allocated from what it declares."""
    path = tmp_path / "lies.mcap"
    write_log(path, [(IMAGE_TOPIC, raw_image_message(4, 3, _GOOD_RAW)), (IMAGE_TOPIC, message)],
              image_schema=ImageSchema.RAW)
    problems = []
    images = [m for t, _, m in read_messages(path, [IMAGE_TOPIC], on_problem=problems.append)]
    assert [p.kind for p in problems] == [ProblemKind.BAD_MESSAGE]
    assert said in problems[0].detail and problems[0].detail.startswith("a /camera/image message")
    assert len(images) == 1
    assert images[0].pixels().tolist() == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9, 10, 11]]


def test_raw_frames_that_lie_are_skipped_by_export_and_replay_without_a_traceback(tmp_path, capsys):
    msgs = [(IMAGE_TOPIC, raw_image_message(4, 3, _GOOD_RAW)),
            (RESULTS_TOPIC, json.dumps(result_payload(0, 100.0)).encode()),
            (IMAGE_TOPIC, raw_image_message(60000, 60000, _GOOD_RAW)),
            (RESULTS_TOPIC, json.dumps(result_payload(1, 100.2)).encode()),
            (IMAGE_TOPIC, raw_image_message(4, 3, _GOOD_RAW[:10]))]
    path = tmp_path / "lies.mcap"
    write_log(path, msgs, image_schema=ImageSchema.RAW)
    rc, out, err = _cli(capsys, "export", path, "--frames", tmp_path / "frames")
    assert rc == 1 and "Traceback" not in err
    assert "3600 Mpx" in err and "10 bytes of data" in err
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["frame_000000.png"]
    rc, out, err = _cli(capsys, "replay", path, "--save", tmp_path / "lies.rrd")
    assert rc == 1 and "Traceback" not in err and "3600 Mpx" in err


def test_an_image_format_cannot_write_outside_the_frames_folder(tmp_path, capsys):
    png = small_png()
    msgs = [(IMAGE_TOPIC, image_message(png, fmt)) for fmt in
            ("png", "../../escaped", "png/../../../escaped2", "/tmp/abs", "jpeg", "PNG")]
    path = tmp_path / "traversal.mcap"
    write_log(path, msgs)
    frames = tmp_path / "a" / "frames"
    rc, out, err = _cli(capsys, "export", path, "--frames", frames)
    assert rc == 1
    # named by their frame's number: the first and the sixth image of the log
    assert sorted(p.name for p in frames.iterdir()) == ["frame_000000.png", "frame_000005.png"]
    assert sorted(p.name for p in tmp_path.rglob("*") if p.is_file()) == [
        "frame_000000.png", "frame_000005.png", "traversal.mcap"]
    assert err.count("has image format") == 3 and "'../../escaped'" in err
    assert "says jpeg but its bytes are not a jpeg image" in err


def test_a_cut_file_is_exported_without_its_index(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run_log(path, frames=STEPS, chunk_size=4096)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:chunk_offsets(path)[3] + 100])  # inside the fourth chunk
    rc, out, err = _cli(capsys, "export", cut, "--csv", tmp_path / "c.csv")
    assert rc == 1 and "Traceback" not in err
    assert re.search(rf"{cut} byte {chunk_offsets(path)[3]}: a record \(type 0x06\) of \d+ bytes "
                     r"runs past the end of the file", err), err
    rows = csv_rows(tmp_path / "c.csv")
    assert 0 < len(rows) < STEPS and [int(r["frame"]) for r in rows] == list(range(len(rows)))


def test_recover_that_recovers_nothing_fails_with_the_reason(tmp_path, capsys):
    path = tmp_path / "run.mcap"
    write_run_log(path, frames=3)
    head = tmp_path / "head.mcap"
    head.write_bytes(path.read_bytes()[:chunk_offsets(path)[0] + 30])
    rc, out, err = _cli(capsys, "recover", head, "-o", tmp_path / "fixed.mcap")
    assert rc == 1 and not (tmp_path / "fixed.mcap").exists()
    assert "nothing recovered" in err and "runs past the end of the file" in err
    text = tmp_path / "notes.mcap"
    text.write_text("just some notes\n")
    for command in (["recover", text], ["export", text, "--csv", tmp_path / "x.csv"],
                    ["replay", text, "--save", tmp_path / "x.rrd"]):
        rc, out, err = _cli(capsys, *command)
        assert rc == 2 and "is not an MCAP file" in err, command
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.rrd").exists()
    rc, out, err = _cli(capsys, "export", path, "--csv", tmp_path / "missing" / "x.csv")
    assert rc == 2 and "the folder" in err and "does not exist" in err


def test_recovered_bomb_log_reads_back_whole_in_order(tmp_path):
    path = tmp_path / "bomb.mcap"
    write_bomb_log(path, zstd_zeros(64 << 20))  # past the declared 4 KB: refused
    report = recover(path, tmp_path / "fixed.mcap")
    assert len(report.problems) == 1 and "decompresses past its declared" in str(report.problems[0])
    assert report.stopped_at.startswith("complete file, 1 damaged part")
    times = [t for _, t, _ in read_messages(tmp_path / "fixed.mcap")]
    assert times == sorted(times) and len(times) == report.total_messages
    assert report.total_messages + _lost(str(report.problems[0])) == TOTAL


@pytest.mark.parametrize("declared", [1 << 40, (1 << 64) - 1])
def test_absurd_declared_sizes_are_refused_unread(tmp_path, declared):
    path = tmp_path / "absurd.mcap"
    write_bomb_log(path, zstd_zeros(1000), declared_size=declared)
    problems = []
    n = sum(1 for _ in read_messages(path, on_problem=problems.append))
    assert [p.kind for p in problems] == [ProblemKind.TOO_LARGE]
    assert n + _lost(problems[0].lost) == TOTAL


def test_lagging_results_are_merged_in_log_time_each_topic_as_recorded(tmp_path):
    """Results written 2 s after their frames (ten chunks later) come back in log-time order;
    a topic whose own stamps go back (a load sample stamped before the one before it) keeps the
    order it was recorded in."""
    from daemon.log_images import LoggedImage
    from daemon.mcap_log import McapRecorder

    path = tmp_path / "lag.mcap"
    rec = McapRecorder(path, chunk_size=64 * 1024)
    frame = LoggedImage.from_pixels(np.tile(np.arange(256, dtype=np.uint8), (120, 1)))  # 30 KB
    for k in range(200):
        t = 100 + k * 0.1
        rec.write_image(t, frame)
        for j in range(5):
            back = -0.03 if (k, j) == (50, 3) else 0.0  # one sample stamped out of order
            rec.write_json(LOAD_TOPIC, t + j * 0.02 + back, {"host_time": t, "load_n": 5 * k + j})
        if k >= 20:
            rec.write_json(RESULTS_TOPIC, t - 2.0, {"frame": k - 20, "host_time": t - 2.0})
    rec.close()
    assert len(chunk_offsets(path)) > 50
    # the JSON channels and the images (the viewers' channels made from them are left out)
    msgs = [m for m in read_messages(path) if m[0] in (IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC)]
    assert len(msgs) == 200 + 1000 + 180
    for topic in (IMAGE_TOPIC, RESULTS_TOPIC):
        times = [t for tp, t, _ in msgs if tp == topic]
        assert times == sorted(times)
    assert [m["load_n"] for tp, _, m in msgs if tp == LOAD_TOPIC] == list(range(1000))
    results = [i for i, (tp, _, _) in enumerate(msgs) if tp == RESULTS_TOPIC]
    images = [i for i, (tp, _, _) in enumerate(msgs) if tp == IMAGE_TOPIC]
    assert all(images[k] < results[k] < images[k + 1] for k in range(len(results)))  # right after it
