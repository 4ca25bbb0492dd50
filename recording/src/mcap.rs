//! MCAP recordings: a chunked writer of CDR messages ([`crate::ros2`]) and
//! a streaming reader of a recording's scans, both on the `mcap` crate.
//!
//! # Channels
//!
//! Every channel carries CDR (`message_encoding` `cdr`) with a `ros2msg`
//! schema holding the type's full definition, so ROS 2 tools, Foxglove and
//! the Python `mcap-ros2-support` decoder open the file (profile `ros2`).
//! The recorder picks the topics; the types are:
//!
//! | type | what |
//! |---|---|
//! | `sensor_msgs/msg/LaserScan` | scans, bit for bit |
//! | `nav_msgs/msg/OccupancyGrid` | the filter's answers, percent, in the frame [`crate::ros2`] documents |
//! | `deeptrack_msgs/msg/Occupancy` | the same answers at full `f32` precision, with seq, weights version and timing |
//! | `deeptrack_msgs/msg/Truth` | simulated ground truth: objects and occupied cells |
//! | `deeptrack_msgs/msg/WeightsVersion` | weight snapshots published (version, loss, checksum) |
//! | `deeptrack_msgs/msg/Status` | the roles' status |
//!
//! The `deeptrack_msgs` schemas are self-describing (the definitions in
//! [`crate::ros2`], comments included, travel in the file).
//!
//! # Crash safety
//!
//! The writer builds each chunk in memory and hands it to the file in one
//! `write` once it reaches the chunk size (or on [`McapWriter::flush`]),
//! never seeking back, so a process killed with `kill -9` leaves every
//! chunk it completed on disk, whole. [`McapScans`] reads such a file to
//! its last complete record and then reports [`ReadEnd::Truncated`] with
//! the byte offset where the incomplete part starts.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::fs::File;
use std::io::{self, BufReader, Read};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use mcap::records::{self, Record};
use mcap::write::NoSeek;
use thiserror::Error;

use crate::cdr::CdrError;
use crate::ros2::{CdrMessage, LaserScan};
pub use crate::scan::ReadEnd;
use crate::scan::{LaserScanError, RecordedScan, TopicError, TopicInfo, choose_scan_topic};

/// The 8 bytes every MCAP file starts (and ends) with.
pub const MAGIC: &[u8; 8] = b"\x89MCAP0\r\n";

/// The schema encoding of ROS 2 `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// The message encoding of ROS 2 CDR.
pub const MESSAGE_ENCODING: &str = "cdr";

/// Writer settings.
#[derive(Debug, Clone)]
pub struct WriterOptions {
    /// Uncompressed bytes after which a chunk is closed and written: what a
    /// `kill -9` can lose at most, besides the records written since.
    pub chunk_size: u64,
    /// Chunk compression (`None`: stored as is).
    pub compression: Option<mcap::Compression>,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            chunk_size: 256 * 1024,
            compression: Some(mcap::Compression::Zstd),
        }
    }
}

/// Why a recording cannot be written.
#[derive(Debug, Error)]
pub enum WriteError {
    /// The file cannot be created.
    #[error("Unable to create the recording {path} since {source}")]
    Create { path: PathBuf, source: io::Error },
    /// The `mcap` writer failed (I/O, too many channels).
    #[error("Unable to write to the recording {path} since {source}")]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    /// A topic is already used for messages of another type.
    #[error(
        "Unable to write {type_name} on topic `{topic}` of {path} since the topic already carries {existing}"
    )]
    TopicType {
        path: PathBuf,
        topic: String,
        type_name: &'static str,
        existing: &'static str,
    },
}

/// Writes a chunked MCAP recording (module docs: crash safety).
pub struct McapWriter {
    path: PathBuf,
    inner: mcap::Writer<NoSeek<File>>,
    /// Topic → (type name, channel id).
    channels: HashMap<String, (&'static str, u16)>,
    /// Type name → schema id.
    schemas: HashMap<&'static str, u16>,
    /// Per-channel message sequence numbers.
    sequences: HashMap<u16, u32>,
}

impl McapWriter {
    /// Creates (or truncates) `path`.
    pub fn create(path: &Path, options: &WriterOptions) -> Result<Self, WriteError> {
        let file = File::create(path).map_err(|source| WriteError::Create {
            path: path.to_owned(),
            source,
        })?;
        // No seeking: chunks are buffered and written whole (module docs).
        let inner = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(options.compression)
            .chunk_size(Some(options.chunk_size))
            .disable_seeking(true)
            .create(NoSeek::new(file))
            .map_err(|source| WriteError::Mcap {
                path: path.to_owned(),
                source,
            })?;
        Ok(Self {
            path: path.to_owned(),
            inner,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            sequences: HashMap::new(),
        })
    }

