//! CARMEN logs written by the test: the three laser lines, their geometry
//! and REP 117 mapping, gzip, cut-short and malformed logs.

mod support;

use std::f32::consts::FRAC_PI_2;
use std::io::Write;

use recording::ReadEnd;
use recording::carmen::{CarmenScan, CarmenScans, topics};
use support::{Scratch, flaser};

fn log() -> String {
    let mut text =
        String::from("# CARMEN Logfile\n# message formats defined: PARAM FLASER RLASER\n");
    text += "PARAM robot_front_laser_max 50.0 1.0 host 1.0\n";
    text += "ODOM 1 2 3 0 0 0 1.0 host 1.0\n";
    let ranges: Vec<f32> = (0..181).map(|i| 1.0 + i as f32 * 0.01).collect();
    let mut special = ranges.clone();
    special[0] = 0.0;
    special[1] = 50.0;
    special[2] = 81.91;
    text += &flaser(
        "FLASER",
        &ranges,
        [1.0, 2.0, 0.5],
        [1.1, 2.1, 0.6],
        "1071078718.462310",
    );
    text += &flaser("RLASER", &ranges[..91], [0.0; 3], [0.0; 3], "1071078718.5");
    text += &flaser(
        "FLASER",
        &special,
        [3.0, 4.0, -0.5],
        [3.1, 4.1, -0.6],
        "1071078719.000000001",
    );
    // ROBOTLASER1: type, start, fov, res, max range, accuracy, remission mode,
    // 4 readings, 2 remissions, laser pose, robot pose, tv rv fs ss ta, stamps.
    text += "ROBOTLASER1 0 -1.5 3.0 1.0 20.0 0.01 0 4 1.5 2.5 20.0 -1 2 0.1 0.2 \
             5 6 0.25 4 5 0.2 0.3 0.1 0.5 0.5 1 1071078720.25 host 2.0\n";
    text
}

fn read(path: &std::path::Path, topic: Option<&str>) -> (Vec<CarmenScan>, Option<ReadEnd>) {
    let mut r = CarmenScans::open(path, topic).unwrap();
    let out = (&mut r).map(|s| s.unwrap()).collect();
    (out, r.end())
}

fn err(path: &std::path::Path, topic: Option<&str>) -> String {
    match CarmenScans::open(path, topic) {
        Err(e) => e.to_string(),
        Ok(r) => r
            .filter_map(Result::err)
            .next()
            .expect("an error")
            .to_string(),
    }
}

#[test]
fn laser_lines_keep_geometry_poses_odometry_and_rep117() {
    let file = Scratch::new("log.txt");
    std::fs::write(file.path(), log()).unwrap();
    let (list, end) = topics(file.path()).unwrap();
    assert_eq!(end, ReadEnd::Complete);
    let counts: Vec<(&str, u64)> = list
        .iter()
        .map(|t| (t.topic.as_str(), t.message_count))
        .collect();
    assert_eq!(counts, [("FLASER", 2), ("RLASER", 1), ("ROBOTLASER1", 1)]);
    assert!(err(file.path(), None).contains("several (FLASER, RLASER, ROBOTLASER1)"));

    let (front, end) = read(file.path(), Some("FLASER"));
    assert_eq!(end, Some(ReadEnd::Complete));
    assert_eq!(front.len(), 2);
    let s = &front[0].scan;
    assert_eq!(s.stamp_ns, 1_071_078_718_462_310_000);
    assert_eq!(s.geometry.beam_count, 181);
    assert_eq!(s.geometry.angle_min, -FRAC_PI_2);
    assert_eq!(
        s.geometry.angle_increment,
        (std::f64::consts::PI / 180.0) as f32
    );
    assert_eq!(s.geometry.range_max, 50.0, "the log's PARAM");
    assert_eq!(s.ranges[180], 2.8);
    let pose = s.pose.unwrap();
    assert_eq!((pose.x, pose.y, pose.yaw), (1.0, 2.0, 0.5));
    let odom = front[0].odometry;
    assert_eq!((odom.x, odom.y, odom.yaw), (1.1, 2.1, 0.6));
    let special = &front[1].scan;
    assert_eq!(special.stamp_ns, 1_071_078_719_000_000_001);
    assert!(special.ranges[0].is_nan(), "0 is invalid");
    assert_eq!(special.ranges[1], f32::INFINITY, "max range is no return");
    assert_eq!(special.ranges[2], f32::INFINITY);
    assert_eq!(special.ranges[3], 1.03);

    let (rear, _) = read(file.path(), Some("RLASER"));
    let g = rear[0].scan.geometry;
    assert_eq!((g.beam_count, g.angle_min), (91, FRAC_PI_2));
    assert_eq!(g.angle_increment, (std::f64::consts::PI / 90.0) as f32);
    assert_eq!(g.range_max, recording::carmen::DEFAULT_MAX_RANGE);

    let (robot, _) = read(file.path(), Some("ROBOTLASER1"));
    let r = &robot[0];
    let g = r.scan.geometry;
    assert_eq!(
        (g.angle_min, g.angle_increment, g.range_max),
        (-1.5, 1.0, 20.0)
    );
    assert_eq!(r.scan.ranges[..2], [1.5, 2.5]);
    assert_eq!(r.scan.ranges[2], f32::INFINITY);
    assert!(r.scan.ranges[3].is_nan());
    let (lp, rp) = (r.scan.pose.unwrap(), r.odometry);
    assert_eq!(
        (lp.x, lp.y, lp.yaw, rp.x, rp.y, rp.yaw),
        (5.0, 6.0, 0.25, 4.0, 5.0, 0.2)
    );
    assert_eq!(r.scan.stamp_ns, 1_071_078_720_250_000_000);
}

