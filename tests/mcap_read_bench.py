#!/usr/bin/env python3
"""Read an MCAP bag with the official Python reader, for comparison with
radlab's MCAP ingest: raw messages (decompress + iterate) and ROS 2 CDR
decoding of every message, MB/s of bag and messages/s.

    python3 tests/mcap_read_bench.py BAG.mcap
"""
import os
import sys
import time

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

path = sys.argv[1]
size = os.path.getsize(path)
t = time.perf_counter()
n = 0
with open(path, "rb") as f:
    for _schema, _channel, _message in make_reader(f).iter_messages():
        n += 1
dt = time.perf_counter() - t
radar = 0
t2 = time.perf_counter()
with open(path, "rb") as f:
    reader = make_reader(f, decoder_factories=[DecoderFactory()])
    for _s, channel, _m, _msg in reader.iter_decoded_messages():
        radar += channel.topic == "/radar/b_scan_png"
dt2 = time.perf_counter() - t2
print(
    f"raw iter_messages {n} messages in {dt:.3f} s = {size / 1e6 / dt:.1f} MB/s; "
    f"iter_decoded_messages (CDR) {dt2:.3f} s = {size / 1e6 / dt2:.1f} MB/s, {radar / dt2:.1f} radar scans/s"
)
