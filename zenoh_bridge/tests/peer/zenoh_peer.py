"""An independent Zenoh peer (eclipse-zenoh, the Python binding of Zenoh's
C/Rust core) that speaks deeptrack's bridge wire format from its
documentation alone (docs/BRIDGE.md, common/src/msg.rs): it builds
ScanMsg samples byte by byte, publishes them on deeptrack/<robot>/scan,
and decodes every OccupancyMsg that comes back on
deeptrack/<robot>/occupancy. Prints one JSON report on stdout.

Usage: zenoh_peer.py ENDPOINT ROBOT SCANS
"""

import json
import math
import queue
import struct
import sys
import time

import zenoh

MAGIC = b"DTZB"
WIRE_VERSION = 1
HEADER = struct.Struct("<4sHBBQIIQQ")  # 40 bytes
TOPIC_SCAN, TOPIC_OCCUPANCY = 0, 2
MAX_BEAMS, MAX_CELLS = 2048, 16384
# ScanMsg: seq, stamp_ns, episode, flags, beam_count, angle_min,
# angle_increment, range_min, range_max, scan_time, time_increment, then
# the pose (x, y, yaw, valid, pad) and the ranges.
SCAN_HEAD = struct.Struct("<QQQIIffffffdddII")
SCAN_SIZE = SCAN_HEAD.size + 4 * MAX_BEAMS
# OccupancyMsg: run_id, seq, scan_stamp_ns, publish_stamp_ns, episode,
# weights_version, weights_run_id, compute_ns, geometry (width, height,
# resolution, robot_row, robot_col), predict_ahead, then two grids.
OCC_HEAD = struct.Struct("<QQQQQQQQIIfIII")
OCC_SIZE = OCC_HEAD.size + 2 * 4 * MAX_CELLS


def fingerprint(type_path, size):
    h = 0xCBF29CE484222325
    for b in type_path.encode() + struct.pack("<Q", size):
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def scan_sample(seq, counter, beams=360):
    ranges = [5.0 + 0.5 * math.sin(i * 0.1 + seq * 0.2) for i in range(beams)]
    body = SCAN_HEAD.pack(
        seq, time.monotonic_ns(), 1, 1 if seq == 1 else 0, beams,
        -math.pi, 2 * math.pi / beams, 0.1, 10.0, 0.05, 0.0,
        0.0, 0.0, 0.0, 0, 0,
    ) + struct.pack(f"<{beams}f", *ranges)
    body = body.rstrip(b"\0")  # the wire cuts trailing zeros
    header = HEADER.pack(MAGIC, WIRE_VERSION, TOPIC_SCAN, 0,
                         fingerprint("common::msg::ScanMsg", SCAN_SIZE),
                         len(body), SCAN_SIZE, 0x5059_7065_6572, counter)
    return header + body, SCAN_HEAD.unpack_from(body.ljust(SCAN_HEAD.size, b"\0"))[1]


def decode_occupancy(data):
    magic, version, topic, _, fp, used, size, run_id, counter = HEADER.unpack_from(data)
    errors = []
    if magic != MAGIC or version != WIRE_VERSION or topic != TOPIC_OCCUPANCY:
        errors.append(f"header {magic!r} v{version} topic {topic}")
    if size != OCC_SIZE or fp != fingerprint("common::msg::OccupancyMsg", OCC_SIZE):
        errors.append(f"layout: size {size} (expected {OCC_SIZE}), fingerprint {fp:016x}")
    body = data[HEADER.size:]
    if len(body) != used:
        errors.append(f"payload {len(body)} bytes, header says {used}")
    body = body.ljust(OCC_SIZE, b"\0")
    (run, seq, scan_stamp, _pub, _ep, _wv, _wr, _compute,
     width, height, resolution, _row, _col, _ahead) = OCC_HEAD.unpack_from(body)
    cells = width * height
    probs = struct.unpack_from(f"<{cells}f", body, OCC_HEAD.size) if 0 < cells <= MAX_CELLS else ()
    if not probs or not all(0.0 <= p <= 1.0 for p in probs):
        errors.append("probabilities outside [0, 1]")
    return {
        "seq": seq, "scan_stamp_ns": scan_stamp, "filter_run_id": run,
        "width": width, "height": height, "resolution": resolution,
        "bridge_run_id": run_id, "counter": counter, "errors": errors,
    }


def main():
    endpoint, robot, scans = sys.argv[1], sys.argv[2], int(sys.argv[3])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    answers = queue.Queue()
    with zenoh.open(conf) as session:
        session.declare_subscriber(
            f"deeptrack/{robot}/occupancy",
            lambda sample: answers.put(bytes(sample.payload.to_bytes())),
        )
        publisher = session.declare_publisher(f"deeptrack/{robot}/scan")
        sent, grids = {}, []
        deadline = time.monotonic() + 30
        seq = 0
        # A scanner's pace (20 Hz) until SCANS have been answered.
        while len({g["seq"] for g in grids if g["seq"] in sent}) < scans and time.monotonic() < deadline:
            seq += 1
            sample, stamp = scan_sample(seq, seq)
            sent[seq] = stamp
            publisher.put(sample)
            try:
                while True:
                    grids.append(decode_occupancy(answers.get(timeout=0.05)))
            except queue.Empty:
                pass
    print(json.dumps({"sent": {str(k): v for k, v in sent.items()}, "grids": grids}))


if __name__ == "__main__":
    main()
