//! ROS 1 bag files (format 2.0): a streaming reader of `sensor_msgs/LaserScan`.
//!
//! A bag is the line `#ROSBAG V2.0\n` and then records, each
//! `header_len: u32, header, data_len: u32, data` (little-endian), the
//! header a list of `field_len: u32, name=value` fields, one of them
//! `op`, the record's kind:
//!
//! | op | record | header fields | data |
//! |---|---|---|---|
//! | 0x03 | bag header | `index_pos: u64, conn_count: u32, chunk_count: u32` | padding |
//! | 0x05 | chunk | `compression` (`none`, `bz2`, `lz4`), `size: u32` | records (connections, messages) |
//! | 0x07 | connection | `conn: u32, topic` | a connection header: `topic`, `type`, `md5sum`, `message_definition`, ... |
//! | 0x02 | message data | `conn: u32, time: u32 sec + u32 nsec` | the serialized message |
//! | 0x04 | index data | `ver, conn, count` | (time, offset) pairs |
//! | 0x06 | chunk info | `ver, chunk_pos, start_time, end_time, count` | per-connection counts |
//!
//! The reader walks the records in file order, so a bag whose writer died
//! (its `index_pos` still 0, the index section missing, a chunk cut off)
//! plays every complete chunk and then reports where it stopped. Chunks
//! must be uncompressed (`none`, what `rosbag record` writes unless asked
//! for `-j`/`--lz4`); a compressed chunk is a one-line error naming it.
//!
//! A `sensor_msgs/LaserScan` is serialized (ROS 1: little-endian, packed,
//! strings as `u32` length + bytes) as `std_msgs/Header` (`seq: u32`,
//! `stamp: u32 sec + u32 nsec`, `frame_id`), seven `float32` (angle_min,
//! angle_max, angle_increment, time_increment, scan_time, range_min,
//! range_max), then `float32[] ranges` and `float32[] intensities`.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::cdr::{CdrError, CdrReader};
use crate::ros2::{CdrMessage, LaserScan};
use crate::scan::{LaserScanError, RecordedScan, TopicError, TopicInfo, choose_scan_topic};

/// The line every bag 2.0 starts with.
pub const MAGIC: &[u8; 13] = b"#ROSBAG V2.0\n";

/// The message type this reader reads.
pub const LASER_SCAN_TYPE: &str = "sensor_msgs/LaserScan";
/// Its definition's MD5 (what `rosmsg md5 sensor_msgs/LaserScan` prints).
pub const LASER_SCAN_MD5: &str = "90c7ef2dc6895d81024acba2ac42f369";

/// Record op codes.
pub mod op {
    pub const MESSAGE_DATA: u8 = 0x02;
    pub const BAG_HEADER: u8 = 0x03;
    pub const INDEX_DATA: u8 = 0x04;
    pub const CHUNK: u8 = 0x05;
    pub const CHUNK_INFO: u8 = 0x06;
    pub const CONNECTION: u8 = 0x07;
}

pub use crate::scan::ReadEnd;

/// Why a bag cannot be read.
#[derive(Debug, Error)]
pub enum BagError {
    /// The file cannot be opened or read.
    #[error("Unable to read the bag {path} since {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The file does not start with `#ROSBAG V2.0\n`.
    #[error(
        "Unable to read {path} as a ROS 1 bag since it starts with {found:?} (expected \"#ROSBAG V2.0\\n\")"
    )]
    BadMagic { path: PathBuf, found: String },
    /// A record is malformed: bad header fields, an unknown op code, a
    /// missing field, a length past its chunk.
    #[error("Unable to read {path} since the record at byte {offset} {problem}")]
    Record {
        path: PathBuf,
        offset: u64,
        problem: String,
    },
    /// A chunk is compressed in a way this reader does not decode.
    #[error(
        "Unable to read {path} since the chunk at byte {offset} is compressed with `{compression}` (expected `none`)"
    )]
    Compression {
        path: PathBuf,
        offset: u64,
        compression: String,
    },
    /// No scan topic could be chosen.
    #[error(transparent)]
    Topic(Box<TopicError>),
    /// The chosen topic's connection says `sensor_msgs/LaserScan` but with
    /// another definition (MD5).
    #[error(
        "Unable to read topic `{topic}` of {path} since its LaserScan md5sum is {found} (expected {LASER_SCAN_MD5})"
    )]
    Md5 {
        path: PathBuf,
        topic: String,
        found: String,
    },
    /// A scan message does not deserialize.
    #[error(
        "Unable to decode scan {index} of topic `{topic}` in {path} (message record at byte {offset}) since {source}"
    )]
    Decode {
        path: PathBuf,
        topic: String,
        index: u64,
        offset: u64,
        source: Box<CdrError>,
    },
    /// A message of another type than a scan does not deserialize.
    #[error(
        "Unable to decode message {index} ({type_name}) of topic `{topic}` in {path} (record at byte {offset}) since {source}"
    )]
    DecodeMessage {
        path: PathBuf,
        topic: String,
        type_name: String,
        index: u64,
        offset: u64,
        source: Box<CdrError>,
    },
    /// A scan deserializes but its fields disagree.
    #[error("Unable to use scan {index} of topic `{topic}` in {path} since {source}")]
    Scan {
        path: PathBuf,
        topic: String,
        index: u64,
        source: LaserScanError,
    },
}

