//! ROS 1 bags written by hand from the bag 2.0 format: complete, open
//! (writer died), cut short, and every malformed case.

mod support;

use recording::ReadEnd;
use recording::rosbag1::{BagScans, topics};
use support::{Conn, Msg, Scratch, bag, bits, record, ros1_laser_scan, scan_msgs, scans};

fn read(
    path: &std::path::Path,
    topic: Option<&str>,
) -> (Vec<recording::RecordedScan>, Option<ReadEnd>) {
    let mut r = BagScans::open(path, topic).unwrap();
    let out = (&mut r).map(|s| s.unwrap()).collect();
    (out, r.end())
}

fn err(path: &std::path::Path, topic: Option<&str>) -> String {
    match BagScans::open(path, topic) {
        Err(e) => e.to_string(),
        Ok(r) => r
            .filter_map(Result::err)
            .next()
            .expect("an error")
            .to_string(),
    }
}

#[test]
fn a_closed_bag_reads_its_chosen_topic_bit_identical() {
    let front = scans(25, 181);
    let rear = scans(10, 90);
    let mut msgs = scan_msgs(&front, 0);
    msgs.extend(scan_msgs(&rear, 1));
    msgs.push(Msg {
        conn: 2,
        stamp_ns: 5,
        data: vec![0; 8],
    });
    let conns = [
        Conn::scan("/front"),
        Conn::scan("/rear"),
        Conn {
            topic: "/odom".into(),
            type_name: "nav_msgs/Odometry".into(),
            md5sum: "cd5e73d190d741a2f92e81eda573aca7".into(),
        },
    ];
    let file = Scratch::new("closed.bag");
    std::fs::write(file.path(), bag(&conns, &msgs, 7, true)).unwrap();

    let (list, end) = topics(file.path()).unwrap();
    assert_eq!(end, ReadEnd::Complete);
    let summary: Vec<(&str, &str, u64)> = list
        .iter()
        .map(|t| (t.topic.as_str(), t.type_name.as_str(), t.message_count))
        .collect();
    assert_eq!(
        summary,
        [
            ("/front", "sensor_msgs/LaserScan", 25),
            ("/odom", "nav_msgs/Odometry", 1),
            ("/rear", "sensor_msgs/LaserScan", 10)
        ]
    );
    for (topic, expected) in [("/front", &front), ("/rear", &rear)] {
        let (got, end) = read(file.path(), Some(topic));
        assert_eq!(end, Some(ReadEnd::Complete));
        assert_eq!(got.len(), expected.len());
        for (a, b) in expected.iter().zip(&got) {
            assert_eq!(bits(&a.ranges), bits(&b.ranges));
            assert_eq!(a.stamp_ns, b.stamp_ns);
            assert_eq!(a.geometry, b.geometry);
        }
    }
    let msg = err(file.path(), None);
    assert!(msg.contains("several (/front, /rear)"), "{msg}");
    let msg = err(file.path(), Some("/odom"));
    assert!(
        msg.contains("nav_msgs/Odometry") && msg.contains("expected sensor_msgs/LaserScan"),
        "{msg}"
    );
    let msg = err(file.path(), Some("/nope"));
    assert!(
        msg.contains("no such topic") && msg.contains("closed.bag"),
        "{msg}"
    );
}

#[test]
fn a_bag_cut_short_plays_its_complete_chunks_and_says_where_it_stopped() {
    let input = scans(40, 64);
    let msgs = scan_msgs(&input, 0);
    let bytes = bag(&[Conn::scan("/scan")], &msgs, 5, true);
    // The chunk records start after the magic and the 4096-byte bag header;
    // each is followed by one index data record.
    let mut chunk_ends = Vec::new();
    let mut pos = 13 + 4096;
    loop {
        let hl = u32::from_le_bytes(bytes[pos..pos + 4].try_into().unwrap()) as usize;
        let header = &bytes[pos + 4..pos + 4 + hl];
        let dl = u32::from_le_bytes(bytes[pos + 4 + hl..pos + 8 + hl].try_into().unwrap()) as usize;
        let end = pos + 8 + hl + dl;
        if header.windows(4).any(|w| w == b"op=\x05") {
            chunk_ends.push(end);
        } else if !header.windows(4).any(|w| w == b"op=\x04") {
            break;
        }
        pos = end;
    }
    assert_eq!(chunk_ends.len(), 8);
    let cut_file = Scratch::new("cut.bag");
    for (cut, complete_chunks) in [
        (chunk_ends[0] - 1, 0),
        (chunk_ends[0], 1),
        (chunk_ends[2] + 3, 3),
        (chunk_ends[7] - 100, 7),
    ] {
        std::fs::write(cut_file.path(), &bytes[..cut]).unwrap();
        if complete_chunks == 0 {
            let msg = err(cut_file.path(), None);
            assert!(msg.contains("truncated at byte 4109"), "{msg}");
            continue;
        }
        let (got, end) = read(cut_file.path(), None);
        assert_eq!(got.len(), complete_chunks * 5, "cut at {cut}");
        for (a, b) in input.iter().zip(&got) {
            assert_eq!(bits(&a.ranges), bits(&b.ranges));
        }
        let Some(ReadEnd::Truncated { offset, file_len }) = end else {
            panic!("cut at {cut}: {end:?}");
        };
        assert_eq!(file_len, cut as u64);
        assert!(offset <= cut as u64 && offset >= chunk_ends[complete_chunks - 1] as u64);
    }
    // A bag whose recorder died before closing it: index_pos 0, no index.
    let open = Scratch::new("open.bag");
    std::fs::write(open.path(), bag(&[Conn::scan("/scan")], &msgs, 5, false)).unwrap();
    let (got, end) = read(open.path(), None);
    assert_eq!(got.len(), 40);
    assert!(matches!(end, Some(ReadEnd::Truncated { .. })), "{end:?}");
}

