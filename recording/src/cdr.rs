//! The CDR wire format ROS 2 messages travel in: XCDR1 ("plain CDR"),
//! little-endian, as rmw implementations and `ros2 bag` write it.
//!
//! A message starts with a 4-byte encapsulation header `00 01 00 00`
//! (representation `CDR_LE`, options 0). Every primitive is aligned to its
//! own size (1, 2, 4 or 8 bytes) *relative to the end of that header*, with
//! zero padding. A string is a `u32` length counting its terminating NUL,
//! the bytes and the NUL; a sequence is a `u32` element count followed by
//! the elements; a fixed array is its elements alone.
//!
//! ROS 1 serializes the same primitives little-endian with no alignment,
//! no encapsulation header and strings without the NUL;
//! [`CdrWriter::ros1`] and [`CdrReader::ros1`] speak that variant.
//!
//! The reader checks every length against the bytes left before it reads,
//! so a hostile or damaged message gives a [`CdrError`] naming the field and
//! its offset, never a panic or an allocation larger than the message.

use thiserror::Error;

/// The encapsulation header every message starts with: CDR, little-endian.
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Why a CDR message cannot be decoded. Offsets count from the first byte
/// of the message, encapsulation header included.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CdrError {
    /// The message is shorter than the 4-byte encapsulation header, or the
    /// header is not little-endian plain CDR.
    #[error(
        "Unable to decode {type_name} since its CDR encapsulation header is {found:02x?} (expected 00 01 00 00: little-endian XCDR1)"
    )]
    BadEncapsulation {
        type_name: &'static str,
        found: Vec<u8>,
    },
    /// A field needs more bytes than the message has left.
    #[error(
        "Unable to decode {type_name} since field `{field}` at byte {offset} needs {needed} bytes but only {available} remain"
    )]
    Truncated {
        type_name: &'static str,
        field: &'static str,
        offset: usize,
        needed: usize,
        available: usize,
    },
    /// A sequence or string declares more elements than the rest of the
    /// message could hold.
    #[error(
        "Unable to decode {type_name} since field `{field}` at byte {offset} declares {count} elements of {element_size} bytes but only {available} bytes remain"
    )]
    BadCount {
        type_name: &'static str,
        field: &'static str,
        offset: usize,
        count: u64,
        element_size: usize,
        available: usize,
    },
    /// A string is empty (no NUL), not NUL-terminated, or not UTF-8.
    #[error(
        "Unable to decode {type_name} since string `{field}` at byte {offset} is not NUL-terminated UTF-8"
    )]
    BadString {
        type_name: &'static str,
        field: &'static str,
        offset: usize,
    },
    /// Bytes are left after the last field beyond the alignment padding
    /// (at most 3 bytes, CDR only) a writer may append.
    #[error(
        "Unable to decode {type_name} since {trailing} bytes follow its last field at byte {offset} (a message of this type ends there)"
    )]
    TrailingBytes {
        type_name: &'static str,
        offset: usize,
        trailing: usize,
    },
    /// A field's value is outside what the type allows (an enum, a count
    /// that must match another field).
    #[error("Unable to decode {type_name} since field `{field}` at byte {offset} {problem}")]
    BadValue {
        type_name: &'static str,
        field: &'static str,
        offset: usize,
        problem: String,
    },
}

/// Writes one message: the encapsulation header, then fields in order.
pub struct CdrWriter {
    buf: Vec<u8>,
    /// Where alignment counts from; `None` for ROS 1 (no alignment).
    align_base: Option<usize>,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    pub fn new() -> Self {
        Self {
            buf: ENCAPSULATION_LE.to_vec(),
            align_base: Some(ENCAPSULATION_LE.len()),
        }
    }

    /// A writer of ROS 1 serialization (no header, no alignment, no NULs).
    pub fn ros1() -> Self {
        Self {
            buf: Vec::new(),
            align_base: None,
        }
    }

    /// Whether this writes ROS 1 serialization (whose `std_msgs/Header`
    /// also carries a `seq` and unsigned seconds).
    pub fn is_ros1(&self) -> bool {
        self.align_base.is_none()
    }

    /// The finished message.
    pub fn into_bytes(self) -> Vec<u8> {
        self.buf
    }