/// A connection (a topic with its type) as the reader knows it.
#[derive(Debug, Clone)]
struct Connection {
    topic: String,
    type_name: String,
    md5sum: String,
}

/// A message as the walker yields it.
struct Message {
    conn: u32,
    /// Offset of the record holding it (the chunk, for chunked messages).
    offset: u64,
    data: Vec<u8>,
}

/// The header fields of one record, by name.
struct Fields<'a>(Vec<(&'a [u8], &'a [u8])>);

impl<'a> Fields<'a> {
    /// Parses `name=value` fields, each behind a `u32` length.
    fn parse(mut bytes: &'a [u8]) -> Result<Self, String> {
        let mut fields = Vec::new();
        while !bytes.is_empty() {
            let (len, rest) = split_u32(bytes).ok_or("has a header field length cut short")?;
            if len as usize > rest.len() {
                return Err(format!(
                    "has a header field of {len} bytes with only {} left in its header",
                    rest.len()
                ));
            }
            let (field, rest) = rest.split_at(len as usize);
            let eq = field
                .iter()
                .position(|b| *b == b'=')
                .ok_or("has a header field without `=`")?;
            fields.push((&field[..eq], &field[eq + 1..]));
            bytes = rest;
        }
        Ok(Self(fields))
    }

    fn get(&self, name: &str) -> Result<&'a [u8], String> {
        self.0
            .iter()
            .find(|(n, _)| *n == name.as_bytes())
            .map(|(_, v)| *v)
            .ok_or_else(|| format!("lacks its `{name}` header field"))
    }

    fn u8(&self, name: &str) -> Result<u8, String> {
        match self.get(name)? {
            [v] => Ok(*v),
            v => Err(format!(
                "has a `{name}` field of {} bytes (expected 1)",
                v.len()
            )),
        }
    }

    fn u32(&self, name: &str) -> Result<u32, String> {
        let v = self.get(name)?;
        <[u8; 4]>::try_from(v)
            .map(u32::from_le_bytes)
            .map_err(|_| format!("has a `{name}` field of {} bytes (expected 4)", v.len()))
    }

    fn u64(&self, name: &str) -> Result<u64, String> {
        let v = self.get(name)?;
        <[u8; 8]>::try_from(v)
            .map(u64::from_le_bytes)
            .map_err(|_| format!("has a `{name}` field of {} bytes (expected 8)", v.len()))
    }

    fn string(&self, name: &str) -> Result<String, String> {
        String::from_utf8(self.get(name)?.to_vec())
            .map_err(|_| format!("has a `{name}` field that is not UTF-8"))
    }
}

fn split_u32(bytes: &[u8]) -> Option<(u32, &[u8])> {
    let (head, rest) = bytes.split_first_chunk::<4>()?;
    Some((u32::from_le_bytes(*head), rest))
}

/// One record split into header and data, from a byte slice (inside a chunk).
fn split_record(bytes: &[u8]) -> Result<(&[u8], &[u8], usize), String> {
    let (header_len, rest) = split_u32(bytes).ok_or("is cut short in its header length")?;
    if header_len as usize > rest.len() {
        return Err(format!(
            "declares a {header_len}-byte header with only {} bytes left in its chunk",
            rest.len()
        ));
    }
    let (header, rest) = rest.split_at(header_len as usize);
    let (data_len, rest) = split_u32(rest).ok_or("is cut short in its data length")?;
    if data_len as usize > rest.len() {
        return Err(format!(
            "declares {data_len} data bytes with only {} bytes left in its chunk",
            rest.len()
        ));
    }
    Ok((
        header,
        &rest[..data_len as usize],
        8 + header.len() + data_len as usize,
    ))
}

