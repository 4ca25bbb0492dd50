//! The moving-robot mode.

use common::msg::ScanMsg;
use simulator::{PEOPLE_INDOOR_GRID, ScannerConfig, SimConfig, Simulator};

/// FNV-1a, 64 bits: a stable hash that needs no dependency.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    fn f32(&mut self, x: f32) {
        self.bytes(&x.to_bits().to_le_bytes());
    }
}

fn zeroed_scan() -> Box<ScanMsg> {
    // SAFETY: all-zero bytes are a valid ScanMsg (integers and floats only).
    unsafe { Box::new_zeroed().assume_init() }
}

/// Hash of `steps` steps of each seed (the second half after a `reset`):
/// every scan message's ranges and pose, truth raster and object state.
fn hash(config: &SimConfig, seeds: &[u64], steps: usize) -> u64 {
    let mut h = Fnv::new();
    let mut msg = zeroed_scan();
    let mut cells = vec![0u8; config.grid.cells()];
    let mut sim = Simulator::new(config.clone(), seeds[0]).unwrap();
    for &seed in seeds {
        sim.reset(seed);
        for _ in 0..steps {
            sim.scan_into_msg(&mut msg);
            sim.truth_into(&mut cells).unwrap();
            msg.ranges().iter().for_each(|&r| h.f32(r));
            h.bytes(&msg.pose.valid.to_le_bytes());
            h.bytes(&cells);
            for o in sim.objects() {
                let s = o.state();
                h.bytes(&s.id.to_le_bytes());
                s.centre.iter().chain(&s.velocity).for_each(|&x| h.f32(x));
                h.f32(s.size);
            }
            sim.step();
        }
    }
    h.0
}

#[test]
fn print_people_hashes() {
    let seeds = [0u64, 3, 77, 1_000_000_001];
    let cases = [
        ("people-indoor", SimConfig::people_indoor(PEOPLE_INDOOR_GRID)),
        (
            "people-indoor, paper scanner, noise",
            SimConfig {
                scanner: ScannerConfig {
                    noise: 0.01,
                    ..ScannerConfig::default()
                },
                ..SimConfig::people_indoor(PEOPLE_INDOOR_GRID)
            },
        ),
    ];
    for (name, config) in cases {
        println!("{name}: {:#018x}", hash(&config, &seeds, 400));
    }
}
