//! The live source's memory: the most recent steps of the stream, cut into
//! segments of consecutive steps, from which training windows are drawn.
//!
//! A step is stored as bytes (one per cell and channel, 0 or 1: decoded
//! observations and truth rasters are binary), a quarter of its `f32` size,
//! in one preallocated buffer: pushing never allocates. When the ring is
//! full the oldest step is dropped.
//!
//! A *segment* is a run of steps the network may see as one sequence: a new
//! one starts at the first step, whenever the episode id changes, at a scan
//! flagged as a reset, at a gap in `seq` (lost scans), and after a step that
//! could not be used ([`Ring::break_segment`]). Windows never cross a
//! segment boundary.
//!
//! A ring may *hold back* its newest `W` steps ([`Ring::holding_back`]):
//! windows are drawn only from the steps before them, and
//! [`Ring::copy_held_back`] copies them out for the snapshot gate
//! (`crate::gate`). The boundary only moves forward as steps arrive, so a
//! step among the newest `W` has never been drawable: the gate scores on
//! steps no snapshot was trained on.

use std::collections::VecDeque;

use common::grid::{Observation, Occupancy};
use network::warp::OdometryPose;
use rand::Rng;

/// Where a step sits in the stream, and where the scanner was.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepId {
    pub seq: u64,
    pub episode: u64,
    /// The publisher flagged this step as the start of a new sequence.
    pub reset: bool,
    /// The scan's odometry pose, if it carried a valid one
    /// ([`OdometryPose::from_scan_pose`]).
    pub pose: Option<OdometryPose>,
}

impl StepId {
    /// True if `self` continues the stream right after `previous`.
    fn follows(&self, previous: &StepId) -> bool {
        !self.reset && self.episode == previous.episode && self.seq == previous.seq.wrapping_add(1)
    }
}

/// The byte form of binary grid values the ring stores (an observation's
/// planes, or one of them): one byte per value, 1 where it is non-zero.
pub fn binary_bytes(values: &[f32], bytes: &mut [u8]) {
    for (b, &v) in bytes.iter_mut().zip(values) {
        *b = u8::from(v != 0.0);
    }
}

/// A bounded FIFO of fixed-size byte records with a key each, preallocated:
/// pushing onto a full queue drops the oldest record.
#[derive(Debug, Clone)]
pub struct RecordQueue<K> {
    record_len: usize,
    capacity: usize,
    data: Vec<u8>,
    keys: VecDeque<K>,
    /// Slot of the front record.
    head: usize,
}

impl<K> RecordQueue<K> {
    pub fn new(capacity: usize, record_len: usize) -> Self {
        assert!(capacity > 0, "a record queue holds at least one record");
        Self {
            record_len,
            capacity,
            data: vec![0; capacity * record_len],
            keys: VecDeque::with_capacity(capacity),
            head: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.keys.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }

    fn slot(&self, index: usize) -> std::ops::Range<usize> {
        let s = (self.head + index) % self.capacity;
        s * self.record_len..(s + 1) * self.record_len
    }

    /// Appends a record and returns its bytes to fill (they hold stale data).
    /// If the queue was full, the oldest record is dropped first and its key
    /// returned.
    pub fn push_back(&mut self, key: K) -> (&mut [u8], Option<K>) {
        let dropped = if self.keys.len() == self.capacity {
            self.pop_front()
        } else {
            None
        };
        self.keys.push_back(key);
        let range = self.slot(self.keys.len() - 1);
        (&mut self.data[range], dropped)
    }

    pub fn front(&self) -> Option<(&K, &[u8])> {
        self.get(0)
    }

    /// The record `index` places behind the front.
    pub fn get(&self, index: usize) -> Option<(&K, &[u8])> {
        let key = self.keys.get(index)?;
        Some((key, &self.data[self.slot(index)]))
    }

    pub fn pop_front(&mut self) -> Option<K> {
        let key = self.keys.pop_front()?;
        self.head = (self.head + 1) % self.capacity;
        Some(key)
    }

    pub fn clear(&mut self) {
        self.keys.clear();
        self.head = 0;
    }
}

/// 0/1 bytes as 0.0/1.0 values.
fn bytes_to_values(bytes: &[u8], values: &mut [f32]) {
    for (v, &b) in values.iter_mut().zip(bytes) {
        *v = f32::from(b);
    }
}

/// A run of consecutive steps: `len` steps from absolute index `first`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Segment {
    first: u64,
    len: u64,
}

