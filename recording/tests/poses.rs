//! Scanner poses of ROS recordings: a bag and an MCAP whose robot drives a
//! known path, with odometry at 50 Hz and scans at 10 Hz, and `/tf` with a
//! static scanner mount; every scan must get the path's pose at its stamp.

mod support;

use recording::cdr::CdrWriter;
use recording::mcap::{McapWriter, WriterOptions};
use recording::poses::PoseSource;
use recording::ros2::{CdrMessage, Header, Odometry, Pose, TfMessage, Time, TransformStamped};
use recording::{Pose2, RecordedScan, open_with_poses};
use support::{Conn, Msg, Scratch, bag, scan_msgs, scans};

/// The base's path in the odometry frame: linear in time, so interpolating
/// two samples reproduces it (a quarter turn every 5 s, through ±π).
fn base_at(t_ns: u64, t0: u64) -> Pose2 {
    let t = (t_ns - t0) as f64 * 1e-9;
    Pose2 {
        x: 1.0 + 0.5 * t,
        y: -0.25 * t,
        yaw: wrap(3.0 + 0.3 * t),
    }
}

fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

/// The scanner 0.3 m ahead of the base.
fn laser_at(t_ns: u64, t0: u64) -> Pose2 {
    let b = base_at(t_ns, t0);
    Pose2 {
        x: b.x + 0.3 * b.yaw.cos(),
        y: b.y + 0.3 * b.yaw.sin(),
        yaw: b.yaw,
    }
}

fn header(ns: u64, frame: &str) -> Header {
    Header {
        stamp: Time::from_ns(ns),
        frame_id: frame.to_owned(),
    }
}

struct Drive {
    scans: Vec<RecordedScan>,
    t0: u64,
    odometry: Vec<Odometry>,
    tf: Vec<TfMessage>,
    tf_static: TfMessage,
}

/// 30 scans at 10 Hz; odometry and tf from 50 ms before the first scan to
/// 50 ms after the last, at 50 Hz.
fn drive() -> Drive {
    let scans = scans(30, 40);
    let t0 = scans[0].stamp_ns - 50_000_000;
    let end = scans[29].stamp_ns + 50_000_000;
    let stamps: Vec<u64> = (0..)
        .map(|k| t0 + k * 20_000_000)
        .take_while(|t| *t <= end)
        .collect();
    let odometry = stamps
        .iter()
        .map(|t| {
            let p = base_at(*t, t0);
            Odometry::planar(header(*t, "odom"), "base_link", p.x, p.y, p.yaw)
        })
        .collect();
    let tf = stamps
        .iter()
        .map(|t| {
            let p = base_at(*t, t0);
            TfMessage {
                transforms: vec![TransformStamped {
                    // ROS 1's tf prefixed frame ids with '/'.
                    header: header(*t, "/odom"),
                    child_frame_id: "/base_link".into(),
                    transform: Pose::planar(p.x, p.y, p.yaw),
                }],
            }
        })
        .collect();
    let tf_static = TfMessage {
        transforms: vec![TransformStamped {
            header: header(t0, "base_link"),
            child_frame_id: "laser".into(),
            transform: Pose::planar(0.3, 0.0, 0.0),
        }],
    };
    Drive {
        scans,
        t0,
        odometry,
        tf,
        tf_static,
    }
}

fn ros1<M: CdrMessage>(m: &M) -> Vec<u8> {
    let mut w = CdrWriter::ros1();
    m.write(&mut w);
    w.into_bytes()
}

fn conn(topic: &str, type_name: &str) -> Conn {
    Conn {
        topic: topic.into(),
        type_name: type_name.into(),
        md5sum: "*".into(),
    }
}

fn write_bag(d: &Drive, path: &std::path::Path) {
    let conns = [
        Conn::scan("/scan"),
        conn("/odom", "nav_msgs/Odometry"),
        conn("/tf", "tf2_msgs/TFMessage"),
        conn("/tf_static", "tf2_msgs/TFMessage"),
    ];
    let mut msgs = vec![Msg {
        conn: 3,
        stamp_ns: d.t0,
        data: ros1(&d.tf_static),
    }];
    for (o, tf) in d.odometry.iter().zip(&d.tf) {
        let t = o.header.stamp.to_ns().unwrap();
        msgs.push(Msg {
            conn: 1,
            stamp_ns: t,
            data: ros1(o),
        });
        msgs.push(Msg {
            conn: 2,
            stamp_ns: t,
            data: ros1(tf),
        });
    }
    msgs.extend(scan_msgs(&d.scans, 0));
    msgs.sort_by_key(|m| m.stamp_ns);
    std::fs::write(path, bag(&conns, &msgs, 25, true)).unwrap();
}

fn write_mcap(d: &Drive, path: &std::path::Path) {
    let mut w = McapWriter::create(path, &WriterOptions::default()).unwrap();
    w.write("/tf_static", d.t0, d.t0, &d.tf_static).unwrap();
    let mut i = 0;
    for (o, tf) in d.odometry.iter().zip(&d.tf) {
        let t = o.header.stamp.to_ns().unwrap();
        while i < d.scans.len() && d.scans[i].stamp_ns <= t {
            w.write_scan("/scan", &d.scans[i]).unwrap();
            i += 1;
        }
        w.write("/odom", t, t, o).unwrap();
        w.write("/tf", t, t, tf).unwrap();
    }
    w.finish().unwrap();
}