/// Walks a bag's records in file order.
struct BagWalker {
    path: PathBuf,
    file: BufReader<File>,
    pos: u64,
    file_len: u64,
    /// Where the index section starts (0 while a writer has not closed the bag).
    index_pos: u64,
    connections: HashMap<u32, Connection>,
    header: Vec<u8>,
    data: Vec<u8>,
    end: Option<ReadEnd>,
}

impl BagWalker {
    fn open(path: &Path) -> Result<Self, BagError> {
        let io_err = |source| BagError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::open(path).map_err(io_err)?;
        let file_len = file.metadata().map_err(io_err)?.len();
        let mut file = BufReader::with_capacity(1 << 16, file);
        let mut magic = Vec::with_capacity(MAGIC.len());
        (&mut file)
            .take(MAGIC.len() as u64)
            .read_to_end(&mut magic)
            .map_err(io_err)?;
        if magic != MAGIC {
            return Err(BagError::BadMagic {
                path: path.to_owned(),
                found: String::from_utf8_lossy(&magic).into_owned(),
            });
        }
        Ok(Self {
            path: path.to_owned(),
            file,
            pos: MAGIC.len() as u64,
            file_len,
            index_pos: 0,
            connections: HashMap::new(),
            header: Vec::new(),
            data: Vec::new(),
            end: None,
        })
    }

    fn bad(&self, offset: u64, problem: impl Into<String>) -> BagError {
        BagError::Record {
            path: self.path.clone(),
            offset,
            problem: problem.into(),
        }
    }

    /// Reads `n` bytes into `buf`; `false` when the file ends first.
    fn read_into(&mut self, n: u64, which: Buffer) -> Result<bool, BagError> {
        let buf = match which {
            Buffer::Header => &mut self.header,
            Buffer::Data => &mut self.data,
        };
        buf.clear();
        (&mut self.file)
            .take(n)
            .read_to_end(buf)
            .map_err(|source| BagError::Io {
                path: self.path.clone(),
                source,
            })?;
        Ok(buf.len() as u64 == n)
    }

    fn read_u32(&mut self) -> Result<Option<u32>, BagError> {
        let mut b = [0u8; 4];
        match self.file.read_exact(&mut b) {
            Ok(()) => Ok(Some(u32::from_le_bytes(b))),
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => Ok(None),
            Err(source) => Err(BagError::Io {
                path: self.path.clone(),
                source,
            }),
        }
    }

    /// Reads the next top-level record into `header`/`data`: its offset,
    /// or `None` at the end (with `end` set).
    fn next_record(&mut self) -> Result<Option<u64>, BagError> {
        if self.end.is_some() {
            return Ok(None);
        }
        let offset = self.pos;
        if self.index_pos != 0 && offset >= self.index_pos {
            // The index section repeats what the chunks hold.
            self.end = Some(ReadEnd::Complete);
            return Ok(None);
        }
        let truncated = Some(ReadEnd::Truncated {
            offset,
            file_len: self.file_len,
        });
        let left = self.file_len.saturating_sub(offset);
        let Some(header_len) = self.read_u32()? else {
            self.end = truncated;
            return Ok(None);
        };
        if header_len as u64 + 8 > left || !self.read_into(header_len as u64, Buffer::Header)? {
            self.end = truncated;
            return Ok(None);
        }
        let Some(data_len) = self.read_u32()? else {
            self.end = truncated;
            return Ok(None);
        };
        if header_len as u64 + 8 + data_len as u64 > left
            || !self.read_into(data_len as u64, Buffer::Data)?
        {
            self.end = truncated;
            return Ok(None);
        }
        self.pos += 8 + header_len as u64 + data_len as u64;
        Ok(Some(offset))
    }

    /// Handles a connection or message record (top level or in a chunk).
    fn absorb(
        &mut self,
        offset: u64,
        op_code: u8,
        fields: &Fields<'_>,
        data: &[u8],
        out: &mut Vec<Message>,
    ) -> Result<(), BagError> {
        match op_code {
            op::CONNECTION => {
                let conn = fields.u32("conn").map_err(|p| self.bad(offset, p))?;
                let topic = fields.string("topic").map_err(|p| self.bad(offset, p))?;
                let info = Fields::parse(data)
                    .map_err(|p| self.bad(offset, format!("(connection header) {p}")))?;
                let text = |name: &str| info.string(name).unwrap_or_default();
                self.connections.insert(
                    conn,
                    Connection {
                        topic,
                        type_name: text("type"),
                        md5sum: text("md5sum"),
                    },
                );
            }
            op::MESSAGE_DATA => {
                let conn = fields.u32("conn").map_err(|p| self.bad(offset, p))?;
                if !self.connections.contains_key(&conn) {
                    return Err(self.bad(
                        offset,
                        format!(
                            "is a message on connection {conn}, which no earlier record defines"
                        ),
                    ));
                }
                out.push(Message {
                    conn,
                    offset,
                    data: data.to_vec(),
                });
            }
            op::BAG_HEADER | op::INDEX_DATA | op::CHUNK_INFO => {}
            other => {
                return Err(self.bad(
                    offset,
                    format!("has op code {other:#04x} (expected 0x02..=0x07)"),
                ));
            }
        }
        Ok(())
    }