    fn mcap_error(&self, source: mcap::McapError) -> WriteError {
        WriteError::Mcap {
            path: self.path.clone(),
            source,
        }
    }

    fn channel<M: CdrMessage>(&mut self, topic: &str) -> Result<u16, WriteError> {
        if let Some((existing, id)) = self.channels.get(topic) {
            if *existing != M::TYPE_NAME {
                return Err(WriteError::TopicType {
                    path: self.path.clone(),
                    topic: topic.to_owned(),
                    type_name: M::TYPE_NAME,
                    existing,
                });
            }
            return Ok(*id);
        }
        let schema = match self.schemas.get(M::TYPE_NAME) {
            Some(id) => *id,
            None => {
                let id = self
                    .inner
                    .add_schema(M::TYPE_NAME, SCHEMA_ENCODING, M::schema().as_bytes())
                    .map_err(|e| self.mcap_error(e))?;
                self.schemas.insert(M::TYPE_NAME, id);
                id
            }
        };
        let id = self
            .inner
            .add_channel(schema, topic, MESSAGE_ENCODING, &BTreeMap::new())
            .map_err(|e| self.mcap_error(e))?;
        self.channels.insert(topic.to_owned(), (M::TYPE_NAME, id));
        Ok(id)
    }

    /// Writes `msg` on `topic`, logged at `log_time_ns` (when the recorder
    /// received it) and published at `publish_time_ns`.
    pub fn write<M: CdrMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        msg: &M,
    ) -> Result<(), WriteError> {
        let channel_id = self.channel::<M>(topic)?;
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        *sequence = sequence.wrapping_add(1);
        let header = records::MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.inner
            .write_to_known_channel(&header, &msg.encode())
            .map_err(|e| self.mcap_error(e))
    }

    /// Writes a scan as `sensor_msgs/msg/LaserScan`, logged and published
    /// at its stamp.
    pub fn write_scan(&mut self, topic: &str, scan: &RecordedScan) -> Result<(), WriteError> {
        self.write(topic, scan.stamp_ns, scan.stamp_ns, &scan.to_laser_scan())
    }

    /// Closes the open chunk and writes it now (a recorder calls this
    /// periodically so that a crash loses at most that period).
    pub fn flush(&mut self) -> Result<(), WriteError> {
        self.inner.flush().map_err(|e| self.mcap_error(e))
    }

    /// Writes the last chunk, the summary and the closing magic.
    pub fn finish(mut self) -> Result<(), WriteError> {
        self.inner.finish().map_err(|e| self.mcap_error(e))?;
        Ok(())
    }
}

/// Why an MCAP recording cannot be read.
#[derive(Debug, Error)]
pub enum ReadError {
    /// The file cannot be opened or read.
    #[error("Unable to read the recording {path} since {source}")]
    Io { path: PathBuf, source: io::Error },
    /// The file does not start with [`MAGIC`].
    #[error(
        "Unable to read {path} as MCAP since it starts with {found:02x?} (expected the MCAP magic 89 4d 43 41 50 30 0d 0a)"
    )]
    BadMagic { path: PathBuf, found: Vec<u8> },
    /// A record is damaged: unparsable, a chunk whose CRC or compression
    /// fails, an unknown schema or channel.
    #[error(
        "Unable to read {path} since the record (opcode {opcode:#04x}) at byte {offset} is damaged: {source}"
    )]
    Record {
        path: PathBuf,
        offset: u64,
        opcode: u8,
        source: mcap::McapError,
    },
    /// A message refers to a channel no earlier record defined.
    #[error(
        "Unable to read {path} since the message at byte {offset} refers to channel {channel}, which no earlier record defines"
    )]
    UnknownChannel {
        path: PathBuf,
        offset: u64,
        channel: u16,
    },
    /// No scan topic could be chosen.
    #[error(transparent)]
    Topic(Box<TopicError>),
    /// A scan message does not decode.
    #[error(
        "Unable to decode scan {index} of topic `{topic}` in {path} (message at byte {offset}) since {source}"
    )]
    Decode {
        path: PathBuf,
        topic: String,
        index: u64,
        offset: u64,
        source: Box<CdrError>,
    },
    /// A message of another type than a scan does not decode.
    #[error(
        "Unable to decode message {index} ({type_name}) of topic `{topic}` in {path} (at byte {offset}) since {source}"
    )]
    DecodeMessage {
        path: PathBuf,
        topic: String,
        type_name: &'static str,
        index: u64,
        offset: u64,
        source: Box<CdrError>,
    },
    /// A scan decodes but its fields disagree.
    #[error("Unable to use scan {index} of topic `{topic}` in {path} since {source}")]
    Scan {
        path: PathBuf,
        topic: String,
        index: u64,
        source: LaserScanError,
    },
}