    fn align(&mut self, n: usize) {
        if let Some(base) = self.align_base {
            while !(self.buf.len() - base).is_multiple_of(n) {
                self.buf.push(0);
            }
        }
    }

    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    pub fn i8(&mut self, v: i8) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn u64(&mut self, v: u64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A sequence's element count (a `u32`; callers keep counts below it).
    pub fn count(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    pub fn string(&mut self, s: &str) {
        let nul = self.align_base.is_some();
        self.count(s.len() + nul as usize);
        self.buf.extend_from_slice(s.as_bytes());
        if nul {
            self.buf.push(0);
        }
    }

    pub fn f32_seq(&mut self, v: &[f32]) {
        self.count(v.len());
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub fn u64_seq(&mut self, v: &[u64]) {
        self.count(v.len());
        if !v.is_empty() {
            self.align(8);
        }
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
    }

    pub fn i8_seq(&mut self, v: &[i8]) {
        self.count(v.len());
        self.buf.extend(v.iter().map(|x| *x as u8));
    }

    pub fn u8_seq(&mut self, v: &[u8]) {
        self.count(v.len());
        self.buf.extend_from_slice(v);
    }
}

/// Reads one message's fields in order, bounds-checked.
pub struct CdrReader<'a> {
    type_name: &'static str,
    /// The bytes after the encapsulation header.
    body: &'a [u8],
    pos: usize,
    /// Length of the header before `body` (4 for CDR, 0 for ROS 1).
    header_len: usize,
    /// CDR: aligned primitives, NUL-terminated strings; ROS 1: neither.
    cdr: bool,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header of `bytes`, a message of `type_name`.
    pub fn new(type_name: &'static str, bytes: &'a [u8]) -> Result<Self, CdrError> {
        // Options (bytes 2..4) carry padding hints some writers set; only
        // the representation (bytes 0..2) decides how to read.
        match bytes {
            [0x00, 0x01, _, _, body @ ..] => Ok(Self {
                type_name,
                body,
                pos: 0,
                header_len: ENCAPSULATION_LE.len(),
                cdr: true,
            }),
            _ => Err(CdrError::BadEncapsulation {
                type_name,
                found: bytes[..bytes.len().min(4)].to_vec(),
            }),
        }
    }

    /// A reader of a ROS 1 serialized message of `type_name`.
    pub fn ros1(type_name: &'static str, bytes: &'a [u8]) -> Self {
        Self {
            type_name,
            body: bytes,
            pos: 0,
            header_len: 0,
            cdr: false,
        }
    }

    /// Whether this reads ROS 1 serialization (whose `std_msgs/Header`
    /// also carries a `seq` and unsigned seconds).
    pub fn is_ros1(&self) -> bool {
        !self.cdr
    }

    /// Offset of the read position from the start of the message.
    pub fn offset(&self) -> usize {
        self.pos + self.header_len
    }

    fn remaining(&self) -> usize {
        self.body.len().saturating_sub(self.pos)
    }

    fn align(&mut self, n: usize) {
        if self.cdr {
            self.pos = self.pos.next_multiple_of(n);
        }
    }

    fn take(&mut self, field: &'static str, n: usize) -> Result<&'a [u8], CdrError> {
        if self.remaining() < n {
            return Err(CdrError::Truncated {
                type_name: self.type_name,
                field,
                offset: self.offset().min(self.body.len() + self.header_len),
                needed: n,
                available: self.remaining(),
            });
        }
        let bytes = &self.body[self.pos..self.pos + n];
        self.pos += n;
        Ok(bytes)
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N);
        let mut out = [0; N];
        out.copy_from_slice(self.take(field, N)?);
        Ok(out)
    }

    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1)?[0])
    }

    pub fn i8(&mut self, field: &'static str) -> Result<i8, CdrError> {
        Ok(self.u8(field)? as i8)
    }

    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.array(field).map(u32::from_le_bytes)
    }

    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        self.array(field).map(i32::from_le_bytes)
    }

    pub fn u64(&mut self, field: &'static str) -> Result<u64, CdrError> {
        self.array(field).map(u64::from_le_bytes)
    }

    pub fn f32(&mut self, field: &'static str) -> Result<f32, CdrError> {
        self.array(field).map(f32::from_le_bytes)
    }

    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.array(field).map(f64::from_le_bytes)
    }

    /// A sequence's element count, checked against the bytes left for
    /// elements of `element_size` bytes (after aligning to `align`).
    pub fn count(
        &mut self,
        field: &'static str,
        element_size: usize,
        align: usize,
    ) -> Result<usize, CdrError> {
        let count = self.u32(field)?;
        let offset = self.offset();
        if count > 0 {
            self.align(align);
        }
        let fits = (count as u64)
            .checked_mul(element_size as u64)
            .is_some_and(|bytes| bytes <= self.remaining() as u64);
        if !fits {
            return Err(CdrError::BadCount {
                type_name: self.type_name,
                field,
                offset: offset - 4,
                count: count as u64,
                element_size,
                available: self.remaining(),
            });
        }
        Ok(count as usize)
    }

    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let offset = self.offset();
        let len = self.count(field, 1, 1)?;
        let bytes = self.take(field, len)?;
        let bad = || CdrError::BadString {
            type_name: self.type_name,
            field,
            offset,
        };
        let text = if self.cdr {
            match bytes.split_last() {
                Some((0, text)) => text,
                _ => return Err(bad()),
            }
        } else {
            bytes
        };
        std::str::from_utf8(text)
            .map(str::to_owned)
            .map_err(|_| bad())
    }

    pub fn f32_seq(&mut self, field: &'static str) -> Result<Vec<f32>, CdrError> {
        let n = self.count(field, 4, 4)?;
        let bytes = self.take(field, n * 4)?;
        Ok(bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    }

    pub fn u64_seq(&mut self, field: &'static str) -> Result<Vec<u64>, CdrError> {
        let n = self.count(field, 8, 8)?;
        let bytes = self.take(field, n * 8)?;
        Ok(bytes
            .chunks_exact(8)
            .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
            .collect())
    }

    pub fn i8_seq(&mut self, field: &'static str) -> Result<Vec<i8>, CdrError> {
        let n = self.count(field, 1, 1)?;
        Ok(self.take(field, n)?.iter().map(|b| *b as i8).collect())
    }

    pub fn u8_seq(&mut self, field: &'static str) -> Result<Vec<u8>, CdrError> {
        let n = self.count(field, 1, 1)?;
        Ok(self.take(field, n)?.to_vec())
    }

    /// An error about the value of `field`, read just before the current offset.
    pub fn bad_value(&self, field: &'static str, offset: usize, problem: String) -> CdrError {
        CdrError::BadValue {
            type_name: self.type_name,
            field,
            offset,
            problem,
        }
    }

    /// Checks that nothing but alignment padding (CDR: up to 3 bytes)
    /// follows the last field.
    pub fn finish(self) -> Result<(), CdrError> {
        let trailing = self.remaining();
        if trailing > if self.cdr { 3 } else { 0 } {
            return Err(CdrError::TrailingBytes {
                type_name: self.type_name,
                offset: self.offset(),
                trailing,
            });
        }
        Ok(())
    }
}
