//! The live source's rings when it trains on several pipeline instances at
//! once (`--live-instance`, one per robot): one [`Ring`] per instance, so a
//! training window is always steps of one robot, consecutive in its own
//! stream — never a seam between two robots' scans, whose worlds and poses
//! have nothing to do with each other.
//!
//! **The drawing rule** ([`Fleet::draw_window`]): each window first picks
//! an instance uniformly among those that hold at least one whole window,
//! then a window uniformly among that instance's. Picking among windows of
//! all instances at once would weigh each robot by the steps it keeps, so a
//! robot that scans faster (or has been up longer) would drown the others;
//! per instance, every robot with data weighs the same, whatever its rate.
//! With one eligible instance no instance is drawn for, so a single
//! instance draws exactly as one ring does.
//!
//! **Held-back steps** ([`Fleet::copy_held_back`]): each ring holds back its
//! own newest `--gate-window` steps, and the gate scores on those of every
//! instance that holds that many, one after the other.

use std::ops::Range;

use common::grid::{Observation, Occupancy};
use network::warp::OdometryPose;
use rand::Rng;

use super::ring::Ring;

/// One ring per instance, and the windows drawn from each.
#[derive(Debug, Clone)]
pub struct Fleet {
    rings: Vec<Ring>,
    drawn: Vec<u64>,
}

impl Fleet {
    /// The fleet of `rings`, one per instance, in the instances' order.
    pub fn new(rings: Vec<Ring>) -> Self {
        assert!(!rings.is_empty(), "a fleet holds at least one instance");
        Self {
            drawn: vec![0; rings.len()],
            rings,
        }
    }

    pub fn ring_mut(&mut self, instance: usize) -> &mut Ring {
        &mut self.rings[instance]
    }

    /// Windows drawn so far from each instance's ring.
    pub fn drawn(&self) -> &[u64] {
        &self.drawn
    }

    /// Steps pushed into any ring since the last [`Fleet::take_fresh`].
    pub fn fresh(&self) -> u64 {
        self.rings.iter().map(Ring::fresh).sum()
    }

    /// Forgets the fresh steps of every ring.
    pub fn take_fresh(&mut self) {
        for ring in &mut self.rings {
            ring.take_fresh();
        }
    }

