//! Property tests: the decoders take arbitrary bytes without panicking,
//! and LaserScans round-trip bit for bit.

use proptest::prelude::*;
use recording::ros2::{
    CdrMessage, Header, LaserScan, Occupancy, OccupancyGrid, Status, Time, Truth, WeightsVersion,
};

fn decode_all(bytes: &[u8]) {
    let _ = LaserScan::decode(bytes);
    let _ = OccupancyGrid::decode(bytes);
    let _ = Occupancy::decode(bytes);
    let _ = Truth::decode(bytes);
    let _ = WeightsVersion::decode(bytes);
    let _ = Status::decode(bytes);
    let _ = recording::rosbag1::decode_laser_scan(bytes);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(4000))]

    #[test]
    fn decoders_never_panic_on_arbitrary_bytes(body in proptest::collection::vec(any::<u8>(), 0..600)) {
        decode_all(&body);
        // The same bytes behind a valid encapsulation header reach the fields.
        let mut framed = vec![0, 1, 0, 0];
        framed.extend_from_slice(&body);
        decode_all(&framed);
    }

    #[test]
    fn corrupted_valid_messages_never_panic(
        ranges in proptest::collection::vec(any::<f32>(), 0..40),
        flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6),
        cut in any::<usize>(),
    ) {
        let scan = LaserScan {
            header: Header { stamp: Time { sec: 5, nanosec: 6 }, frame_id: "laser".into() },
            ranges: ranges.clone(),
            ..LaserScan::default()
        };
        let mut bytes = scan.encode();
        let back = LaserScan::decode(&bytes).unwrap();
        let expect: Vec<u32> = ranges.iter().map(|r| r.to_bits()).collect();
        let got: Vec<u32> = back.ranges.iter().map(|r| r.to_bits()).collect();
        prop_assert_eq!(got, expect);
        for (at, v) in flips {
            let n = bytes.len();
            bytes[at % n] ^= v;
        }
        decode_all(&bytes);
        decode_all(&bytes[..cut % (bytes.len() + 1)]);
    }
}