/// A channel as the reader knows it.
#[derive(Debug)]
struct ChannelInfo {
    topic: String,
    schema_name: String,
    schema_encoding: String,
    message_encoding: String,
}

impl ChannelInfo {
    fn is_laser_scan(&self) -> bool {
        self.is::<LaserScan>()
    }

    /// Whether the channel carries `M` in CDR with its ros2msg schema.
    fn is<M: CdrMessage>(&self) -> bool {
        self.schema_name == M::TYPE_NAME
            && self.schema_encoding == SCHEMA_ENCODING
            && self.message_encoding == MESSAGE_ENCODING
    }
}

/// A message as the walker yields it.
#[derive(Debug, Clone)]
struct RawMessage {
    topic: Arc<str>,
    log_time: u64,
    /// Byte offset of the top-level record holding it (a chunk or the message).
    offset: u64,
    data: Vec<u8>,
}

/// Walks an MCAP file's top-level records in order, decompressing chunks
/// through the `mcap` crate and yielding the messages of the channels a
/// filter accepts, each chunk's in log-time order.
struct RecordWalker {
    path: PathBuf,
    file: BufReader<File>,
    pos: u64,
    file_len: u64,
    body: Vec<u8>,
    schemas: HashMap<u16, (String, String)>,
    channels: HashMap<u16, (Arc<ChannelInfo>, Arc<str>)>,
    end: Option<ReadEnd>,
}

