"""Independent oracle for recording/tests/oracle.rs.

  oracle.py decode FILE.mcap   decode every message of an MCAP file with the
                               Python `mcap` + `mcap-ros2-support` packages
                               (from the schemas the file carries) and print
                               JSON: one object per message.
  oracle.py write-bag FILE.bag N BEAMS
                               write a ROS 1 bag with `rosbags` (its rosbag1
                               Writer, messages serialized by its ROS 1
                               serializer) holding N sensor_msgs/LaserScan on
                               /oracle_scan, and print JSON of what it wrote.

Floats are printed as the bits of their float32 (NaN as "nan"), so the
comparison is exact.
"""

import json
import math
import struct
import sys


def f32_bits(value):
    if math.isnan(value):
        return "nan"
    return struct.unpack("<I", struct.pack("<f", value))[0]


def decode(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            item = {
                "topic": channel.topic,
                "schema": schema.name,
                "encoding": channel.message_encoding,
                "log_time": message.log_time,
            }
            if schema.name == "sensor_msgs/msg/LaserScan":
                item.update(
                    sec=msg.header.stamp.sec,
                    nanosec=msg.header.stamp.nanosec,
                    frame_id=msg.header.frame_id,
                    angle_min=f32_bits(msg.angle_min),
                    angle_max=f32_bits(msg.angle_max),
                    angle_increment=f32_bits(msg.angle_increment),
                    range_min=f32_bits(msg.range_min),
                    range_max=f32_bits(msg.range_max),
                    scan_time=f32_bits(msg.scan_time),
                    time_increment=f32_bits(msg.time_increment),
                    ranges=[f32_bits(r) for r in msg.ranges],
                )
            elif schema.name == "nav_msgs/msg/OccupancyGrid":
                o = msg.info.origin
                item.update(
                    frame_id=msg.header.frame_id,
                    resolution=f32_bits(msg.info.resolution),
                    width=msg.info.width,
                    height=msg.info.height,
                    origin=[o.position.x, o.position.y, o.position.z,
                            o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w],
                    data=[int(v) for v in msg.data],
                )
            elif schema.name == "deeptrack_msgs/msg/Occupancy":
                item.update(
                    seq=msg.seq,
                    width=msg.geometry.width,
                    probabilities=[f32_bits(p) for p in msg.probabilities],
                )
            elif schema.name == "deeptrack_msgs/msg/Truth":
                item.update(
                    seq=msg.seq,
                    episode=msg.episode,
                    objects=[o.id for o in msg.objects],
                    cells=[int(c) for c in msg.cells],
                )
            elif schema.name == "deeptrack_msgs/msg/WeightsVersion":
                item.update(run_id=msg.run_id, version=msg.version, checksum=msg.checksum)
            elif schema.name == "deeptrack_msgs/msg/Status":
                item.update(role=msg.role, pid=msg.pid, seq=msg.seq, total=msg.total)
            out.append(item)
    print(json.dumps(out))


def write_bag(path, count, beams):
    import numpy as np
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    LaserScan = store.types["sensor_msgs/msg/LaserScan"]
    Header = store.types["std_msgs/msg/Header"]
    Time = store.types["builtin_interfaces/msg/Time"]
    written = []
    with Writer(path) as writer:
        conn = writer.add_connection("/oracle_scan", LaserScan.__msgtype__, typestore=store)
        for i in range(count):
            ranges = np.array(
                [math.inf if (i + b) % 7 == 0 else 0.0 if (i + b) % 13 == 0 else 0.25 + 0.01 * (i * beams + b)
                 for b in range(beams)],
                dtype=np.float32,
            )
            sec, nanosec = 1_600_000_000 + i, 123_456_789
            msg = LaserScan(
                header=Header(seq=i, stamp=Time(sec=sec, nanosec=nanosec), frame_id="oracle_laser"),
                angle_min=np.float32(-2.35619),
                angle_max=np.float32(-2.35619 + (beams - 1) * 0.0061),
                angle_increment=np.float32(0.0061),
                time_increment=np.float32(1e-4),
                scan_time=np.float32(0.1),
                range_min=np.float32(0.03),
                range_max=np.float32(11.0),
                ranges=ranges,
                intensities=np.zeros(beams, dtype=np.float32),
            )
            writer.write(conn, sec * 1_000_000_000 + nanosec, store.serialize_ros1(msg, LaserScan.__msgtype__))
            written.append({
                "stamp_ns": sec * 1_000_000_000 + nanosec,
                "frame_id": "oracle_laser",
                "angle_min": f32_bits(float(np.float32(-2.35619))),
                "angle_increment": f32_bits(float(np.float32(0.0061))),
                "range_min": f32_bits(float(np.float32(0.03))),
                "range_max": f32_bits(11.0),
                "ranges": [f32_bits(float(r)) for r in ranges],
            })
    print(json.dumps(written))


if __name__ == "__main__":
    if sys.argv[1] == "decode":
        decode(sys.argv[2])
    elif sys.argv[1] == "write-bag":
        write_bag(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        sys.exit(f"unknown command {sys.argv[1]}")
