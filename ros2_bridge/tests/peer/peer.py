"""A ROS 2 node played by Eclipse Cyclone DDS, independent of RustDDS and of
the project's CDR code: the ROS 2 types are IDL dataclasses named as ROS 2
puts them on the wire (`sensor_msgs::msg::dds_::LaserScan_` on `rt/scan`,
...). It publishes LaserScans (and Odometry) and takes every OccupancyGrid
and Float32MultiArray the bridge sends back, then prints one JSON object on
stdout for the Rust test to check (ros2_bridge/tests/cyclone.rs).

Phases: a warm-up that sends one scan every 100 ms until the first grid
comes back (both sides have then discovered each other: a best-effort scan
sent earlier is lost, as it would be to any ROS 2 subscriber); with
`--malformed`, one sample of each malformed kind, the truncated one from a
second participant; then `--count` scans at `--rate` Hz; then it waits for
the grids of the scans it sent. The malformed types carry the LaserScan
type name but not its layout (a DDS peer that matches types by their names
only, as RustDDS does, sees only bytes).

Every wait has a deadline (`--timeout`); the network is whatever
CYCLONEDDS_URI configures (the test confines it to loopback).
"""

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos, ReadCondition, InstanceState, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int8, int32, sequence, uint32
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time_(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header_(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time_
    frame_id: str


@dataclass
class LaserScan_(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header_
    angle_min: float32
    angle_max: float32
    angle_increment: float32
    time_increment: float32
    scan_time: float32
    range_min: float32
    range_max: float32
    ranges: sequence[float32]
    intensities: sequence[float32]


@dataclass
class TruncatedLaserScan_(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    """The LaserScan type name on a message that stops after the header."""
    header: Header_


@dataclass
class Point_(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion_(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose_(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point_
    orientation: Quaternion_


@dataclass
class PoseWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose_
    covariance: array[float64, 36]


@dataclass
class Vector3_(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist_(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3_
    angular: Vector3_


@dataclass
class TwistWithCovariance_(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist_
    covariance: array[float64, 36]


@dataclass
class Odometry_(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header_
    child_frame_id: str
    pose: PoseWithCovariance_
    twist: TwistWithCovariance_


@dataclass
class MapMetaData_(IdlStruct, typename="nav_msgs::msg::dds_::MapMetaData_"):
    map_load_time: Time_
    resolution: float32
    width: uint32
    height: uint32
    origin: Pose_


@dataclass
class OccupancyGrid_(IdlStruct, typename="nav_msgs::msg::dds_::OccupancyGrid_"):
    header: Header_
    info: MapMetaData_
    data: sequence[int8]


@dataclass
class MultiArrayDimension_(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str
    size: uint32
    stride: uint32


@dataclass
class MultiArrayLayout_(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension_]
    data_offset: uint32


@dataclass
class Float32MultiArray_(IdlStruct, typename="std_msgs::msg::dds_::Float32MultiArray_"):
    layout: MultiArrayLayout_
    data: sequence[float32]


BEAMS = 180
FRAME = "laser_front"


def scan(stamp, beams=BEAMS, **fields):
    """A 180° scan of a wall 3 m ahead, stamped `stamp` (a Time_)."""
    increment = math.pi / (beams - 1)
    values = dict(
        header=Header_(stamp=stamp, frame_id=FRAME),
        angle_min=-math.pi / 2,
        angle_max=math.pi / 2,
        angle_increment=increment,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.05,
        range_max=8.0,
        ranges=[min(8.0, 3.0 / max(math.cos(-math.pi / 2 + i * increment), 1e-3)) for i in range(beams)],
        intensities=[],
    )
    values.update(fields)
    return LaserScan_(**values)


def odometry(stamp, k):
    """The base k steps along x, turning 0.05 rad a step."""
    yaw = 0.05 * k
    return Odometry_(
        header=Header_(stamp=stamp, frame_id="odom"),
        child_frame_id="base_link",
        pose=PoseWithCovariance_(
            pose=Pose_(
                position=Point_(x=0.1 * k, y=0.0, z=0.0),
                orientation=Quaternion_(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
            ),
            covariance=[0.0] * 36,
        ),
        twist=TwistWithCovariance_(
            twist=Twist_(linear=Vector3_(x=0.0, y=0.0, z=0.0), angular=Vector3_(x=0.0, y=0.0, z=0.0)),
            covariance=[0.0] * 36,
        ),
    )


def wait_matched(status, what, deadline):
    """Waits until `status()` reports a match; exits naming `what` at the deadline."""
    while status().current_count == 0:
        if time.monotonic() > deadline:
            sys.exit(f"peer: no bridge matched {what} before the deadline")
        time.sleep(0.01)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--count", type=int, default=20)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--timeout", type=float, default=30.0)
    p.add_argument("--reliable", action="store_true", help="publish scans reliably")
    p.add_argument("--odom", action="store_true", help="publish /odom before each scan")
    p.add_argument("--probabilities", action="store_true", help="take /deeptrack/probabilities too")
    p.add_argument("--malformed", action="store_true")
    a = p.parse_args()
    deadline = time.monotonic() + a.timeout

    dp = DomainParticipant(a.domain)
    scan_qos = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)) if a.reliable else Policy.Reliability.BestEffort,
        Policy.Durability.Volatile,
        Policy.History.KeepLast(10 if a.reliable else 5),
    )
    scans = DataWriter(dp, Topic(dp, "rt/scan", LaserScan_), qos=scan_qos)
    odom = DataWriter(dp, Topic(dp, "rt/odom", Odometry_), qos=scan_qos) if a.odom else None
    grid_qos = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.Volatile, Policy.History.KeepAll)
    grids = DataReader(dp, Topic(dp, "rt/deeptrack/occupancy", OccupancyGrid_), qos=grid_qos)
    probs = (
        DataReader(dp, Topic(dp, "rt/deeptrack/probabilities", Float32MultiArray_), qos=grid_qos)
        if a.probabilities
        else None
    )
    readers = [r for r in (grids, probs) if r is not None]
    waitset = WaitSet(dp)
    for r in readers:
        waitset.attach(ReadCondition(r, ViewState.Any | InstanceState.Any | SampleState.NotRead))

    wait_matched(scans.get_publication_matched_status, "rt/scan", deadline)
    wait_matched(grids.get_subscription_matched_status, "rt/deeptrack/occupancy", deadline)
    if probs is not None:
        wait_matched(probs.get_subscription_matched_status, "rt/deeptrack/probabilities", deadline)

    out = {"warmup": [], "sent": [], "grids": [], "probabilities": [], "malformed_sent": {}, "not_alive": []}

    def take_all():
        for sample in grids.take(N=256):
            if isinstance(sample, InvalidSample):
                # No data: the writer's instance changed state (the bridge's
                # writer lost or gone).
                out["not_alive"].append(f"{sample.sample_info.instance_state} after {len(out['grids'])} grids")
                continue
            info = sample.info
            o = info.origin
            out["grids"].append(
                {
                    "stamp": [sample.header.stamp.sec, sample.header.stamp.nanosec],
                    "frame_id": sample.header.frame_id,
                    "map_load_time": [info.map_load_time.sec, info.map_load_time.nanosec],
                    "resolution": info.resolution,
                    "width": info.width,
                    "height": info.height,
                    "origin": [o.position.x, o.position.y, o.position.z,
                               o.orientation.x, o.orientation.y, o.orientation.z, o.orientation.w],
                    "cells": len(sample.data),
                    "min": min(sample.data) if sample.data else None,
                    "max": max(sample.data) if sample.data else None,
                }
            )
        if probs is not None:
            for sample in probs.take(N=256):
                if isinstance(sample, InvalidSample):
                    out["not_alive"].append(f"{sample.sample_info.instance_state} after {len(out['grids'])} grids")
                    continue
                out["probabilities"].append(
                    {
                        "dims": [[d.label, d.size, d.stride] for d in sample.layout.dim],
                        "cells": len(sample.data),
                        "in_unit_range": all(0.0 <= v <= 1.0 for v in sample.data),
                    }
                )

    stamp_base = 1_700_000_000
    k = 0

    def send(record):
        nonlocal k
        stamp = Time_(sec=stamp_base + k // 10, nanosec=(k % 10) * 100_000_000 + 7)
        if odom is not None:
            odom.write(odometry(stamp, k))
        scans.write(scan(stamp))
        record.append([stamp.sec, stamp.nanosec])
        k += 1

    # Warm-up: until the first grid is back.
    next_warmup = time.monotonic()
    while not out["grids"]:
        if time.monotonic() > deadline:
            sys.exit("peer: no grid came back during the warm-up")
        if time.monotonic() >= next_warmup:
            send(out["warmup"])
            next_warmup += 0.1
        waitset.wait(duration(milliseconds=20))
        take_all()

    if a.malformed:
        bad = DomainParticipant(a.domain)
        truncated = DataWriter(bad, Topic(bad, "rt/scan", TruncatedLaserScan_), qos=scan_qos)
        wait_matched(truncated.get_publication_matched_status, "the malformed rt/scan", deadline)
        stamp = Time_(sec=stamp_base - 1, nanosec=0)
        bad_samples = {
            "range_limits": [scan(stamp, range_min=float("nan"))],
            "angle_span": [scan(stamp, angle_increment=float("nan"))],
            "intensity_count": [scan(stamp, intensities=[1.0] * (BEAMS - 1))],
            "beam_count": [scan(stamp, beams=3000, angle_max=math.pi / 2)],
        }
        for reason, samples in bad_samples.items():
            for s in samples:
                scans.write(s)
            out["malformed_sent"][reason] = len(samples)
        truncated.write(TruncatedLaserScan_(header=Header_(stamp=stamp, frame_id=FRAME)))
        out["malformed_sent"]["cdr"] = 1

    period = 1.0 / a.rate
    start = time.monotonic()
    for i in range(a.count):
        due = start + i * period
        while True:
            take_all()
            left = due - time.monotonic()
            if left <= 0:
                break
            waitset.wait(duration(seconds=min(left, 0.05)))
        send(out["sent"])

    wanted = {tuple(s) for s in out["sent"]}
    while not wanted <= {tuple(g["stamp"]) for g in out["grids"]} or (
        probs is not None and len(out["probabilities"]) < len(out["grids"])
    ):
        if time.monotonic() > deadline:
            break
        waitset.wait(duration(milliseconds=50))
        take_all()
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main()
