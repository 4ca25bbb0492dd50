//! DDS as ROS 2 nodes put it on the wire, over RustDDS: topic and type
//! names, QoS, a participant confined to loopback, and samples as raw CDR
//! bytes that [`recording::ros2`] encodes and decodes.
//!
//! RustDDS is used without serde types: the reader hands over each sample's
//! serialized bytes ([`RawCdr`]) and the writer sends bytes it is given, so
//! that the bridge speaks exactly the CDR that `deeptrack record` writes and
//! the Python oracles check, and a malformed sample reaches the bridge's own
//! bounds-checked decoder (counted, [`crate::bridge`]) instead of being
//! dropped inside the DDS stack.

use std::net::{IpAddr, Ipv4Addr};

use rustdds::no_key::{Decode, DeserializerAdapter, SerializerAdapter};
use rustdds::policy::{Durability, History, Reliability};
use rustdds::{
    DomainParticipant, DomainParticipantBuilder, QosPolicies, QosPolicyBuilder,
    RepresentationIdentifier, bytes::Bytes,
};
use thiserror::Error;

/// The DDS type names of the ROS 2 messages the bridge carries (ROS 2's
/// `pkg::msg::dds_::Type_` mangling of `pkg/msg/Type`).
pub const LASER_SCAN_TYPE: &str = "sensor_msgs::msg::dds_::LaserScan_";
pub const ODOMETRY_TYPE: &str = "nav_msgs::msg::dds_::Odometry_";
pub const OCCUPANCY_GRID_TYPE: &str = "nav_msgs::msg::dds_::OccupancyGrid_";
pub const FLOAT32_MULTI_ARRAY_TYPE: &str = "std_msgs::msg::dds_::Float32MultiArray_";

/// Why a ROS 2 topic name cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TopicNameError {
    /// Empty, a private `~` name, or a character ROS 2 names do not allow
    /// (letters, digits, `_` and `/` separators only; no empty component,
    /// no component starting with a digit).
    #[error(
        "Unable to use the ROS 2 topic name {0:?} since it is not a valid absolute or relative name (letters, digits, _ and /; no ~ or {{}} substitutions; no empty component or one starting with a digit)"
    )]
    Invalid(String),
}

/// The DDS topic of ROS 2 topic `name`: `rt` + the fully qualified name
/// (`/scan` → `rt/scan`). A relative name resolves in the root namespace,
/// as it does for a node started without `__ns`.
pub fn dds_topic_name(name: &str) -> Result<String, TopicNameError> {
    let bad = || TopicNameError::Invalid(name.to_owned());
    let relative = name.strip_prefix('/').unwrap_or(name);
    let valid = !relative.is_empty()
        && relative.split('/').all(|part| {
            !part.is_empty()
                && !part.starts_with(|c: char| c.is_ascii_digit())
                && part.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        });
    if !valid {
        return Err(bad());
    }
    Ok(format!("rt/{relative}"))
}

/// What the scan and odometry readers ask for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InputQos {
    /// ROS 2's `SensorDataQoS`: best effort, volatile, keep last 5. Matches
    /// any writer; a lost sample is not resent (a newer scan is coming).
    SensorData,
    /// Reliable, volatile, keep last 10 (ROS 2's default): needs a reliable
    /// writer, and lost samples are resent.
    Reliable,
}

impl InputQos {
    pub fn policies(self) -> QosPolicies {
        let builder = QosPolicyBuilder::new().durability(Durability::Volatile);
        match self {
            InputQos::SensorData => builder
                .reliability(Reliability::BestEffort)
                .history(History::KeepLast { depth: 5 }),
            InputQos::Reliable => builder
                .reliability(Reliability::Reliable {
                    max_blocking_time: rustdds::Duration::from_millis(100),
                })
                .history(History::KeepLast { depth: 10 }),
        }
        .build()
    }
}

/// The grid writers' QoS: reliable and transient-local, keep last 10. A
/// transient-local writer matches volatile readers and rviz2's Map display
/// (transient local by default) alike, and a late subscriber gets the
/// latest grids at once.
pub fn output_qos() -> QosPolicies {
    QosPolicyBuilder::new()
        .reliability(Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(100),
        })
        .durability(Durability::TransientLocal)
        .history(History::KeepLast { depth: 10 })
        .build()
}