/// The most recent steps of the stream and their segments.
#[derive(Debug, Clone)]
pub struct Ring {
    cells: usize,
    supervised: bool,
    /// Steps carry a third observation channel: the behind rule's occupied
    /// cells (`--target-occupied behind`), the loss's target.
    behind: bool,
    steps: RecordQueue<StepId>,
    segments: VecDeque<Segment>,
    /// Absolute index of the front step (steps dropped so far).
    dropped: u64,
    /// The next push starts a new segment regardless of its id.
    broken: bool,
    /// Steps pushed since the last [`Ring::take_fresh`].
    fresh: u64,
    /// The newest steps never drawn ([`Ring::holding_back`]).
    held_back: usize,
}

impl Ring {
    /// A ring of `capacity` steps of `cells` cells; supervised rings keep the
    /// ground truth of every step too.
    pub fn new(capacity: usize, cells: usize, supervised: bool) -> Self {
        Self::with_layout(capacity, cells, supervised, false)
    }

    /// [`Ring::new`] whose steps also keep the behind rule's occupied
    /// channel (pushed as a third plane of the observation bytes), from
    /// which [`Ring::draw_window`] fills the loss's targets.
    pub fn with_behind_targets(capacity: usize, cells: usize) -> Self {
        Self::with_layout(capacity, cells, false, true)
    }

    fn with_layout(capacity: usize, cells: usize, supervised: bool, behind: bool) -> Self {
        let record = (2 + usize::from(behind) + usize::from(supervised)) * cells;
        Self {
            cells,
            supervised,
            behind,
            steps: RecordQueue::new(capacity, record),
            segments: VecDeque::new(),
            dropped: 0,
            broken: false,
            fresh: 0,
            held_back: 0,
        }
    }

    /// The ring whose newest `steps` steps are never drawn for training,
    /// only copied out by [`Ring::copy_held_back`].
    pub fn holding_back(self, steps: usize) -> Self {
        Self {
            held_back: steps,
            ..self
        }
    }

    /// The newest steps never drawn ([`Ring::holding_back`]).
    pub fn held_back(&self) -> usize {
        self.held_back
    }

    /// Absolute index one past the newest step windows may be drawn from.
    fn drawable_end(&self) -> u64 {
        self.dropped + self.steps.len().saturating_sub(self.held_back) as u64
    }

    /// The drawable steps of segment `s` (its steps before the held-back ones).
    fn drawable_len(&self, s: &Segment) -> u64 {
        (s.first + s.len)
            .min(self.drawable_end())
            .saturating_sub(s.first)
    }

    /// Steps stored.
    pub fn len(&self) -> usize {
        self.steps.len()
    }

    /// Segments with at least one stored step.
    pub fn segment_count(&self) -> usize {
        self.segments.len()
    }

    /// Makes the next step start a new segment (the step before it was
    /// lost or unusable).
    pub fn break_segment(&mut self) {
        self.broken = true;
    }