#[test]
fn malformed_bags_are_one_line_errors_naming_file_offset_and_expectation() {
    let input = scans(3, 32);
    let conns = [Conn::scan("/scan")];
    let file = Scratch::new("bad.bag");
    let good = bag(&conns, &scan_msgs(&input, 0), 10, true);
    let chunk_at = 13 + 4096;

    // Not a bag at all.
    let mut b = good.clone();
    b[9] = b'1';
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains("#ROSBAG V2.0") && msg.contains("bad.bag"),
        "{msg}"
    );

    // A wrong op code on the chunk record.
    let mut b = good.clone();
    let op = b[chunk_at..]
        .windows(4)
        .position(|w| w == b"op=\x05")
        .unwrap()
        + chunk_at;
    b[op + 3] = 0x09;
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains(&format!("record at byte {chunk_at}")) && msg.contains("op code 0x09"),
        "{msg}"
    );

    // A wrong message type on the topic.
    let wrong = [Conn {
        topic: "/scan".into(),
        type_name: "sensor_msgs/PointCloud2".into(),
        md5sum: "1158d486dd51d683ce2f1be655c3c181".into(),
    }];
    std::fs::write(file.path(), bag(&wrong, &scan_msgs(&input, 0), 10, true)).unwrap();
    let msg = err(file.path(), Some("/scan"));
    assert!(msg.contains("sensor_msgs/PointCloud2"), "{msg}");
    let msg = err(file.path(), None);
    assert!(msg.contains("no sensor_msgs/LaserScan topic"), "{msg}");

    // LaserScan by name but another definition.
    let md5 = [Conn {
        md5sum: "00000000000000000000000000000000".into(),
        ..Conn::scan("/scan")
    }];
    std::fs::write(file.path(), bag(&md5, &scan_msgs(&input, 0), 10, true)).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains("md5sum is 0000") && msg.contains("90c7ef2d"),
        "{msg}"
    );

    // Beam count mismatches: intensities of another length, a ranges count
    // larger than the message, a message longer than its fields.
    let mut msgs = scan_msgs(&input, 0);
    msgs[1].data = ros1_laser_scan(&input[1], 1, 31);
    std::fs::write(file.path(), bag(&conns, &msgs, 10, true)).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains("scan 1 ") && msg.contains("32 ranges but 31 intensities"),
        "{msg}"
    );
    let mut msgs = scan_msgs(&input, 0);
    let count_at = msgs[2].data.len() - 4 - 32 * 4 - 4;
    msgs[2].data[count_at..count_at + 4].copy_from_slice(&1000u32.to_le_bytes());
    std::fs::write(file.path(), bag(&conns, &msgs, 10, true)).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains("scan 2 ") && msg.contains("`ranges`") && msg.contains("1000 elements"),
        "{msg}"
    );
    let mut msgs = scan_msgs(&input, 0);
    msgs[0].data.extend([0; 4]);
    std::fs::write(file.path(), bag(&conns, &msgs, 10, true)).unwrap();
    let msg = err(file.path(), None);
    assert!(msg.contains("4 bytes follow its last field"), "{msg}");

    // A chunk whose `size` disagrees with its data, a compressed chunk,
    // a message on an undefined connection, a header field cut short.
    let mut b = good.clone();
    let at = b.windows(5).position(|w| w == b"size=").unwrap();
    b[at + 5..at + 9].copy_from_slice(&65535u32.to_le_bytes());
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(msg.contains("whose `size` says 65535"), "{msg}");
    // "compression=none" becomes "compression=bz2": one byte shorter, in
    // the field's and the header's lengths too.
    let mut b = good.clone();
    let at = b
        .windows(16)
        .position(|w| w == b"compression=none")
        .unwrap();
    b[at + 12..at + 15].copy_from_slice(b"bz2");
    b.remove(at + 15);
    b[at - 4..at].copy_from_slice(&15u32.to_le_bytes());
    let header_len = u32::from_le_bytes(b[chunk_at..chunk_at + 4].try_into().unwrap());
    b[chunk_at..chunk_at + 4].copy_from_slice(&(header_len - 1).to_le_bytes());
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains(&format!(
            "chunk at byte {chunk_at} is compressed with `bz2`"
        )),
        "{msg}"
    );
    let mut b = good[..chunk_at].to_vec();
    b.extend(record(
        &[
            ("op", vec![0x02]),
            ("conn", 7u32.to_le_bytes().to_vec()),
            ("time", vec![0; 8]),
        ],
        &[1, 2, 3],
    ));
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(
        msg.contains("connection 7, which no earlier record defines"),
        "{msg}"
    );
    let mut b = good[..chunk_at].to_vec();
    b.extend(record(&[("op", vec![0x05, 0x05])], &[]));
    std::fs::write(file.path(), &b).unwrap();
    let msg = err(file.path(), None);
    assert!(msg.contains("`op` field of 2 bytes (expected 1)"), "{msg}");
}