/// A DDS participant on `domain_id`. With `loopback`, it uses the loopback
/// interface only: RustDDS then joins and sends no multicast (it uses only
/// interfaces that are multicast-capable and listed; Linux's `lo` is not
/// multicast-capable), advertises only 127.0.0.1 locators, and finds peers
/// by unicast SPDP to the well-known ports of participants 0..12 on
/// 127.0.0.1. Its sockets still bind the wildcard address (RustDDS has no
/// setting for that), so a datagram another host sends to one of its ports
/// would be received; it sends none off the machine.
pub fn participant(
    domain_id: u16,
    loopback: bool,
) -> Result<DomainParticipant, rustdds::dds::CreateError> {
    let mut builder = DomainParticipantBuilder::new(domain_id).same_host_loopback(true);
    if loopback {
        builder = builder.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
    }
    builder.build()
}

/// One sample's serialized bytes, encapsulation header included (as
/// [`recording::ros2::CdrMessage::decode`] takes them).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCdr(pub Vec<u8>);

/// Never fails: a sample becomes its bytes.
#[derive(Debug, Clone, Copy)]
pub struct RawDecoder;

/// Nothing can go wrong copying bytes; the type only satisfies RustDDS.
#[derive(Debug, Error)]
#[error("Unable to decode a sample since raw bytes cannot fail")]
pub struct NeverError;

impl<'de> Decode<'de, RawCdr> for RawDecoder {
    type Error = NeverError;

    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> Result<RawCdr, NeverError> {
        // The supported encodings (RawAdapter) are the two plain CDRs;
        // the header says which, as the sender's did.
        let representation = if encoding == RepresentationIdentifier::CDR_LE {
            [0x00, 0x01]
        } else {
            [0x00, 0x00]
        };
        let mut bytes = Vec::with_capacity(4 + input_bytes.len());
        bytes.extend_from_slice(&representation);
        bytes.extend_from_slice(&[0, 0]);
        bytes.extend_from_slice(input_bytes);
        Ok(RawCdr(bytes))
    }
}

/// Hands the reader every sample as [`RawCdr`]: plain CDR in either byte
/// order (a big-endian one is then refused, and counted, by the decoder).
pub struct RawAdapter;

impl DeserializerAdapter<RawCdr> for RawAdapter {
    type Error = NeverError;
    type Decoded = RawCdr;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &[
            RepresentationIdentifier::CDR_LE,
            RepresentationIdentifier::CDR_BE,
        ]
    }

    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

impl rustdds::no_key::DefaultDecoder<RawCdr> for RawAdapter {
    type Decoder = RawDecoder;
    const DECODER: RawDecoder = RawDecoder;
}

/// Sends [`RawCdr`] bytes as little-endian CDR: RustDDS writes the
/// encapsulation header itself, so the message's own is left off.
impl SerializerAdapter<RawCdr> for RawAdapter {
    type Error = NeverError;

    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }

    fn to_bytes(value: &RawCdr) -> Result<Bytes, NeverError> {
        Ok(Bytes::copy_from_slice(value.0.get(4..).unwrap_or_default()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_names_map_to_rt_topics() {
        assert_eq!(dds_topic_name("/scan").unwrap(), "rt/scan");
        assert_eq!(dds_topic_name("scan").unwrap(), "rt/scan");
        assert_eq!(
            dds_topic_name("/deeptrack/occupancy").unwrap(),
            "rt/deeptrack/occupancy"
        );
        for bad in [
            "", "/", "~/scan", "/a//b", "/9lives", "/scan/", "/sc an", "{node}/x",
        ] {
            assert_eq!(
                dds_topic_name(bad),
                Err(TopicNameError::Invalid(bad.into())),
                "{bad:?}"
            );
        }
    }

    #[test]
    fn raw_bytes_keep_their_header_and_lose_it_on_the_wire() {
        let body = [1u8, 2, 3, 4, 5];
        let RawCdr(bytes) = RawDecoder
            .decode_bytes(&body, RepresentationIdentifier::CDR_LE)
            .unwrap();
        assert_eq!(bytes, [0, 1, 0, 0, 1, 2, 3, 4, 5]);
        let wire = <RawAdapter as SerializerAdapter<RawCdr>>::to_bytes(&RawCdr(bytes)).unwrap();
        assert_eq!(&wire[..], &body);
    }
}
