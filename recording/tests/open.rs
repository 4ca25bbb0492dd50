//! The format-agnostic surface: detection by content, one scan stream for
//! every format, conversion into the pipeline's `ScanMsg`.

mod support;

use common::msg::{MAX_BEAMS, ScanMsg, ScanPose};
use recording::mcap::{McapWriter, WriterOptions};
use recording::{
    Format, Pose2, ReadEnd, RecordedScan, RecordingError, ScanGeometry, detect, open, topics,
};
use support::{Conn, Scratch, bag, bits, flaser, scan_msgs, scans};

fn zeroed_scan_msg() -> Box<ScanMsg> {
    // SAFETY: ScanMsg is plain old data (integers and floats), for which
    // all-zero bytes are a valid value.
    unsafe { Box::new_zeroed().assume_init() }
}

#[test]
fn every_format_is_detected_by_content_and_reads_the_same_scans() {
    let input = scans(12, 181);
    // Names without telling extensions: detection goes by the bytes.
    let mcap_file = Scratch::new("a.rec");
    let mut w = McapWriter::create(mcap_file.path(), &WriterOptions::default()).unwrap();
    for s in &input {
        w.write_scan("/scan", s).unwrap();
    }
    w.finish().unwrap();
    let bag_file = mcap_file.sibling("b.rec");
    std::fs::write(
        &bag_file,
        bag(&[Conn::scan("/scan")], &scan_msgs(&input, 0), 4, true),
    )
    .unwrap();
    let carmen_file = mcap_file.sibling("c.rec");
    let ranges: Vec<f32> = (0..181).map(|i| 0.5 + i as f32 / 64.0).collect();
    std::fs::write(
        &carmen_file,
        flaser(
            "FLASER",
            &ranges,
            [1.0, 2.0, 3.0],
            [4.0, 5.0, 6.0],
            "100.25",
        ),
    )
    .unwrap();

    for (path, format) in [
        (mcap_file.path(), Format::Mcap),
        (bag_file.as_path(), Format::Rosbag1),
    ] {
        assert_eq!(detect(path).unwrap(), format);
        let mut reader = open(path, None).unwrap();
        assert_eq!((reader.format(), reader.topic()), (format, "/scan"));
        let got: Vec<RecordedScan> = (&mut reader).map(|s| s.unwrap()).collect();
        assert_eq!(reader.end(), Some(ReadEnd::Complete));
        assert_eq!(got.len(), input.len());
        for (a, b) in input.iter().zip(&got) {
            assert_eq!(bits(&a.ranges), bits(&b.ranges), "{format:?}");
            assert_eq!(
                (a.stamp_ns, a.geometry),
                (b.stamp_ns, b.geometry),
                "{format:?}"
            );
        }
        let (f, list, _) = topics(path).unwrap();
        assert_eq!((f, list.len(), list[0].message_count), (format, 1, 12));
    }
    assert_eq!(detect(&carmen_file).unwrap(), Format::Carmen);
    let got: Vec<RecordedScan> = open(&carmen_file, None)
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].ranges, ranges);
    assert_eq!(got[0].stamp_ns, 100_250_000_000);
    assert_eq!(
        got[0].pose.map(|p| (p.x, p.y, p.yaw)),
        Some((1.0, 2.0, 3.0))
    );
}

#[test]
fn unknown_and_mislabelled_files_are_one_line_errors_naming_the_file() {
    let file = Scratch::new("noise.dat");
    std::fs::write(file.path(), [0u8, 1, 2, 3, 0xff, 0xfe]).unwrap();
    let err = open(file.path(), None).err().unwrap();
    assert!(matches!(err, RecordingError::UnknownFormat { .. }));
    let msg = err.to_string();
    assert!(
        msg.contains("noise.dat") && msg.contains("no known recording format"),
        "{msg}"
    );
    assert!(!msg.contains('\n'));

    let mcap = file.sibling("fake.mcap");
    std::fs::write(&mcap, b"#ROSBAG V2.0\n").unwrap();
    let msg = open(&mcap, None).err().unwrap().to_string();
    assert!(
        msg.contains("fake.mcap") && msg.contains("MCAP magic"),
        "{msg}"
    );
    let bagf = file.sibling("fake.bag");
    std::fs::write(&bagf, b"\x89MCAP0\r\n").unwrap();
    let msg = open(&bagf, None).err().unwrap().to_string();
    assert!(
        msg.contains("fake.bag") && msg.contains("#ROSBAG V2.0"),
        "{msg}"
    );
    let missing = file.sibling("missing.bag");
    let msg = open(&missing, None).err().unwrap().to_string();
    assert!(msg.contains("missing.bag"), "{msg}");
}

#[test]
fn scans_become_scan_msgs_with_rep117_and_beam_limits() {
    let mut scan = scans(1, 8).remove(0);
    scan.ranges = vec![
        0.0,
        0.01,
        0.05,
        1.0,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::NAN,
        20.0,
    ];
    let mut msg = zeroed_scan_msg();
    scan.to_scan_msg(3, 99, &mut msg).unwrap();
    assert_eq!(
        (msg.seq, msg.stamp_ns, msg.beam_count),
        (99, scan.stamp_ns, 8)
    );
    assert_eq!(msg.angle_min, scan.geometry.angle_min);
    assert_eq!(msg.range_max, scan.geometry.range_max);
    let r = msg.ranges();
    // Below range_min (0.05), a device's "0 = no return" included: invalid.
    assert!(r[0].is_nan() && r[1].is_nan());
    assert_eq!(
        bits(&r[2..6]),
        bits(&[0.05, 1.0, f32::INFINITY, f32::NEG_INFINITY])
    );
    assert!(r[6].is_nan());
    assert_eq!(r[7], 20.0, "above range_max stays for the decoder to judge");
    // The pose travels when the file has one (CARMEN), and is absent otherwise.
    scan.pose = Some(Pose2 {
        x: 1.5,
        y: -2.0,
        yaw: 0.25,
    });
    scan.to_scan_msg(3, 99, &mut msg).unwrap();
    assert_eq!(msg.pose.get(), Some((1.5, -2.0, 0.25)));
    scan.pose = None;
    scan.to_scan_msg(3, 99, &mut msg).unwrap();
    assert_eq!(msg.pose, ScanPose::NONE);

    scan.ranges = vec![1.0; MAX_BEAMS + 1];
    let err = scan.to_scan_msg(17, 0, &mut msg).unwrap_err().to_string();
    assert!(
        err.contains("scan 17") && err.contains(&format!("{}", MAX_BEAMS + 1)),
        "{err}"
    );
    scan.ranges.clear();
    assert!(scan.to_scan_msg(18, 0, &mut msg).is_err());
    scan.ranges = vec![2.5; MAX_BEAMS];
    scan.to_scan_msg(19, 0, &mut msg).unwrap();
    assert_eq!(msg.ranges().len(), MAX_BEAMS);
    // And back, as a recorder takes a pipeline scan.
    let back = RecordedScan::from_scan_msg(&msg, "laser");
    assert_eq!(
        back.geometry,
        ScanGeometry {
            beam_count: MAX_BEAMS,
            ..scan.geometry
        }
    );
    assert_eq!(
        (back.stamp_ns, back.ranges.len()),
        (scan.stamp_ns, MAX_BEAMS)
    );
}