    /// The instances holding at least one window of `steps` steps.
    fn eligible(&self, steps: usize) -> impl Iterator<Item = usize> + '_ {
        (0..self.rings.len()).filter(move |&i| self.rings[i].window_count(steps) > 0)
    }

    /// True if some instance holds a window of `steps` steps.
    pub fn has_window(&self, steps: usize) -> bool {
        self.eligible(steps).next().is_some()
    }

    /// Draws a window by the module's rule (an instance, then one of its
    /// windows) and copies it out as [`Ring::draw_window`] does; returns the
    /// instance it came from, `None` (nothing written) if no instance holds
    /// a window.
    pub fn draw_window<R: Rng>(
        &mut self,
        rng: &mut R,
        observations: &mut [Observation],
        targets: Option<&mut [Observation]>,
        truth: Option<&mut [Occupancy]>,
        poses: Option<&mut [Option<OdometryPose>]>,
    ) -> Option<usize> {
        let steps = observations.len();
        let eligible = self.eligible(steps).count();
        let pick = match eligible {
            0 => return None,
            1 => 0,
            n => rng.random_range(0..n),
        };
        let instance = self.eligible(steps).nth(pick).expect("pick < eligible");
        let drawn = self.rings[instance].draw_window(rng, observations, targets, truth, poses);
        debug_assert!(drawn, "an eligible ring holds a window");
        self.drawn[instance] += 1;
        Some(instance)
    }

    /// Copies the held-back steps of every instance whose ring holds them
    /// all ([`Ring::copy_held_back`]), one instance after the other, into
    /// `frames` and `poses`, and returns their consecutive runs as ranges of
    /// `frames` (a run never spans two instances); `None` (nothing written)
    /// until some ring holds its held-back window. `frames` and `poses`
    /// hold at least the window times the instances.
    pub fn copy_held_back(
        &self,
        frames: &mut [Observation],
        poses: &mut [Option<OdometryPose>],
    ) -> Option<Vec<Range<usize>>> {
        let mut pieces = Vec::new();
        let mut at = 0;
        for ring in &self.rings {
            if let Some(own) = ring.copy_held_back(&mut frames[at..], &mut poses[at..]) {
                pieces.extend(own.into_iter().map(|r| r.start + at..r.end + at));
                at += ring.held_back();
            }
        }
        (at > 0).then_some(pieces)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    use crate::source::ring::{StepId, binary_bytes};

    fn grid() -> GridSpec {
        GridSpec {
            width: 4,
            height: 2,
            resolution: 1.0,
            robot_row: 1,
            robot_col: 1,
        }
    }

    /// The bytes of an observation whose visible plane encodes `tag` (8 bits).
    fn obs(tag: u64) -> Vec<u8> {
        let mut o = Observation::empty(&grid());
        for bit in 0..8 {
            o.as_slice_mut()[bit] = ((tag >> bit) & 1) as f32;
        }
        let mut bytes = vec![0; 16];
        binary_bytes(o.as_slice(), &mut bytes);
        bytes
    }

    fn tag_of(o: &Observation) -> u64 {
        (0..8).map(|b| (o.as_slice()[b] as u64) << b).sum()
    }

    /// The step `seq` of instance `robot`, tagged `robot * 64 + seq` and
    /// posed at x = the tag; `reset` starts a new segment.
    fn push_step(fleet: &mut Fleet, robot: usize, seq: u64, reset: bool) {
        let tag = robot as u64 * 64 + seq;
        let id = StepId {
            seq,
            episode: 0,
            reset,
            pose: Some(OdometryPose {
                x: tag as f64,
                y: 0.0,
                yaw: 0.0,
            }),
        };
        fleet.ring_mut(robot).push(id, &obs(tag), None);
    }

    fn push(fleet: &mut Fleet, robot: usize, seq: u64) {
        push_step(fleet, robot, seq, false);
    }

    fn fleet(instances: usize, held_back: usize) -> Fleet {
        Fleet::new(
            (0..instances)
                .map(|_| Ring::new(64, grid().cells(), false).holding_back(held_back))
                .collect(),
        )
    }

    /// Draws `draws` windows of `steps`; returns (instance, tags) of each.
    fn draw(fleet: &mut Fleet, steps: usize, draws: usize) -> Vec<(usize, Vec<u64>)> {
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mut out = vec![Observation::empty(&grid()); steps];
        let mut poses = vec![None; steps];
        (0..draws)
            .map(|_| {
                let robot = fleet
                    .draw_window(&mut rng, &mut out, None, None, Some(&mut poses))
                    .expect("a window exists");
                let tags: Vec<u64> = out.iter().map(tag_of).collect();
                let xs: Vec<u64> = poses.iter().map(|p| p.unwrap().x as u64).collect();
                assert_eq!(xs, tags, "each step keeps its own pose");
                (robot, tags)
            })
            .collect()
    }

    #[test]
    fn a_window_is_consecutive_steps_of_one_instance() {
        let mut f = fleet(3, 0);
        // Interleaved arrival, as three receiver threads push.
        for seq in 0..6 {
            for robot in 0..3 {
                push(&mut f, robot, seq);
            }
        }
        for (robot, tags) in draw(&mut f, 4, 300) {
            let base = robot as u64 * 64;
            assert!(
                tags.iter().all(|&t| t / 64 == robot as u64),
                "window {tags:?} mixes instances"
            );
            assert!(
                tags.windows(2).all(|w| w[1] == w[0] + 1) && tags[0] - base <= 2,
                "window {tags:?} is not consecutive steps of instance {robot}"
            );
        }
        assert_eq!(f.drawn().iter().sum::<u64>(), 300);
    }

    #[test]
    fn every_instance_with_a_window_weighs_the_same_however_much_it_holds() {
        let mut f = fleet(3, 0);
        // Instance 0 streams 10x faster: 50 windows of 5 against 1 for
        // instance 1; instance 2 has less than a window.
        for seq in 0..54 {
            push(&mut f, 0, seq);
        }
        for seq in 0..5 {
            push(&mut f, 1, seq);
        }
        for seq in 0..3 {
            push(&mut f, 2, seq);
        }
        let draws = 2000;
        let windows = draw(&mut f, 5, draws);
        let from = |robot| windows.iter().filter(|(r, _)| *r == robot).count();
        assert_eq!(from(2), 0, "an instance without a window is never drawn");
        // Uniform over the two eligible instances: 1000 each, binomial
        // sd ≈ 22, so ±150 fails only if the rule is not uniform.
        for robot in [0, 1] {
            assert!(
                from(robot).abs_diff(draws / 2) < 150,
                "instance {robot}: {} of {draws}",
                from(robot)
            );
        }
        assert_eq!(
            f.drawn(),
            &[from(0) as u64, from(1) as u64, 0],
            "the counters count the draws"
        );
        // Instance 1's only window, whenever it is drawn.
        assert!(
            windows
                .iter()
                .filter(|(r, _)| *r == 1)
                .all(|(_, t)| t == &[64, 65, 66, 67, 68])
        );
    }

    #[test]
    fn a_single_instance_draws_as_its_ring_does() {
        let mut f = fleet(1, 0);
        let mut ring = Ring::new(64, grid().cells(), false);
        for seq in 0..20 {
            push(&mut f, 0, seq);
            ring.push(
                StepId {
                    seq,
                    episode: 0,
                    reset: false,
                    pose: None,
                },
                &obs(seq),
                None,
            );
        }
        let (mut a, mut b) = (Pcg64Mcg::seed_from_u64(1), Pcg64Mcg::seed_from_u64(1));
        let mut out = vec![Observation::empty(&grid()); 5];
        for _ in 0..50 {
            assert_eq!(f.draw_window(&mut a, &mut out, None, None, None), Some(0));
            let from_fleet: Vec<u64> = out.iter().map(tag_of).collect();
            assert!(ring.draw_window(&mut b, &mut out, None, None, None));
            assert_eq!(from_fleet, out.iter().map(tag_of).collect::<Vec<_>>());
        }
    }

    #[test]
    fn fresh_steps_of_any_instance_count_and_no_window_no_draw() {
        let mut f = fleet(2, 0);
        let mut out = vec![Observation::empty(&grid()); 3];
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        assert!(!f.has_window(3));
        assert_eq!(f.draw_window(&mut rng, &mut out, None, None, None), None);
        for seq in 0..3 {
            push(&mut f, 1, seq);
        }
        assert!(f.has_window(3));
        assert_eq!(f.fresh(), 3);
        f.take_fresh();
        assert_eq!(f.fresh(), 0);
        push(&mut f, 0, 0);
        assert_eq!(f.fresh(), 1, "a step of another instance is fresh data too");
    }

    #[test]
    fn the_held_back_steps_of_every_instance_are_scored_and_never_drawn() {
        let mut f = fleet(3, 4);
        // Instance 0: 10 steps, a reset at seq 8 (inside its held-back
        // window); instance 1: 3 steps, fewer than the window; instance 2: 6.
        for seq in 0..10 {
            push_step(&mut f, 0, seq, seq == 8);
        }
        for seq in 0..3 {
            push(&mut f, 1, seq);
        }
        for seq in 0..6 {
            push(&mut f, 2, seq);
        }
        let mut frames = vec![Observation::empty(&grid()); 12];
        let mut poses = vec![None; 12];
        let pieces = f.copy_held_back(&mut frames, &mut poses).unwrap();
        // Instance 0's newest 4 (6, 7 | 8, 9), then instance 2's (2..6).
        assert_eq!(pieces, vec![0..2, 2..4, 4..8]);
        let tags: Vec<u64> = frames[..8].iter().map(tag_of).collect();
        assert_eq!(tags, [6, 7, 8, 9, 128 + 2, 128 + 3, 128 + 4, 128 + 5]);
        let xs: Vec<u64> = poses[..8].iter().map(|p| p.unwrap().x as u64).collect();
        assert_eq!(xs, tags, "each held-back step keeps its pose");
        for (robot, tags) in draw(&mut f, 2, 300) {
            match robot {
                0 => assert!(tags.iter().all(|&t| t < 6), "{tags:?}"),
                2 => assert!(tags.iter().all(|&t| t < 128 + 2), "{tags:?}"),
                _ => panic!("instance 1 holds no drawable window: {tags:?}"),
            }
        }
        // Until some ring holds its window there is nothing to score.
        let mut young = fleet(2, 4);
        push(&mut young, 1, 0);
        assert_eq!(young.copy_held_back(&mut frames, &mut poses), None);
    }
}
