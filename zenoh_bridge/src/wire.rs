//! What one Zenoh sample carries: a 40-byte header, then the message's own
//! bytes exactly as they lie in shared memory (no re-encoding), with its
//! trailing zero bytes cut off — a 50×50 grid's answer uses 20 KiB of its
//! 128 KiB message, and the receiver zero-fills the rest again.
//!
//! The header names the build: a wire version, the payload's type and size
//! as this build lays it out, and the topic. A bridge built from another
//! version of the message types is refused with an error that says which
//! part differs, never misread.
//!
//! Header layout (little-endian):
//!
//! | bytes | field |
//! |---|---|
//! | 0..4 | magic `DTZB` |
//! | 4..6 | wire version ([`WIRE_VERSION`]) |
//! | 6 | topic (index in [`Topic::ALL`]) |
//! | 7 | zero |
//! | 8..16 | layout fingerprint of the payload type ([`fingerprint`]) |
//! | 16..20 | payload bytes that follow |
//! | 20..24 | the payload type's full size |
//! | 24..32 | sending bridge's run id |
//! | 32..40 | sending bridge's sample counter on this key (from 1) |

use std::mem::{MaybeUninit, size_of};

use common::ipc::{Topic, TopicPayload};
use common::msg::{OccupancyMsg, ScanMsg, StatusMsg, TruthMsg, WeightsMsg};
use thiserror::Error;

/// Bumped whenever the header changes meaning.
pub const WIRE_VERSION: u16 = 1;
const MAGIC: [u8; 4] = *b"DTZB";
/// Header bytes before the payload.
pub const HEADER_LEN: usize = 40;

/// A message type whose bytes may cross the wire as they are.
///
/// # Safety
/// Every bit pattern of `size_of::<Self>()` bytes must be a valid value
/// (integers, floats and arrays of them only; no references, `bool`s or
/// enums), so that bytes from another process can become one, and the
/// first [`Self::WIRE_LEN`] bytes must hold no padding.
pub unsafe trait WirePayload: TopicPayload + Copy {
    /// Where the last field ends: the bytes that cross (a type may end in
    /// padding up to its alignment, which is never read).
    const WIRE_LEN: usize;
}

/// Implements [`WirePayload`] for a message whose last field is `$last`.
macro_rules! wire_payload {
    ($($ty:ty => $last:ident),+ $(,)?) => {$(
        // SAFETY: a `#[repr(C)]` struct of integers, floats and arrays of
        // them (common::msg), laid out without gaps between fields; any
        // bytes are a valid value, and `WIRE_LEN` stops at its last field.
        unsafe impl WirePayload for $ty {
            const WIRE_LEN: usize = std::mem::offset_of!($ty, $last) + {
                const fn size_of_field<T>(_: *const T) -> usize {
                    size_of::<T>()
                }
                let m = std::mem::MaybeUninit::<$ty>::uninit();
                // SAFETY: only the field's address is taken, nothing is read.
                size_of_field(unsafe { &raw const (*m.as_ptr()).$last })
            };
        }
    )+};
}

wire_payload! {
    ScanMsg => ranges,
    TruthMsg => cells,
    OccupancyMsg => forecast,
    WeightsMsg => initial_belief,
    StatusMsg => refused_samples,
}

/// The layout this build gives `T`: FNV-1a over its type path and size, so
/// a renamed, resized or re-typed message does not match.
pub fn fingerprint<T: WirePayload>() -> u64 {
    let mut hash = 0xcbf2_9ce4_8422_2325u64;
    let size = (size_of::<T>() as u64).to_le_bytes();
    for b in std::any::type_name::<T>().bytes().chain(size) {
        hash ^= u64::from(b);
        hash = hash.wrapping_mul(0x0100_0000_01b3);
    }
    hash
}

/// The message's bytes as they lie in memory, up to its last field.
pub fn bytes_of<T: WirePayload>(msg: &T) -> &[u8] {
    // SAFETY: `msg` is a valid, initialised `T`; its first `WIRE_LEN`
    // bytes are fields, not padding (WirePayload's contract), and the
    // slice lives as long as `msg`.
    unsafe { std::slice::from_raw_parts((msg as *const T).cast::<u8>(), T::WIRE_LEN) }
}

/// Who sent a sample, and its place in that sender's stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin {
    /// The sending bridge's run id.
    pub run_id: u64,
    /// Its counter on this key, from 1.
    pub counter: u64,
}

/// Encodes `msg` for `T`'s topic: header, then its bytes up to the last
/// non-zero one.
pub fn encode<T: WirePayload>(msg: &T, origin: Origin) -> Vec<u8> {
    let bytes = bytes_of(msg);
    let used = bytes.iter().rposition(|b| *b != 0).map_or(0, |i| i + 1);
    let mut out = Vec::with_capacity(HEADER_LEN + used);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&WIRE_VERSION.to_le_bytes());
    out.push(topic_index(T::TOPIC));
    out.push(0);
    out.extend_from_slice(&fingerprint::<T>().to_le_bytes());
    out.extend_from_slice(&(used as u32).to_le_bytes());
    out.extend_from_slice(&(size_of::<T>() as u32).to_le_bytes());
    out.extend_from_slice(&origin.run_id.to_le_bytes());
    out.extend_from_slice(&origin.counter.to_le_bytes());
    out.extend_from_slice(&bytes[..used]);
    out
}