impl RecordWalker {
    fn open(path: &Path) -> Result<Self, ReadError> {
        let io_err = |source| ReadError::Io {
            path: path.to_owned(),
            source,
        };
        let file = File::open(path).map_err(io_err)?;
        let file_len = file.metadata().map_err(io_err)?.len();
        let mut file = BufReader::with_capacity(1 << 16, file);
        let mut magic = Vec::with_capacity(8);
        (&mut file)
            .take(8)
            .read_to_end(&mut magic)
            .map_err(io_err)?;
        if magic != MAGIC {
            return Err(ReadError::BadMagic {
                path: path.to_owned(),
                found: magic,
            });
        }
        Ok(Self {
            path: path.to_owned(),
            file,
            pos: 8,
            file_len,
            body: Vec::new(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            end: None,
        })
    }

    fn damaged(&self, offset: u64, opcode: u8, source: mcap::McapError) -> ReadError {
        ReadError::Record {
            path: self.path.clone(),
            offset,
            opcode,
            source,
        }
    }

    /// Reads the next top-level record into `self.body`: its offset and
    /// opcode, or `None` at the end (with `self.end` set).
    fn next_record(&mut self) -> Result<Option<(u64, u8)>, ReadError> {
        if self.end.is_some() {
            return Ok(None);
        }
        let offset = self.pos;
        let left = self.file_len.saturating_sub(offset);
        let truncated = ReadEnd::Truncated {
            offset,
            file_len: self.file_len,
        };
        if left < 9 {
            self.end = Some(truncated);
            return Ok(None);
        }
        let mut head = [0u8; 9];
        self.file
            .read_exact(&mut head)
            .map_err(|source| ReadError::Io {
                path: self.path.clone(),
                source,
            })?;
        let opcode = head[0];
        let len = u64::from_le_bytes([
            head[1], head[2], head[3], head[4], head[5], head[6], head[7], head[8],
        ]);
        if len > left - 9 {
            self.end = Some(truncated);
            return Ok(None);
        }
        self.body.clear();
        (&mut self.file)
            .take(len)
            .read_to_end(&mut self.body)
            .map_err(|source| ReadError::Io {
                path: self.path.clone(),
                source,
            })?;
        if self.body.len() as u64 != len {
            // The file shrank while being read.
            self.end = Some(truncated);
            return Ok(None);
        }
        self.pos += 9 + len;
        Ok(Some((offset, opcode)))
    }

    /// Learns a schema or channel; returns the message a record holds, if any.
    fn absorb(
        &mut self,
        offset: u64,
        opcode: u8,
        record: Record<'_>,
        accept: &mut dyn FnMut(&ChannelInfo) -> bool,
        out: &mut Vec<RawMessage>,
    ) -> Result<(), ReadError> {
        match record {
            Record::Schema { header, .. } => {
                self.schemas
                    .insert(header.id, (header.name, header.encoding));
            }
            Record::Channel(channel) => {
                let (schema_name, schema_encoding) = match channel.schema_id {
                    0 => (String::new(), String::new()),
                    id => self.schemas.get(&id).cloned().ok_or_else(|| {
                        self.damaged(
                            offset,
                            opcode,
                            mcap::McapError::UnknownSchema(channel.topic.clone(), id),
                        )
                    })?,
                };
                let topic: Arc<str> = Arc::from(channel.topic.as_str());
                let info = ChannelInfo {
                    topic: channel.topic,
                    schema_name,
                    schema_encoding,
                    message_encoding: channel.message_encoding,
                };
                self.channels.insert(channel.id, (Arc::new(info), topic));
            }
            Record::Message { header, data } => {
                let (info, topic) =
                    self.channels
                        .get(&header.channel_id)
                        .ok_or(ReadError::UnknownChannel {
                            path: self.path.clone(),
                            offset,
                            channel: header.channel_id,
                        })?;
                if accept(info) {
                    out.push(RawMessage {
                        topic: topic.clone(),
                        log_time: header.log_time,
                        offset,
                        data: data.into_owned(),
                    });
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// The messages of the next record (a chunk's, in log-time order), or
    /// `None` at the end of the data.
    fn next_batch(
        &mut self,
        accept: &mut dyn FnMut(&ChannelInfo) -> bool,
    ) -> Result<Option<Vec<RawMessage>>, ReadError> {
        let Some((offset, opcode)) = self.next_record()? else {
            return Ok(None);
        };
        let body = std::mem::take(&mut self.body);
        let result = self.batch_of(offset, opcode, &body, accept);
        self.body = body;
        result.map(Some)
    }

    fn batch_of(
        &mut self,
        offset: u64,
        opcode: u8,
        body: &[u8],
        accept: &mut dyn FnMut(&ChannelInfo) -> bool,
    ) -> Result<Vec<RawMessage>, ReadError> {
        let mut out = Vec::new();
        let record =
            mcap::parse_record(opcode, body).map_err(|e| self.damaged(offset, opcode, e))?;
        match record {
            Record::Chunk { header, data } => {
                let inner = mcap::read::ChunkReader::new(header, &data)
                    .map_err(|e| self.damaged(offset, opcode, e))?;
                for record in inner {
                    let record = record.map_err(|e| self.damaged(offset, opcode, e))?;
                    self.absorb(offset, opcode, record, accept, &mut out)?;
                }
                out.sort_by_key(|m| m.log_time);
            }
            Record::DataEnd(_) | Record::Footer(_) => self.end = Some(ReadEnd::Complete),
            record => self.absorb(offset, opcode, record, accept, &mut out)?,
        }
        Ok(out)
    }
}

/// Lists the topics of an MCAP recording (reading it through; a truncated
/// file lists what its complete part holds) and how the read ended.
pub fn topics(path: &Path) -> Result<(Vec<TopicInfo>, ReadEnd), ReadError> {
    let mut walker = RecordWalker::open(path)?;
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    while let Some(batch) = walker.next_batch(&mut |_| true)? {
        for m in batch {
            *counts.entry(m.topic.to_string()).or_insert(0) += 1;
        }
    }
    let mut seen = BTreeMap::new();
    for (info, _) in walker.channels.values() {
        seen.entry(info.topic.clone()).or_insert_with(|| TopicInfo {
            topic: info.topic.clone(),
            type_name: info.schema_name.clone(),
            message_encoding: info.message_encoding.clone(),
            message_count: counts.get(&info.topic).copied().unwrap_or(0),
        });
    }
    Ok((
        seen.into_values().collect(),
        walker.end.unwrap_or(ReadEnd::Complete),
    ))
}

/// Every message of type `M` in an MCAP file, whatever its topic, in the
/// order [`McapScans`] reads scans (a simulated run recorded by `deeptrack
/// record` holds its ground truth as `deeptrack_msgs/msg/Truth`), and how
/// the read ended: a truncated file gives what its complete part holds.
pub fn messages<M: CdrMessage>(path: &Path) -> Result<(Vec<M>, ReadEnd), ReadError> {
    let (messages, end) = decode_messages::<M>(path, &mut |_| true)?;
    Ok((messages.into_iter().map(|(_, m)| m).collect(), end))
}

/// Every message of type `M` on one of `topics`, with its topic, in the
/// order of [`messages`] (channels of those topics with another type are
/// skipped: the caller checks types against [`topics`] first).
pub fn topic_messages<M: CdrMessage>(
    path: &Path,
    topics: &[&str],
) -> Result<(Vec<(String, M)>, ReadEnd), ReadError> {
    decode_messages::<M>(path, &mut |c| topics.contains(&c.topic.as_str()))
}

fn decode_messages<M: CdrMessage>(
    path: &Path,
    accept: &mut dyn FnMut(&ChannelInfo) -> bool,
) -> Result<(Vec<(String, M)>, ReadEnd), ReadError> {
    let mut walker = RecordWalker::open(path)?;
    let mut out = Vec::new();
    while let Some(batch) = walker.next_batch(&mut |c| c.is::<M>() && accept(c))? {
        for m in batch {
            let decoded = M::decode(&m.data).map_err(|source| ReadError::DecodeMessage {
                path: walker.path.clone(),
                topic: m.topic.to_string(),
                type_name: M::TYPE_NAME,
                index: out.len() as u64,
                offset: m.offset,
                source: Box::new(source),
            })?;
            out.push((m.topic.to_string(), decoded));
        }
    }
    Ok((out, walker.end.unwrap_or(ReadEnd::Complete)))
}

/// The scans of one `sensor_msgs/msg/LaserScan` topic of an MCAP file, in
/// log-time order within each chunk and in file order across chunks (the
/// order a recorder writes them).
pub struct McapScans {
    walker: RecordWalker,
    topic: String,
    pending: VecDeque<RawMessage>,
    index: u64,
    /// An error was returned: the iterator is over.
    failed: bool,
}

impl McapScans {
    /// Opens `path` and chooses `topic`, or its only LaserScan topic.
    pub fn open(path: &Path, topic: Option<&str>) -> Result<Self, ReadError> {
        let (all, end) = topics(path)?;
        let topic = choose_scan_topic(
            path,
            topic,
            (&all, end),
            |t| t.type_name == LaserScan::TYPE_NAME && t.message_encoding == MESSAGE_ENCODING,
            "sensor_msgs/msg/LaserScan in cdr",
        )
        .map_err(|e| ReadError::Topic(Box::new(e)))?;
        Ok(Self {
            walker: RecordWalker::open(path)?,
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

    /// How the read ended, once the iterator has returned `None` (not
    /// after an error).
    pub fn end(&self) -> Option<ReadEnd> {
        self.walker.end
    }

    fn next_scan(&mut self) -> Result<Option<RecordedScan>, ReadError> {
        while self.pending.is_empty() {
            let topic = self.topic.as_str();
            let Some(batch) = self
                .walker
                .next_batch(&mut |c| c.topic == topic && c.is_laser_scan())?
            else {
                return Ok(None);
            };
            self.pending.extend(batch);
        }
        let Some(message) = self.pending.pop_front() else {
            return Ok(None);
        };
        let index = self.index;
        self.index += 1;
        let scan = LaserScan::decode(&message.data).map_err(|source| ReadError::Decode {
            path: self.walker.path.clone(),
            topic: self.topic.clone(),
            index,
            offset: message.offset,
            source: Box::new(source),
        })?;
        RecordedScan::from_laser_scan(&scan)
            .map(Some)
            .map_err(|source| ReadError::Scan {
                path: self.walker.path.clone(),
                topic: self.topic.clone(),
                index,
                source,
            })
    }
}

impl Iterator for McapScans {
    type Item = Result<RecordedScan, ReadError>;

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
