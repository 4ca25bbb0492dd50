//! Fixtures the tests generate: scans with every kind of REP 117 value,
//! ROS 1 bags encoded by hand from the documented bag 2.0 format, CARMEN
//! log lines, and scratch files removed when the test ends.
#![allow(dead_code)] // Each test binary uses part of the support module.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU32, Ordering};

use recording::cdr::CdrWriter;
use recording::{RecordedScan, ScanGeometry};

/// A scratch file path, removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(name: &str) -> Self {
        static NEXT: AtomicU32 = AtomicU32::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("dt_rec_{}_{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir.join(name))
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    /// A sibling scratch path in the same directory.
    pub fn sibling(&self, name: &str) -> PathBuf {
        self.0.with_file_name(name)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if let Some(dir) = self.0.parent() {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// `n` scans of `beams` beams: distinct ranges per scan, with +inf, -inf,
/// NaN (with a payload), 0 and sub-normal values among them, and geometry
/// that changes from scan to scan.
pub fn scans(n: usize, beams: usize) -> Vec<RecordedScan> {
    (0..n)
        .map(|i| {
            let ranges = (0..beams)
                .map(|b| match (i + b) % 11 {
                    0 => f32::INFINITY,
                    1 => f32::NEG_INFINITY,
                    2 => f32::from_bits(0x7fc0_1234),
                    3 => 0.0,
                    4 => f32::from_bits(1),
                    _ => 0.1 + (i * beams + b) as f32 * 0.001,
                })
                .collect();
            RecordedScan {
                stamp_ns: 1_700_000_000_000_000_000 + i as u64 * 100_000_000 + 7,
                frame_id: "laser".into(),
                geometry: ScanGeometry {
                    beam_count: beams,
                    angle_min: -2.0 + i as f32 * 1e-3,
                    angle_increment: 4.0 / beams as f32,
                    range_min: 0.05,
                    range_max: 11.0 + i as f32,
                    scan_time: 0.1,
                    time_increment: 1e-5,
                },
                ranges,
                pose: None,
            }
        })
        .collect()
}

/// Bit patterns of ranges, for bit-identical comparisons.
pub fn bits(r: &[f32]) -> Vec<u32> {
    r.iter().map(|v| v.to_bits()).collect()
}

/// A ROS 1 `sensor_msgs/LaserScan` serialized as ROS 1 does.
pub fn ros1_laser_scan(scan: &RecordedScan, seq: u32, intensities: usize) -> Vec<u8> {
    let ls = scan.to_laser_scan();
    let mut w = CdrWriter::ros1();
    w.u32(seq);
    w.u32(ls.header.stamp.sec as u32);
    w.u32(ls.header.stamp.nanosec);
    w.string(&ls.header.frame_id);
    for v in [
        ls.angle_min,
        ls.angle_max,
        ls.angle_increment,
        ls.time_increment,
        ls.scan_time,
        ls.range_min,
        ls.range_max,
    ] {
        w.f32(v);
    }
    w.f32_seq(&ls.ranges);
    w.f32_seq(&vec![1.0; intensities]);
    w.into_bytes()
}

pub const LASER_SCAN_MD5: &str = "90c7ef2dc6895d81024acba2ac42f369";

/// One header field: `u32` length, `name=value`.
fn field(name: &str, value: &[u8]) -> Vec<u8> {
    let mut f = ((name.len() + 1 + value.len()) as u32)
        .to_le_bytes()
        .to_vec();
    f.extend_from_slice(name.as_bytes());
    f.push(b'=');
    f.extend_from_slice(value);
    f
}

/// One record: header of `fields`, then `data`.
pub fn record(fields: &[(&str, Vec<u8>)], data: &[u8]) -> Vec<u8> {
    let header: Vec<u8> = fields.iter().flat_map(|(n, v)| field(n, v)).collect();
    let mut r = (header.len() as u32).to_le_bytes().to_vec();
    r.extend_from_slice(&header);
    r.extend_from_slice(&(data.len() as u32).to_le_bytes());
    r.extend_from_slice(data);
    r
}

fn time(stamp_ns: u64) -> Vec<u8> {
    let mut t = ((stamp_ns / 1_000_000_000) as u32).to_le_bytes().to_vec();
    t.extend_from_slice(&((stamp_ns % 1_000_000_000) as u32).to_le_bytes());
    t
}

/// A connection of a fixture bag.
pub struct Conn {
    pub topic: String,
    pub type_name: String,
    pub md5sum: String,
}

impl Conn {
    pub fn scan(topic: &str) -> Self {
        Self {
            topic: topic.into(),
            type_name: "sensor_msgs/LaserScan".into(),
            md5sum: LASER_SCAN_MD5.into(),
        }
    }

    fn record(&self, id: u32) -> Vec<u8> {
        let data: Vec<u8> = [
            field("topic", self.topic.as_bytes()),
            field("type", self.type_name.as_bytes()),
            field("md5sum", self.md5sum.as_bytes()),
            field("message_definition", b"(elided in this fixture)"),
            field("callerid", b"/fixture"),
        ]
        .concat();
        record(
            &[
                ("op", vec![0x07]),
                ("conn", id.to_le_bytes().to_vec()),
                ("topic", self.topic.as_bytes().to_vec()),
            ],
            &data,
        )
    }
}

/// A message of a fixture bag: connection, stamp, serialized bytes.
pub struct Msg {
    pub conn: u32,
    pub stamp_ns: u64,
    pub data: Vec<u8>,
}

/// Builds a bag 2.0 file: the bag header (padded to 4096 bytes as
/// `rosbag` pads it), chunks of `per_chunk` messages (each chunk holding
/// the connection records of its first use, followed by its index data
/// records), then the index section (connections and chunk infos) whose
/// position the bag header points to. `closed: false` leaves `index_pos`
/// 0 and no index section, as a recorder that died leaves it.
pub fn bag(conns: &[Conn], msgs: &[Msg], per_chunk: usize, closed: bool) -> Vec<u8> {
    let mut body = Vec::new();
    let mut chunk_infos = Vec::new();
    let mut declared = vec![false; conns.len()];
    let base = 13 + 4096;
    for group in msgs.chunks(per_chunk.max(1)) {
        let chunk_pos = base + body.len();
        let mut data = Vec::new();
        let mut index: Vec<(u32, u64, u32)> = Vec::new();
        for m in group {
            if !declared[m.conn as usize] {
                declared[m.conn as usize] = true;
                data.extend(conns[m.conn as usize].record(m.conn));
            }
            index.push((m.conn, m.stamp_ns, data.len() as u32));
            data.extend(record(
                &[
                    ("op", vec![0x02]),
                    ("conn", m.conn.to_le_bytes().to_vec()),
                    ("time", time(m.stamp_ns)),
                ],
                &m.data,
            ));
        }
        body.extend(record(
            &[
                ("op", vec![0x05]),
                ("compression", b"none".to_vec()),
                ("size", (data.len() as u32).to_le_bytes().to_vec()),
            ],
            &data,
        ));
        let mut counts = Vec::new();
        for c in 0..conns.len() as u32 {
            let entries: Vec<&(u32, u64, u32)> = index.iter().filter(|e| e.0 == c).collect();
            if entries.is_empty() {
                continue;
            }
            let d: Vec<u8> = entries
                .iter()
                .flat_map(|(_, t, off)| [time(*t), off.to_le_bytes().to_vec()].concat())
                .collect();
            body.extend(record(
                &[
                    ("op", vec![0x04]),
                    ("ver", 1u32.to_le_bytes().to_vec()),
                    ("conn", c.to_le_bytes().to_vec()),
                    ("count", (entries.len() as u32).to_le_bytes().to_vec()),
                ],
                &d,
            ));
            counts.push((c, entries.len() as u32));
        }
        let start = group.iter().map(|m| m.stamp_ns).min().unwrap_or(0);
        let end = group.iter().map(|m| m.stamp_ns).max().unwrap_or(0);
        chunk_infos.push((chunk_pos as u64, start, end, counts));
    }
    let index_pos = if closed {
        (base + body.len()) as u64
    } else {
        0
    };
    if closed {
        for (i, c) in conns.iter().enumerate() {
            body.extend(c.record(i as u32));
        }
        for (pos, start, end, counts) in &chunk_infos {
            let d: Vec<u8> = counts
                .iter()
                .flat_map(|(c, n)| [c.to_le_bytes(), n.to_le_bytes()].concat())
                .collect();
            body.extend(record(
                &[
                    ("op", vec![0x06]),
                    ("ver", 1u32.to_le_bytes().to_vec()),
                    ("chunk_pos", pos.to_le_bytes().to_vec()),
                    ("start_time", time(*start)),
                    ("end_time", time(*end)),
                    ("count", (counts.len() as u32).to_le_bytes().to_vec()),
                ],
                &d,
            ));
        }
    }
    let mut header = record(
        &[
            ("op", vec![0x03]),
            ("index_pos", index_pos.to_le_bytes().to_vec()),
            ("conn_count", (conns.len() as u32).to_le_bytes().to_vec()),
            (
                "chunk_count",
                (chunk_infos.len() as u32).to_le_bytes().to_vec(),
            ),
        ],
        &[],
    );
    // rosbag pads the bag header record to 4096 bytes with spaces.
    let pad = 4096 - header.len();
    let data_len_at = header.len() - 4;
    header[data_len_at..].copy_from_slice(&(pad as u32).to_le_bytes());
    header.extend(std::iter::repeat_n(b' ', pad));
    let mut out = b"#ROSBAG V2.0\n".to_vec();
    out.extend(header);
    out.extend(body);
    out
}

/// The messages of `scans` on connection `conn`.
pub fn scan_msgs(scans: &[RecordedScan], conn: u32) -> Vec<Msg> {
    scans
        .iter()
        .enumerate()
        .map(|(i, s)| Msg {
            conn,
            stamp_ns: s.stamp_ns,
            data: ros1_laser_scan(s, i as u32, 0),
        })
        .collect()
}

/// A CARMEN `FLASER`/`RLASER` line.
pub fn flaser(name: &str, ranges: &[f32], pose: [f64; 3], odom: [f64; 3], stamp: &str) -> String {
    let r: Vec<String> = ranges.iter().map(|r| format!("{r}")).collect();
    format!(
        "{name} {} {} {} {} {} {} {} {} {stamp} fixturehost 0.5\n",
        ranges.len(),
        r.join(" "),
        pose[0],
        pose[1],
        pose[2],
        odom[0],
        odom[1],
        odom[2]
    )
}