fn topic_index(topic: Topic) -> u8 {
    Topic::ALL
        .iter()
        .position(|t| *t == topic)
        .unwrap_or(u8::MAX as usize) as u8
}

/// Why a received sample was refused: the sender is not a deeptrack
/// bridge of this build.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum DecodeError {
    /// Shorter than the header, or without the magic bytes.
    #[error("Unable to read the sample since it is not a deeptrack bridge sample ({len} bytes)")]
    NotDeeptrack { len: usize },
    /// Another wire version.
    #[error(
        "Unable to read the sample since its sender speaks wire version {theirs} and this bridge {ours}: run bridges of one release"
    )]
    WireVersion { theirs: u16, ours: u16 },
    /// Another topic's message on this key.
    #[error("Unable to read the sample since it carries topic #{theirs} where {ours} was expected")]
    Topic { theirs: u8, ours: &'static str },
    /// The payload type is laid out differently in the sender's build.
    #[error(
        "Unable to read the sample since the sender's {topic} message is {theirs_size} bytes with layout {theirs:016x} and this build's is {ours_size} bytes with layout {ours:016x}: run bridges of one release"
    )]
    Layout {
        topic: &'static str,
        theirs: u64,
        theirs_size: u32,
        ours: u64,
        ours_size: u32,
    },
    /// The payload length does not match the header, or exceeds the type.
    #[error(
        "Unable to read the sample since it holds {got} payload bytes where its header says {said} (at most {max})"
    )]
    Length { got: usize, said: usize, max: usize },
}

/// A decoded sample: where it came from and the payload bytes.
#[derive(Debug)]
pub struct Decoded<'a> {
    pub origin: Origin,
    /// The message's leading bytes; the rest of it is zero.
    pub payload: &'a [u8],
}

/// Checks a sample meant for `T`'s topic and returns its payload.
pub fn decode<T: WirePayload>(sample: &[u8]) -> Result<Decoded<'_>, DecodeError> {
    if sample.len() < HEADER_LEN || sample[..4] != MAGIC {
        return Err(DecodeError::NotDeeptrack { len: sample.len() });
    }
    let u16_at = |i: usize| u16::from_le_bytes([sample[i], sample[i + 1]]);
    let u32_at = |i: usize| u32::from_le_bytes(sample[i..i + 4].try_into().expect("4 bytes"));
    let u64_at = |i: usize| u64::from_le_bytes(sample[i..i + 8].try_into().expect("8 bytes"));
    let version = u16_at(4);
    if version != WIRE_VERSION {
        return Err(DecodeError::WireVersion {
            theirs: version,
            ours: WIRE_VERSION,
        });
    }
    if sample[6] != topic_index(T::TOPIC) {
        return Err(DecodeError::Topic {
            theirs: sample[6],
            ours: T::TOPIC.name(),
        });
    }
    let (theirs, theirs_size) = (u64_at(8), u32_at(20));
    if theirs != fingerprint::<T>() || theirs_size as usize != size_of::<T>() {
        return Err(DecodeError::Layout {
            topic: T::TOPIC.name(),
            theirs,
            theirs_size,
            ours: fingerprint::<T>(),
            ours_size: size_of::<T>() as u32,
        });
    }
    let said = u32_at(16) as usize;
    let payload = &sample[HEADER_LEN..];
    if payload.len() != said || said > T::WIRE_LEN {
        return Err(DecodeError::Length {
            got: payload.len(),
            said,
            max: T::WIRE_LEN,
        });
    }
    Ok(Decoded {
        origin: Origin {
            run_id: u64_at(24),
            counter: u64_at(32),
        },
        payload,
    })
}