    /// The messages of the next top-level record, or `None` at the end.
    fn next_batch(&mut self) -> Result<Option<Vec<Message>>, BagError> {
        let Some(offset) = self.next_record()? else {
            return Ok(None);
        };
        let header = std::mem::take(&mut self.header);
        let data = std::mem::take(&mut self.data);
        let result = self.batch_of(offset, &header, &data);
        self.header = header;
        self.data = data;
        result.map(Some)
    }

    fn batch_of(
        &mut self,
        offset: u64,
        header: &[u8],
        data: &[u8],
    ) -> Result<Vec<Message>, BagError> {
        let fields = Fields::parse(header).map_err(|p| self.bad(offset, p))?;
        let op_code = fields.u8("op").map_err(|p| self.bad(offset, p))?;
        let mut out = Vec::new();
        match op_code {
            op::BAG_HEADER => {
                self.index_pos = fields.u64("index_pos").map_err(|p| self.bad(offset, p))?;
            }
            op::CHUNK => {
                let compression = fields
                    .string("compression")
                    .map_err(|p| self.bad(offset, p))?;
                if compression != "none" {
                    return Err(BagError::Compression {
                        path: self.path.clone(),
                        offset,
                        compression,
                    });
                }
                let size = fields.u32("size").map_err(|p| self.bad(offset, p))?;
                if size as usize != data.len() {
                    return Err(self.bad(
                        offset,
                        format!(
                            "is an uncompressed chunk of {} bytes whose `size` says {size}",
                            data.len()
                        ),
                    ));
                }
                let mut rest = data;
                while !rest.is_empty() {
                    let (h, d, used) = split_record(rest).map_err(|p| {
                        self.bad(offset, format!("(a chunk) holds a record that {p}"))
                    })?;
                    let inner = Fields::parse(h).map_err(|p| {
                        self.bad(offset, format!("(a chunk) holds a record that {p}"))
                    })?;
                    let inner_op = inner.u8("op").map_err(|p| {
                        self.bad(offset, format!("(a chunk) holds a record that {p}"))
                    })?;
                    if !matches!(inner_op, op::CONNECTION | op::MESSAGE_DATA) {
                        return Err(self.bad(
                            offset,
                            format!(
                                "(a chunk) holds a record with op code {inner_op:#04x} (expected 0x02 or 0x07)"
                            ),
                        ));
                    }
                    // Messages in a chunk are placed by the chunk's offset.
                    self.absorb(offset, inner_op, &inner, d, &mut out)?;
                    rest = &rest[used..];
                }
            }
            other => self.absorb(offset, other, &fields, data, &mut out)?,
        }
        Ok(out)
    }
}

#[derive(Clone, Copy)]
enum Buffer {
    Header,
    Data,
}

/// Lists a bag's topics with their types and message counts (reading it
/// through; a truncated bag lists its complete part), and how it ended.
pub fn topics(path: &Path) -> Result<(Vec<TopicInfo>, ReadEnd), BagError> {
    let mut walker = BagWalker::open(path)?;
    let mut counts: HashMap<u32, u64> = HashMap::new();
    while let Some(batch) = walker.next_batch()? {
        for m in batch {
            *counts.entry(m.conn).or_insert(0) += 1;
        }
    }
    let mut topics: BTreeMap<String, TopicInfo> = BTreeMap::new();
    for (conn, c) in &walker.connections {
        let t = topics.entry(c.topic.clone()).or_insert_with(|| TopicInfo {
            topic: c.topic.clone(),
            type_name: c.type_name.clone(),
            message_encoding: "ros1".to_owned(),
            message_count: 0,
        });
        t.message_count += counts.get(conn).copied().unwrap_or(0);
    }
    Ok((
        topics.into_values().collect(),
        walker.end.unwrap_or(ReadEnd::Complete),
    ))
}

