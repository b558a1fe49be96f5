"""The recorder's chunk writer: chunks sealed on worker threads are written in order, whole and indexed."""

from __future__ import annotations

import io
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from mcap.reader import make_reader

from device.acquisition.mcap_chunks import ChunkWriter


class SlowFirstSeal(ThreadPoolExecutor):
    """Seals the first chunk last: a later chunk's seal finishes before an earlier one's."""

    def __init__(self):
        super().__init__(2)
        self.first = threading.Event()

    def submit(self, fn, *args):
        if not self.first.is_set():
            self.first.set()
            return super().submit(lambda *a: (time.sleep(0.2), fn(*a))[1], *args)
        return super().submit(fn, *args)


def write(compression: str, pool, n: int = 40) -> tuple[bytes, list[bytes]]:
    rng = np.random.default_rng(1)
    out, sent = io.BytesIO(), []
    w = ChunkWriter(out, pool, chunk_size=20_000, compression=compression, max_pending=8)
    w.start()
    schema = w.register_schema("img", "", b"")
    channels = [w.register_channel(t, "raw", schema) for t in ("/a", "/b")]
    for i in range(n):
        if i == n // 2:
            w.add_metadata("mid", {"i": str(i)})  # a top-level record amid pending chunks
            w.add_attachment(create_time=1, log_time=i, name="note.txt", media_type="text/plain", data=b"x" * 10)
        pixels = rng.integers(0, 256, 3000 + 97 * i, dtype=np.uint8)
        data = [bytes([i % 256]) * 5, memoryview(pixels)] if i % 2 else pixels.tobytes()  # buffers or bytes
        w.add_message(channels[i % 2], log_time=1000 + i, data=data, publish_time=1000 + i, sequence=i)
        sent.append(bytes([i % 256]) * 5 + pixels.tobytes() if i % 2 else pixels.tobytes())
    w.finish()
    return out.getvalue(), sent


@pytest.mark.parametrize("compression", ["zstd", "lz4", ""])
def test_chunks_sealed_out_of_order_are_written_in_order_whole_and_indexed(compression):
    pool = SlowFirstSeal()
    try:
        data, sent = write(compression, pool)
    finally:
        pool.shutdown()
    reader = make_reader(io.BytesIO(data), validate_crcs=True)  # every chunk's CRC checked
    got = [(c.topic, m.sequence, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    assert [g[1] for g in got] == list(range(40)) and [g[3] for g in got] == sent
    assert [g[0] for g in got] == ["/a", "/b"] * 20
    summary = reader.get_summary()
    assert summary.statistics.message_count == 40 and summary.statistics.chunk_count == len(summary.chunk_indexes) > 4
    assert {ci.compression for ci in summary.chunk_indexes} == {compression}
    assert [m.name for m in reader.iter_metadata()] == ["mid"]
    assert [a.data for a in reader.iter_attachments()] == [b"x" * 10]
    # the index finds messages by time, chunk by chunk
    assert [m.sequence for _, _, m in reader.iter_messages(starting_at=1010, ending_before=1013)] == [10, 11, 12]


def test_an_unknown_codec_is_refused():
    with pytest.raises(ValueError, match="chunk compression 'gzip'"):
        ChunkWriter(io.BytesIO(), None, compression="gzip")


def test_auto_compresses_while_the_disk_is_behind_and_stores_once_it_has_caught_up(tmp_path):
    """The recorder's "auto" codec: zstd while its queue is over a quarter full, none once it is not;
    every image reads back whole either way."""
    from device.acquisition.recorder import McapRecorder
    from protocol import topics

    disk_free = threading.Event()
    calls = []

    def free_space(_):  # the writer's first disk check waits until every image is queued: a slow disk
        calls.append(1)
        if len(calls) == 2:
            disk_free.wait(10)
        return 1 << 40

    rng = np.random.default_rng(0)
    frames = [np.clip(30 + rng.normal(0, 3, (64, 1024)), 0, 255).astype(np.uint8) for _ in range(60)]
    rec = McapRecorder(tmp_path / "a.mcap", chunk_size=64 * 1024, compression="auto", queue_bytes=8 << 20,
                       disk_reserve_bytes=0, disk_check_interval_s=0.0, free_space=free_space)
    try:
        for i, f in enumerate(frames):
            rec.write_image("left", f, i, log_time_ns=i + 1, sequence=i + 1)
        disk_free.set()
    finally:
        rec.close()
    with open(tmp_path / "a.mcap", "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        codecs = [ci.compression for ci in reader.get_summary().chunk_indexes]
        from foxglove_schemas_protobuf.RawImage_pb2 import RawImage

        got = []
        for _, channel, m in reader.iter_messages(topics=[topics.image_topic("left")]):
            img = RawImage()
            img.ParseFromString(m.data)
            got.append(np.frombuffer(img.data, np.uint8).reshape(64, 1024))
    assert codecs[0] == "zstd" and codecs[-1] == "", codecs  # behind at first, caught up at the end
    assert len(got) == 60 and all((a == b).all() for a, b in zip(got, frames))
