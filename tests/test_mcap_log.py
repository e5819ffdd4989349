import time

import cv2
import numpy as np
import pytest
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap.reader import make_reader

from daemon.log_images import ImageSchema, LoggedImage, encode_image
from daemon.mcap_log import EVENTS_TOPIC, IMAGE_TOPIC, LOAD_TOPIC, RESULTS_TOPIC, McapRecorder, read_messages


@pytest.mark.parametrize("schema", list(ImageSchema))
def test_recorder_writes_an_indexed_file_that_reads_back_exactly(tmp_path, schema):
    path = tmp_path / "run.mcap"
    rec = McapRecorder(path, chunk_size=64 * 1024, image_schema=schema)
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (48, 64), dtype=np.uint8) for _ in range(5)]
    images16 = rng.integers(0, 65535, (20, 30), dtype=np.uint16)

    def logged(img):
        return LoggedImage.from_pixels(img) if schema is ImageSchema.RAW else \
            LoggedImage.compressed(encode_image(img, "png"), "png")
    t0 = time.monotonic()
    for i, img in enumerate(images):
        rec.write_image(t0 + i * 0.1, logged(img))
        rec.write_json(RESULTS_TOPIC, t0 + i * 0.1, {"frame": i, "host_time": t0 + i * 0.1})
    rec.write_image(t0 + 0.6, logged(images16))
    for k in range(25):
        rec.write_json(LOAD_TOPIC, t0 + k * 0.02, {"host_time": t0 + k * 0.02, "load_n": k * 1.5,
                                                    "position_mm": None, "device_time": None,
                                                    "raw": f"line {k}"})
    rec.write_json(EVENTS_TOPIC, t0, {"host_time": t0, "kind": "start", "source": "t", "text": "x"})
    rec.add_metadata("strainwatch.run", {"software_version": "test"})
    rec.close()
    rec.close()  # idempotent

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n
                  for c, n in summary.statistics.channel_message_counts.items()}
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    # and the viewers' copies: the event as a foxglove.Log, the loads to plot (these results have
    # neither test time nor anything to draw: no /plot/strain, no annotations)
    assert counts == {IMAGE_TOPIC: 6, RESULTS_TOPIC: 5, LOAD_TOPIC: 25, EVENTS_TOPIC: 1,
                      "/log": 1, "/plot/load": 25}
    assert metadata["strainwatch.run"]["software_version"] == "test"
    offset = float(metadata["strainwatch.clock"]["monotonic_to_unix_offset_s"])

    msgs = list(read_messages(path))
    times = [t for _, t, _ in msgs]
    assert times == sorted(times)
    decoded = [m for topic, _, m in msgs if topic == IMAGE_TOPIC]
    assert len(decoded) == 6
    for img, msg in zip(images + [images16], decoded):
        assert msg.schema is schema and msg.format == ("raw" if schema is ImageSchema.RAW else "png")
        back = msg.pixels()
        assert back.dtype == img.dtype and back.flags.writeable
        np.testing.assert_array_equal(back, img)  # lossless, 8 and 16 bit
        file_bytes, fmt = msg.image_file()  # what the export writes: a PNG either way
        assert fmt == "png"
        np.testing.assert_array_equal(
            cv2.imdecode(np.frombuffer(file_bytes, np.uint8), cv2.IMREAD_UNCHANGED), img)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    names = {summary.channels[c].topic: summary.schemas[summary.channels[c].schema_id].name
             for c in summary.channels}
    assert names[IMAGE_TOPIC] == schema.value and names["/camera/overlay"] == "foxglove.CompressedImage"
    # the RawImage schema is in the file only when its frames are raw
    assert ("foxglove.RawImage" in {s.name for s in summary.schemas.values()}) == (
        schema is ImageSchema.RAW)
    loads = [m for topic, _, m in msgs if topic == LOAD_TOPIC]
    assert [m["load_n"] for m in loads] == [k * 1.5 for k in range(25)]
    first_load_ns = next(t for topic, t, _ in msgs if topic == LOAD_TOPIC)
    assert abs(first_load_ns / 1e9 - offset - t0) < 1e-6  # log time = monotonic + fixed offset


def test_a_raw_frame_is_the_foxglove_rawimage_the_protobuf_library_writes():
    """mono8 / mono16 little-endian, step = width x bytes per sample; encoded byte for byte as
    the protobuf library encodes the same message (the recorder encodes RawImage itself)."""
    rng = np.random.default_rng(1)
    img16 = np.array([[0x0102, 0xA0B0], [7, 65535]], np.uint16)
    raw16 = LoggedImage.from_pixels(img16)
    assert (raw16.encoding, raw16.width, raw16.height, raw16.step) == ("mono16", 2, 2, 4)
    assert raw16.data == bytes([0x02, 0x01, 0xB0, 0xA0, 7, 0, 0xFF, 0xFF])  # little-endian
    big_endian = img16.astype(">u2")  # any byte order in, little-endian out
    assert LoggedImage.from_pixels(big_endian).data == raw16.data
    for img in (rng.integers(0, 256, (3, 5), dtype=np.uint8), img16,
                rng.integers(0, 65536, (480, 640), dtype=np.uint16)):
        raw = LoggedImage.from_pixels(img)
        for log_ns in (0, 1, 10**9, 1_765_432_100_123_456_789):
            for frame_id in ("camera", ""):
                assert raw.serialized(log_ns, frame_id) == \
                    raw.message(log_ns, frame_id).SerializeToString()
        msg = RawImage.FromString(raw.serialized(1_765_432_100_123_456_789))
        assert msg.timestamp.ToNanoseconds() == 1_765_432_100_123_456_789
        back = LoggedImage.from_message(msg).pixels()
        assert back.dtype == img.dtype and np.array_equal(back, img)
    # a padded row (the schema allows step > width x bytes) reads back without its padding
    padded = LoggedImage(ImageSchema.RAW, bytes([1, 2, 3, 99, 4, 5, 6, 99]), "raw", "mono8", 3, 2, 4)
    assert padded.pixels().tolist() == [[1, 2, 3], [4, 5, 6]]
    with pytest.raises(ValueError, match="2-D 8- or 16-bit grey"):
        LoggedImage.from_pixels(np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="2-D 8- or 16-bit grey"):
        LoggedImage.from_pixels(np.zeros((4, 4), np.float32))


def test_a_frame_of_the_other_schema_is_refused_with_the_reason(tmp_path):
    rec = McapRecorder(tmp_path / "run.mcap", viewer_layout=False)  # raw: the default
    with pytest.raises(ValueError, match="cannot be written to .* channel is foxglove.RawImage"):
        rec.write_image(1.0, LoggedImage.compressed(encode_image(np.zeros((4, 4), np.uint8), "png"),
                                                    "png"))
    rec.close()