#[test]
fn gzip_logs_read_the_same_and_a_cut_stream_says_where_it_stopped() {
    let plain = Scratch::new("log.txt");
    std::fs::write(plain.path(), log()).unwrap();
    let gz = plain.sibling("log.gz");
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    enc.write_all(log().as_bytes()).unwrap();
    let bytes = enc.finish().unwrap();
    std::fs::write(&gz, &bytes).unwrap();
    let (a, _) = read(plain.path(), Some("FLASER"));
    let (b, end) = read(&gz, Some("FLASER"));
    // Debug text compares NaN readings too.
    assert_eq!(format!("{a:?}"), format!("{b:?}"));
    assert_eq!(end, Some(ReadEnd::Complete));

    // A gzip stream cut short: the lines before the cut, then "truncated".
    std::fs::write(&gz, &bytes[..bytes.len() - 20]).unwrap();
    let (b, end) = read(&gz, Some("FLASER"));
    assert_eq!(b.len(), 2);
    assert!(matches!(end, Some(ReadEnd::Truncated { .. })), "{end:?}");

    // A plain log cut mid-line: the complete lines only.
    let text = log();
    let cut = text.find("\nRLASER").unwrap() + 41;
    std::fs::write(plain.path(), &text[..cut]).unwrap();
    let (b, end) = read(plain.path(), Some("FLASER"));
    assert_eq!(b.len(), 1);
    let start = text.find("\nRLASER").unwrap() as u64 + 1;
    assert_eq!(
        end,
        Some(ReadEnd::Truncated {
            offset: start,
            file_len: cut as u64
        })
    );
}

#[test]
fn malformed_lines_are_one_line_errors_naming_file_and_line() {
    let file = Scratch::new("bad.log");
    let ranges = [1.0f32; 10];
    let good = flaser("FLASER", &ranges, [0.0; 3], [0.0; 3], "1.5");
    for (line, expect) in [
        (
            good.replacen("FLASER 10", "FLASER 12", 1),
            "beam count mismatch",
        ),
        (
            good.replacen("FLASER 10", "FLASER 99", 1),
            "declares 99 readings",
        ),
        (good.replacen(" 1 1 ", " 1 x ", 1), "`x`, not a number"),
        (
            good.replacen("1.5 fixturehost", "-1.5 fixturehost", 1),
            "timestamp `-1.5`",
        ),
        (
            good.replacen("FLASER 10", "FLASER -3", 1),
            "`-3`, not a count",
        ),
    ] {
        std::fs::write(file.path(), format!("# x\n{good}{line}")).unwrap();
        let msg = err(file.path(), None);
        assert!(
            msg.contains("line 3 of") && msg.contains("bad.log") && msg.contains(expect),
            "{expect}: {msg}"
        );
    }
    std::fs::write(file.path(), format!("{good}ODOM 1 2 3\n")).unwrap();
    let msg = err(file.path(), Some("ODOM"));
    assert!(
        msg.contains("carries `ODOM") && msg.contains("expected FLASER, RLASER or ROBOTLASER1"),
        "{msg}"
    );
    let msg = err(file.path(), Some("RLASER"));
    assert!(
        msg.contains("no such topic") && msg.contains("FLASER"),
        "{msg}"
    );
}
