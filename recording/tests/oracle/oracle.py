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

  oracle.py write-drive DIR_OR_FILE bag|mcap
                               write a robot driving a known path with
                               `rosbags` — a ROS 1 bag, or a rosbag2 with
                               MCAP storage (its own MCAP writer and CDR
                               serializer) in the directory DIR — holding
                               sensor_msgs LaserScan on /scan at 10 Hz,
                               nav_msgs Odometry on /odom and tf2_msgs
                               TFMessage on /tf at 50 Hz, and a static
                               base_link -> laser mount on /tf_static; print
                               JSON: per scan its stamp and the base's and
                               the laser's pose at that stamp, from the path.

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
            elif schema.name == "nav_msgs/msg/Odometry":
                p = msg.pose.pose
                item.update(
                    sec=msg.header.stamp.sec,
                    nanosec=msg.header.stamp.nanosec,
                    frame_id=msg.header.frame_id,
                    child_frame_id=msg.child_frame_id,
                    pose=[p.position.x, p.position.y, p.position.z,
                          p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w],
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


def drive_pose(t):
    """The base's pose t seconds into the drive, and the laser's 0.3 m ahead."""
    yaw = math.remainder(3.0 + 0.3 * t, 2 * math.pi)
    x, y = 1.0 + 0.5 * t, -0.25 * t
    return [x, y, yaw], [x + 0.3 * math.cos(yaw), y + 0.3 * math.sin(yaw), yaw]


def write_drive(path, kind):
    import numpy as np
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if kind == "bag" else Stores.ROS2_HUMBLE)
    if kind == "bag":
        # Noetic's store lacks tf2_msgs; its definition is one line.
        from rosbags.typesys import get_types_from_msg
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    Pose, Point, Quaternion = T["geometry_msgs/msg/Pose"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Vector3 = T["geometry_msgs/msg/Vector3"]

    def header(ns, frame):
        stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if kind == "bag":
            return Header(seq=0, stamp=stamp, frame_id=frame)
        return Header(stamp=stamp, frame_id=frame)

    def quaternion(yaw):
        return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def transform(ns, parent, child, x, y, yaw):
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, parent), child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=Vector3(x=x, y=y, z=0.0), rotation=quaternion(yaw)))

    t0 = 1_650_000_000 * 1_000_000_000
    scans = [t0 + 50_000_000 + i * 100_000_000 + 3_000_000 for i in range(30)]
    messages = []  # (stamp, topic, msgtype, msg)
    messages.append((t0, "/tf_static", "tf2_msgs/msg/TFMessage",
                     T["tf2_msgs/msg/TFMessage"](transforms=[transform(t0, "base_link", "laser", 0.3, 0.0, 0.0)])))
    for k in range(0, 156):
        ns = t0 + k * 20_000_000
        (x, y, yaw), _ = drive_pose(k * 0.02)
        covariance = np.zeros(36, dtype=np.float64)
        odom = T["nav_msgs/msg/Odometry"](
            header=header(ns, "odom"), child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=Pose(position=Point(x=x, y=y, z=0.0), orientation=quaternion(yaw)), covariance=covariance),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](linear=Vector3(x=0.5, y=0.0, z=0.0), angular=Vector3(x=0.0, y=0.0, z=0.3)),
                covariance=covariance))
        messages.append((ns, "/odom", "nav_msgs/msg/Odometry", odom))
        messages.append((ns, "/tf", "tf2_msgs/msg/TFMessage",
                         T["tf2_msgs/msg/TFMessage"](transforms=[transform(ns, "odom", "base_link", x, y, yaw)])))
    for ns in scans:
        scan = T["sensor_msgs/msg/LaserScan"](
            header=header(ns, "laser"), angle_min=np.float32(-1.0), angle_max=np.float32(1.0),
            angle_increment=np.float32(0.5), time_increment=np.float32(0.0), scan_time=np.float32(0.1),
            range_min=np.float32(0.1), range_max=np.float32(10.0),
            ranges=np.full(5, 2.0, dtype=np.float32), intensities=np.zeros(0, dtype=np.float32))
        messages.append((ns, "/scan", "sensor_msgs/msg/LaserScan", scan))
    messages.sort(key=lambda m: m[0])

    if kind == "bag":
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        serialize = store.serialize_cdr
    with writer:
        conns = {}
        for _, topic, msgtype, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=store)
        for ns, topic, msgtype, msg in messages:
            writer.write(conns[topic], ns, serialize(msg, msgtype))
    out = []
    for ns in scans:
        base, laser = drive_pose((ns - t0) / 1e9)
        out.append({"stamp_ns": ns, "base": base, "laser": laser})
    print(json.dumps(out))


if __name__ == "__main__":
    if sys.argv[1] == "decode":
        decode(sys.argv[2])
    elif sys.argv[1] == "write-drive":
        write_drive(sys.argv[2], sys.argv[3])
    elif sys.argv[1] == "write-bag":
        write_bag(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        sys.exit(f"unknown command {sys.argv[1]}")