    /// Stores one step: its observation as bytes ([`binary_bytes`];
    /// with behind targets, followed by the behind rule's occupied plane)
    /// and, in a supervised ring, its ground truth (0/1 per cell, row-major).
    pub fn push(&mut self, id: StepId, observation: &[u8], truth: Option<&[u8]>) {
        let planes = 2 + usize::from(self.behind);
        assert_eq!(observation.len(), planes * self.cells, "observation grid");
        assert_eq!(truth.is_some(), self.supervised, "truth iff supervised");
        let continues = !self.broken && !self.steps.is_empty() && {
            let (last, _) = self.steps.get(self.steps.len() - 1).expect("not empty");
            id.follows(last)
        };
        let absolute = self.dropped + self.steps.len() as u64;
        let (record, dropped) = self.steps.push_back(id);
        let (obs_bytes, truth_bytes) = record.split_at_mut(planes * self.cells);
        obs_bytes.copy_from_slice(observation);
        if let Some(truth) = truth {
            truth_bytes.copy_from_slice(&truth[..self.cells]);
        }
        if dropped.is_some() {
            self.dropped += 1;
            let front = self
                .segments
                .front_mut()
                .expect("a stored step has a segment");
            front.first += 1;
            front.len -= 1;
            if front.len == 0 {
                self.segments.pop_front();
            }
        }
        match self.segments.back_mut() {
            Some(last) if continues => last.len += 1,
            _ => self.segments.push_back(Segment {
                first: absolute,
                len: 1,
            }),
        }
        self.broken = false;
        self.fresh += 1;
    }

    /// Number of distinct windows of `steps` consecutive drawable steps.
    pub fn window_count(&self, steps: usize) -> u64 {
        self.segments
            .iter()
            .map(|s| (self.drawable_len(s) + 1).saturating_sub(steps as u64))
            .sum()
    }

    /// Steps pushed since the previous call.
    pub fn take_fresh(&mut self) -> u64 {
        std::mem::take(&mut self.fresh)
    }

    /// Steps pushed since the previous [`Ring::take_fresh`], without resetting.
    pub fn fresh(&self) -> u64 {
        self.fresh
    }

    /// Draws a window of `steps` consecutive steps uniformly among all
    /// windows and copies it out; false (and nothing written) if there is
    /// none. `targets` is filled in a ring with behind targets only (the
    /// visible plane and the behind plane), `truth` in a supervised ring
    /// only, `poses` (each step's scan pose) in any.
    pub fn draw_window<R: Rng>(
        &self,
        rng: &mut R,
        observations: &mut [Observation],
        targets: Option<&mut [Observation]>,
        truth: Option<&mut [Occupancy]>,
        poses: Option<&mut [Option<OdometryPose>]>,
    ) -> bool {
        let steps = observations.len();
        let total = self.window_count(steps);
        if steps == 0 || total == 0 {
            return false;
        }
        let mut pick = rng.random_range(0..total);
        let mut start = None;
        for s in &self.segments {
            let windows = (self.drawable_len(s) + 1).saturating_sub(steps as u64);
            if pick < windows {
                start = Some(s.first + pick);
                break;
            }
            pick -= windows;
        }
        let start = (start.expect("pick < total") - self.dropped) as usize;
        self.copy_out(start, observations, targets, truth);
        if let Some(poses) = poses {
            self.copy_poses(start, poses);
        }
        true
    }

    /// Copies the poses of the steps from position `start` out.
    fn copy_poses(&self, start: usize, poses: &mut [Option<OdometryPose>]) {
        for (t, pose) in poses.iter_mut().enumerate() {
            let (id, _) = self.steps.get(start + t).expect("window inside the ring");
            *pose = id.pose;
        }
    }

    /// Copies the held-back steps, oldest first, into `frames[..W]` and
    /// their scan poses into `poses[..W]`, and returns the runs of them that
    /// are consecutive (split at segment boundaries), as ranges of `frames`;
    /// `None` (nothing written) until the ring holds `W` steps. `frames` and
    /// `poses` hold at least `W`.
    pub fn copy_held_back(
        &self,
        frames: &mut [Observation],
        poses: &mut [Option<OdometryPose>],
    ) -> Option<Vec<std::ops::Range<usize>>> {
        let w = self.held_back;
        if w == 0 || self.steps.len() < w {
            return None;
        }
        let start = self.steps.len() - w;
        self.copy_out(start, &mut frames[..w], None, None);
        self.copy_poses(start, &mut poses[..w]);
        let first = self.drawable_end();
        let pieces = self
            .segments
            .iter()
            .filter(|s| s.first + s.len > first)
            .map(|s| {
                let from = s.first.max(first) - first;
                (from as usize)..((s.first + s.len - first) as usize)
            })
            .collect();
        Some(pieces)
    }