fn assert_poses(path: &std::path::Path, source: &PoseSource, expect: impl Fn(u64) -> Pose2) {
    let mut reader = open_with_poses(path, Some("/scan"), Some(source)).unwrap();
    let got: Vec<RecordedScan> = (&mut reader).map(|s| s.unwrap()).collect();
    assert_eq!(got.len(), 30);
    assert_eq!(reader.unposed(), 0);
    for s in &got {
        let (p, e) = (s.pose.expect("a pose"), expect(s.stamp_ns));
        assert!(
            (p.x - e.x).abs() < 1e-9
                && (p.y - e.y).abs() < 1e-9
                && wrap(p.yaw - e.yaw).abs() < 1e-9,
            "{source:?} at {}: {p:?} vs {e:?}",
            s.stamp_ns
        );
    }
}

#[test]
fn a_bag_and_an_mcap_give_each_scan_the_pose_at_its_stamp() {
    let d = drive();
    let dir = Scratch::new("poses.bag");
    let mcap = dir.sibling("poses.mcap");
    write_bag(&d, dir.path());
    write_mcap(&d, &mcap);
    let odom = PoseSource::Odometry {
        topic: "/odom".into(),
    };
    let tf_laser = PoseSource::Tf {
        parent: "odom".into(),
        child: "laser".into(),
    };
    let tf_base = PoseSource::Tf {
        parent: "/odom".into(),
        child: "base_link".into(),
    };
    for path in [dir.path(), mcap.as_path()] {
        assert_poses(path, &odom, |t| base_at(t, d.t0));
        assert_poses(path, &tf_base, |t| base_at(t, d.t0));
        assert_poses(path, &tf_laser, |t| laser_at(t, d.t0));
        // Without a source the scans carry none.
        assert!(
            recording::open(path, Some("/scan"))
                .unwrap()
                .all(|s| s.unwrap().pose.is_none())
        );
    }
}

#[test]
fn scans_outside_the_odometry_get_no_pose() {
    let mut d = drive();
    // Odometry only for the first second of the three.
    let cut = d.scans[9].stamp_ns + 10_000_000;
    d.odometry
        .retain(|o| o.header.stamp.to_ns().unwrap() <= cut);
    d.tf.truncate(d.odometry.len());
    let dir = Scratch::new("poses_cut.bag");
    write_bag(&d, dir.path());
    let source = PoseSource::Odometry {
        topic: "/odom".into(),
    };
    let mut reader = open_with_poses(dir.path(), None, Some(&source)).unwrap();
    let posed: Vec<bool> = (&mut reader).map(|s| s.unwrap().pose.is_some()).collect();
    // The last sample is 960 ms after t0: scan 10 (1,050 ms) is held,
    // scan 11 (1,150 ms) is not.
    assert_eq!(posed.iter().filter(|p| **p).count(), 11, "{posed:?}");
    assert_eq!(reader.unposed(), 19);
}

#[test]
fn a_wrong_pose_source_is_one_line_naming_the_file_and_what_it_has() {
    let d = drive();
    let dir = Scratch::new("poses_err.bag");
    let mcap = dir.sibling("poses_err.mcap");
    write_bag(&d, dir.path());
    write_mcap(&d, &mcap);
    let err = |path: &std::path::Path, source: PoseSource| {
        let e = open_with_poses(path, None, Some(&source))
            .err()
            .expect("refused")
            .to_string();
        assert!(!e.contains('\n'), "{e}");
        assert!(e.contains(path.to_str().unwrap()), "{e}");
        e
    };
    for path in [dir.path(), mcap.as_path()] {
        let e = err(
            path,
            PoseSource::Odometry {
                topic: "/odometry".into(),
            },
        );
        assert!(
            e.contains("has no such topic (its odometry topics: /odom)"),
            "{e}"
        );
        let e = err(
            path,
            PoseSource::Odometry {
                topic: "/scan".into(),
            },
        );
        assert!(e.contains("since it carries `sensor_msgs/"), "{e}");
        let e = err(
            path,
            PoseSource::Tf {
                parent: "map".into(),
                child: "laser".into(),
            },
        );
        assert!(
            e.contains("`laser` in `map`") && e.contains("frames seen: base_link, laser, odom"),
            "{e}"
        );
    }
    let carmen = dir.sibling("poses.log");
    std::fs::write(
        &carmen,
        support::flaser("FLASER", &[1.0; 5], [0.0; 3], [0.0; 3], "1.0"),
    )
    .unwrap();
    let e = err(
        &carmen,
        PoseSource::Odometry {
            topic: "/odom".into(),
        },
    );
    assert!(
        e.contains("is a CARMEN log, which carries its own pose"),
        "{e}"
    );
}