/// Deserializes a ROS 1 `sensor_msgs/LaserScan` (module docs).
pub fn decode_laser_scan(bytes: &[u8]) -> Result<LaserScan, CdrError> {
    decode_ros1(LASER_SCAN_TYPE, bytes)
}

/// Deserializes a whole ROS 1 message of a type whose fields match `M`'s
/// ROS 2 definition (the [`CdrMessage`] reads ROS 1's header itself).
fn decode_ros1<M: CdrMessage>(type_name: &'static str, bytes: &[u8]) -> Result<M, CdrError> {
    let mut r = CdrReader::ros1(type_name, bytes);
    let msg = M::read(&mut r)?;
    r.finish()?;
    Ok(msg)
}

/// Every message on one of `topics` whose connection has one of the ROS 1
/// `types`, decoded as `M` (same fields), with its topic, in file order,
/// and how the read ended.
pub fn topic_messages<M: CdrMessage>(
    path: &Path,
    topics: &[&str],
    types: &[&str],
) -> Result<(Vec<(String, M)>, ReadEnd), BagError> {
    let mut walker = BagWalker::open(path)?;
    let mut out = Vec::new();
    while let Some(batch) = walker.next_batch()? {
        for m in batch {
            let Some(c) = walker.connections.get(&m.conn) else {
                continue;
            };
            if !topics.contains(&c.topic.as_str()) || !types.contains(&c.type_name.as_str()) {
                continue;
            }
            let decoded = decode_ros1::<M>(M::TYPE_NAME, &m.data).map_err(|source| {
                BagError::DecodeMessage {
                    path: walker.path.clone(),
                    topic: c.topic.clone(),
                    type_name: c.type_name.clone(),
                    index: out.len() as u64,
                    offset: m.offset,
                    source: Box::new(source),
                }
            })?;
            out.push((c.topic.clone(), decoded));
        }
    }
    Ok((out, walker.end.unwrap_or(ReadEnd::Complete)))
}

/// The `sensor_msgs/LaserScan` messages of one topic of a bag, in file order.
pub struct BagScans {
    walker: BagWalker,
    topic: String,
    pending: VecDeque<Message>,
    index: u64,
    failed: bool,
}

impl BagScans {
    /// Opens `path` and chooses `topic`, or its only LaserScan topic.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Self, BagError> {
        let (all, end) = topics(path)?;
        let topic = choose_scan_topic(
            path,
            topic,
            (&all, end),
            |t| t.type_name == LASER_SCAN_TYPE,
            "sensor_msgs/LaserScan",
        )
        .map_err(|e| BagError::Topic(Box::new(e)))?;
        Ok(Self {
            walker: BagWalker::open(path)?,
            topic,
            pending: VecDeque::new(),
            index: 0,
            failed: false,
        })
    }

    /// The topic being read.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// How the read ended, once the iterator has returned `None` (not after an error).
    pub fn end(&self) -> Option<ReadEnd> {
        self.walker.end
    }

    fn next_scan(&mut self) -> Result<Option<RecordedScan>, BagError> {
        loop {
            while let Some(m) = self.pending.pop_front() {
                let Some(c) = self.walker.connections.get(&m.conn) else {
                    continue;
                };
                if c.topic != self.topic {
                    continue;
                }
                if c.md5sum != LASER_SCAN_MD5 && c.md5sum != "*" {
                    return Err(BagError::Md5 {
                        path: self.walker.path.clone(),
                        topic: self.topic.clone(),
                        found: c.md5sum.clone(),
                    });
                }
                let index = self.index;
                self.index += 1;
                let scan = decode_laser_scan(&m.data).map_err(|source| BagError::Decode {
                    path: self.walker.path.clone(),
                    topic: self.topic.clone(),
                    index,
                    offset: m.offset,
                    source: Box::new(source),
                })?;
                return RecordedScan::from_laser_scan(&scan)
                    .map(Some)
                    .map_err(|source| BagError::Scan {
                        path: self.walker.path.clone(),
                        topic: self.topic.clone(),
                        index,
                        source,
                    });
            }
            match self.walker.next_batch()? {
                Some(batch) => self.pending.extend(batch),
                None => return Ok(None),
            }
        }
    }
}

impl Iterator for BagScans {
    type Item = Result<RecordedScan, BagError>;

    /// The next scan; after an error, `None`.
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let result = self.next_scan().transpose();
        self.failed = matches!(result, Some(Err(_)));
        result
    }
}