    /// Copies the steps from position `start` (0 = oldest stored) out.
    fn copy_out(
        &self,
        start: usize,
        observations: &mut [Observation],
        mut targets: Option<&mut [Observation]>,
        mut truth: Option<&mut [Occupancy]>,
    ) {
        let planes = 2 + usize::from(self.behind);
        for (t, observation) in observations.iter_mut().enumerate() {
            let (_, record) = self.steps.get(start + t).expect("window inside the ring");
            let (obs_bytes, truth_bytes) = record.split_at(planes * self.cells);
            let (visible_bytes, rest) = obs_bytes.split_at(self.cells);
            let (occupied_bytes, behind_bytes) = rest.split_at(self.cells);
            let (visible, occupied) = observation.as_slice_mut().split_at_mut(self.cells);
            bytes_to_values(visible_bytes, visible);
            bytes_to_values(occupied_bytes, occupied);
            if self.behind
                && let Some(targets) = targets.as_deref_mut()
            {
                let (visible, occupied) = targets[t].as_slice_mut().split_at_mut(self.cells);
                bytes_to_values(visible_bytes, visible);
                bytes_to_values(behind_bytes, occupied);
            }
            if self.supervised
                && let Some(truth) = truth.as_deref_mut()
            {
                bytes_to_values(truth_bytes, truth[t].as_slice_mut());
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    fn grid() -> GridSpec {
        GridSpec {
            width: 3,
            height: 2,
            resolution: 1.0,
            robot_row: 1,
            robot_col: 1,
        }
    }

    /// The bytes of an observation that encodes `tag` in its visible cells.
    fn obs(tag: u64) -> Vec<u8> {
        let mut o = Observation::empty(&grid());
        for bit in 0..6 {
            o.as_slice_mut()[bit] = ((tag >> bit) & 1) as f32;
        }
        let mut bytes = vec![0; 12];
        binary_bytes(o.as_slice(), &mut bytes);
        bytes
    }

    fn tag_of(o: &Observation) -> u64 {
        (0..6).map(|b| (o.as_slice()[b] as u64) << b).sum()
    }

    fn id(seq: u64) -> StepId {
        StepId {
            seq,
            episode: 0,
            reset: false,
            pose: None,
        }
    }

    fn draw_all(ring: &Ring, steps: usize, draws: usize) -> Vec<Vec<u64>> {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let mut out = vec![Observation::empty(&grid()); steps];
        let mut windows = Vec::new();
        for _ in 0..draws {
            assert!(ring.draw_window(&mut rng, &mut out, None, None, None));
            windows.push(out.iter().map(tag_of).collect());
        }
        windows
    }

    #[test]
    fn record_queue_drops_the_oldest() {
        let mut q = RecordQueue::new(2, 1);
        q.push_back(1).0[0] = 10;
        q.push_back(2).0[0] = 20;
        let (slot, dropped) = q.push_back(3);
        slot[0] = 30;
        assert_eq!(dropped, Some(1));
        assert_eq!(q.front(), Some((&2, &[20u8][..])));
        assert_eq!(q.get(1), Some((&3, &[30u8][..])));
        assert_eq!(q.pop_front(), Some(2));
        assert_eq!(q.len(), 1);
    }

    #[test]
    fn windows_stay_inside_segments() {
        let mut ring = Ring::new(100, grid().cells(), false);
        // Segment A: seq 0..5; a gap; segment B: seq 10..13; episode change; C: 13..16.
        for s in 0..5 {
            ring.push(id(s), &obs(s), None);
        }
        for s in 10..13 {
            ring.push(id(s), &obs(s), None);
        }
        for s in 13..16 {
            let i = StepId {
                episode: 1,
                ..id(s)
            };
            ring.push(i, &obs(s), None);
        }
        assert_eq!(ring.segment_count(), 3);
        // Windows of 3: A has 3, B 1, C 1.
        assert_eq!(ring.window_count(3), 5);
        assert_eq!(ring.window_count(6), 0);
        for w in draw_all(&ring, 3, 200) {
            assert!(w.windows(2).all(|p| p[1] == p[0] + 1), "{w:?}");
            assert!(
                [0, 1, 2, 10, 13].contains(&w[0]),
                "window {w:?} crosses a segment boundary"
            );
        }
    }

    #[test]
    fn resets_and_breaks_start_segments() {
        let mut ring = Ring::new(100, grid().cells(), false);
        ring.push(id(0), &obs(0), None);
        ring.push(id(1), &obs(1), None);
        ring.push(
            StepId {
                reset: true,
                ..id(2)
            },
            &obs(2),
            None,
        );
        ring.push(id(3), &obs(3), None);
        ring.break_segment();
        ring.push(id(4), &obs(4), None);
        assert_eq!(ring.segment_count(), 3);
        assert_eq!(ring.window_count(2), 2);
    }

    #[test]
    fn a_full_ring_forgets_the_oldest_steps() {
        let mut ring = Ring::new(4, grid().cells(), false);
        for s in 0..10 {
            ring.push(id(s), &obs(s), None);
        }
        assert_eq!(ring.len(), 4);
        assert_eq!(ring.segment_count(), 1);
        assert_eq!(ring.window_count(4), 1);
        assert_eq!(draw_all(&ring, 4, 1), vec![vec![6, 7, 8, 9]]);
        assert_eq!(ring.take_fresh(), 10);
        assert_eq!(ring.take_fresh(), 0);
        // Dropping a whole segment from the front.
        let mut ring = Ring::new(3, grid().cells(), false);
        ring.push(id(0), &obs(0), None);
        ring.push(id(5), &obs(5), None);
        ring.push(id(6), &obs(6), None);
        ring.push(id(7), &obs(7), None);
        assert_eq!(ring.segment_count(), 1);
        assert_eq!(draw_all(&ring, 3, 1), vec![vec![5, 6, 7]]);
    }

    #[test]
    fn behind_rings_return_the_visible_and_behind_planes_as_targets() {
        let cells = grid().cells();
        let mut ring = Ring::with_behind_targets(8, cells);
        for s in 0..3u8 {
            // Visible everywhere, official occupied at cell s, behind at s + 1.
            let mut record = vec![0u8; 3 * cells];
            record[..cells].fill(1);
            record[cells + usize::from(s)] = 1;
            record[2 * cells + usize::from(s) + 1] = 1;
            ring.push(id(u64::from(s)), &record, None);
        }
        let mut o = vec![Observation::empty(&grid()); 3];
        let mut t = vec![Observation::empty(&grid()); 3];
        assert!(ring.draw_window(
            &mut Pcg64Mcg::seed_from_u64(0),
            &mut o,
            Some(&mut t),
            None,
            None
        ));
        for s in 0..3 {
            let hot = |x: &Observation| -> Vec<usize> {
                (0..cells)
                    .filter(|&c| x.as_slice()[cells + c] == 1.0)
                    .collect()
            };
            assert_eq!(hot(&o[s]), vec![s], "input: the official plane");
            assert_eq!(hot(&t[s]), vec![s + 1], "target: the behind plane");
            assert_eq!(t[s].visible(), o[s].visible());
            assert!(o[s].visible().iter().all(|&v| v == 1.0));
        }
    }

    #[test]
    fn supervised_rings_return_the_truth_of_each_step() {
        let cells = grid().cells();
        let mut ring = Ring::new(8, cells, true);
        for s in 0..3u8 {
            let truth: Vec<u8> = (0..cells).map(|c| u8::from(c == usize::from(s))).collect();
            ring.push(id(u64::from(s)), &obs(u64::from(s)), Some(&truth));
        }
        let mut o = vec![Observation::empty(&grid()); 3];
        let mut t = vec![Occupancy::zeros(&grid()); 3];
        assert!(ring.draw_window(
            &mut Pcg64Mcg::seed_from_u64(0),
            &mut o,
            None,
            Some(&mut t),
            None
        ));
        for s in 0..3 {
            assert_eq!(tag_of(&o[s]), s as u64);
            let hot: Vec<usize> = (0..cells).filter(|&c| t[s].as_slice()[c] == 1.0).collect();
            assert_eq!(hot, vec![s]);
        }
    }

    #[test]
    fn no_window_no_draw() {
        let ring = Ring::new(8, grid().cells(), false);
        let mut o = vec![Observation::empty(&grid()); 2];
        assert!(!ring.draw_window(&mut Pcg64Mcg::seed_from_u64(0), &mut o, None, None, None));
    }

    #[test]
    fn held_back_steps_are_never_drawn_and_come_out_in_consecutive_pieces() {
        let mut ring = Ring::new(10, grid().cells(), false).holding_back(4);
        let mut frames = vec![Observation::empty(&grid()); 4];
        let mut poses = vec![None; 4];
        for s in 0..5 {
            ring.push(id(s), &obs(s), None);
        }
        // One piece: all four frames.
        let pieces = ring.copy_held_back(&mut frames, &mut poses).unwrap();
        assert_eq!((pieces.len(), pieces[0].clone()), (1, 0..4));
        assert_eq!(
            frames.iter().map(tag_of).collect::<Vec<_>>(),
            vec![1, 2, 3, 4]
        );
        // Only step 0 is drawable: no window of 2 yet.
        assert_eq!(ring.window_count(2), 0);
        // A reset at seq 7 and 11, then the ring overflows: steps 3..=12 stored,
        // 9..=12 held back, windows only within 3..9 (segments 3..7 and 7..9).
        // Every step but 10 carries a pose at x = its seq.
        for s in 5..13 {
            let reset = s == 7 || s == 11;
            let pose = (s != 10).then_some(OdometryPose {
                x: s as f64,
                y: 0.0,
                yaw: 0.0,
            });
            ring.push(
                StepId {
                    reset,
                    pose,
                    ..id(s)
                },
                &obs(s),
                None,
            );
        }
        assert_eq!(
            ring.copy_held_back(&mut frames, &mut poses),
            Some(vec![0..2, 2..4])
        );
        assert_eq!(
            frames.iter().map(tag_of).collect::<Vec<_>>(),
            vec![9, 10, 11, 12]
        );
        let xs: Vec<Option<f64>> = poses.iter().map(|p| p.map(|p| p.x)).collect();
        assert_eq!(xs, [Some(9.0), None, Some(11.0), Some(12.0)]);
        assert_eq!(ring.window_count(2), 3 + 1);
        for w in draw_all(&ring, 2, 300) {
            assert!(
                w.iter().all(|&t| (3..9).contains(&t)),
                "drew held-back steps: {w:?}"
            );
        }
        // A ring not holding back has nothing to copy.
        assert_eq!(
            Ring::new(4, grid().cells(), false).copy_held_back(&mut frames, &mut poses),
            None
        );
    }

    #[test]
    fn windows_carry_each_steps_pose() {
        let mut ring = Ring::new(8, grid().cells(), false);
        for s in 0..4 {
            let pose = (s != 2).then_some(OdometryPose {
                x: s as f64,
                y: -(s as f64),
                yaw: 0.1 * s as f64,
            });
            ring.push(StepId { pose, ..id(s) }, &obs(s), None);
        }
        let mut o = vec![Observation::empty(&grid()); 4];
        let mut poses = vec![None; 4];
        assert!(ring.draw_window(
            &mut Pcg64Mcg::seed_from_u64(0),
            &mut o,
            None,
            None,
            Some(&mut poses)
        ));
        let xs: Vec<Option<f64>> = poses.iter().map(|p| p.map(|p| p.x)).collect();
        assert_eq!(xs, [Some(0.0), Some(1.0), None, Some(3.0)]);
    }
}