/// Writes a decoded payload into `slot`: its bytes, then zeros.
pub fn fill<'a, T: WirePayload>(slot: &'a mut MaybeUninit<T>, payload: &[u8]) -> &'a mut T {
    let len = payload.len().min(size_of::<T>());
    let dst = slot.as_mut_ptr().cast::<u8>();
    // SAFETY: `dst` points to `size_of::<T>()` writable bytes that nothing
    // else borrows; `len` bytes are copied and the remaining ones zeroed,
    // so every byte is written, and any bytes are a valid `T`
    // (`WirePayload`'s contract).
    unsafe {
        std::ptr::copy_nonoverlapping(payload.as_ptr(), dst, len);
        dst.add(len).write_bytes(0, size_of::<T>() - len);
        slot.assume_init_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn zeroed<T: WirePayload>() -> Box<T> {
        // SAFETY: any bytes, zeros included, are a valid `T` (WirePayload).
        unsafe { Box::new_zeroed().assume_init() }
    }

    const ORIGIN: Origin = Origin {
        run_id: 0xfeed,
        counter: 7,
    };

    #[test]
    fn a_message_crosses_with_its_bytes_and_trailing_zeros_cut() {
        let mut scan = zeroed::<ScanMsg>();
        scan.seq = 42;
        scan.beam_count = 3;
        scan.ranges[..3].copy_from_slice(&[1.0, 2.0, 3.5]);
        let wire = encode(&*scan, ORIGIN);
        // Up to the last non-zero byte: the third range.
        let used = std::mem::offset_of!(ScanMsg, ranges) + 3 * 4;
        assert_eq!(wire.len(), HEADER_LEN + used);
        let decoded = decode::<ScanMsg>(&wire).unwrap();
        assert_eq!(decoded.origin, ORIGIN);
        // Into a slot holding garbage: the tail must come out zero again.
        let mut slot = MaybeUninit::<ScanMsg>::uninit();
        // SAFETY: writes bytes into the slot's own memory.
        unsafe {
            slot.as_mut_ptr()
                .cast::<u8>()
                .write_bytes(0xAB, size_of::<ScanMsg>())
        };
        let back = fill(&mut slot, decoded.payload);
        assert_eq!(bytes_of(back), bytes_of(&*scan));
    }

    #[test]
    fn an_all_zero_message_is_the_header_alone() {
        let wire = encode(&*zeroed::<StatusMsg>(), ORIGIN);
        assert_eq!(wire.len(), HEADER_LEN);
        assert!(decode::<StatusMsg>(&wire).unwrap().payload.is_empty());
    }

    #[test]
    fn each_mismatch_is_refused_naming_what_differs() {
        let wire = encode(&*zeroed::<OccupancyMsg>(), ORIGIN);
        let with = |i: usize, b: u8| {
            let mut w = wire.clone();
            w[i] = b;
            w
        };
        assert!(matches!(
            decode::<OccupancyMsg>(&wire[..10]),
            Err(DecodeError::NotDeeptrack { len: 10 })
        ));
        assert!(matches!(
            decode::<OccupancyMsg>(&with(0, b'X')),
            Err(DecodeError::NotDeeptrack { .. })
        ));
        let e = decode::<OccupancyMsg>(&with(4, 9)).unwrap_err();
        assert_eq!(
            e,
            DecodeError::WireVersion {
                theirs: 9,
                ours: WIRE_VERSION
            }
        );
        assert!(e.to_string().contains("wire version 9"), "{e}");
        // Occupancy bytes on the scan key.
        let e = decode::<ScanMsg>(&wire).unwrap_err();
        assert!(matches!(e, DecodeError::Topic { ours: "scan", .. }), "{e}");
        // Another build's layout (fingerprint or size).
        let e = decode::<OccupancyMsg>(&with(8, wire[8] ^ 1)).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::Layout {
                    topic: "occupancy",
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("layout"), "{e}");
        let e = decode::<OccupancyMsg>(&with(20, wire[20] ^ 1)).unwrap_err();
        assert!(matches!(e, DecodeError::Layout { .. }), "{e}");
        // A length that lies.
        let e = decode::<OccupancyMsg>(&with(16, 5)).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::Length {
                    got: 0,
                    said: 5,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn the_wire_length_stops_at_the_last_field() {
        fn check<T: WirePayload>(last_field_end: usize) {
            assert_eq!(
                T::WIRE_LEN,
                last_field_end,
                "{}",
                std::any::type_name::<T>()
            );
            assert!(size_of::<T>() - T::WIRE_LEN < std::mem::align_of::<T>());
        }
        use common::geometry::MAX_CELLS;
        use common::msg::{BELIEF_CHANNELS, MAX_BEAMS};
        use std::mem::offset_of;
        check::<ScanMsg>(offset_of!(ScanMsg, ranges) + 4 * MAX_BEAMS);
        check::<OccupancyMsg>(offset_of!(OccupancyMsg, forecast) + 4 * MAX_CELLS);
        check::<TruthMsg>(offset_of!(TruthMsg, cells) + MAX_CELLS);
        check::<StatusMsg>(offset_of!(StatusMsg, refused_samples) + 8);
        // The one that ends in 4 bytes of padding.
        check::<WeightsMsg>(
            offset_of!(WeightsMsg, initial_belief) + 4 * BELIEF_CHANNELS * MAX_CELLS,
        );
        assert_eq!(size_of::<WeightsMsg>() - WeightsMsg::WIRE_LEN, 4);
    }

    #[test]
    fn the_five_payload_types_have_five_fingerprints() {
        let mut all = vec![
            fingerprint::<ScanMsg>(),
            fingerprint::<TruthMsg>(),
            fingerprint::<OccupancyMsg>(),
            fingerprint::<WeightsMsg>(),
            fingerprint::<StatusMsg>(),
        ];
        all.sort_unstable();
        all.dedup();
        assert_eq!(all.len(), 5);
    }
}
