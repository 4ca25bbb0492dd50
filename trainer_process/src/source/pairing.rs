//! Supervised live training pairs every scan with the `truth` of the same
//! `seq`. The two topics arrive independently, so whichever of the two
//! comes first waits in a small bounded queue for the other; a step enters
//! the [`Ring`] only as a complete pair, in `seq` order.
//!
//! Both publishers send in `seq` order, so a waiting scan whose truth is
//! overtaken by a later truth has lost it (and vice versa): it is dropped
//! and counted, and the ring's gap rule starts a new segment there. A `seq`
//! that does not increase means the publisher restarted: what waits from
//! before the restart is dropped.

use super::ring::{RecordQueue, Ring, StepId};

/// Most scans (and most truths) waiting for their partner: the topics'
/// subscriber buffer, so a partner still in flight is not dropped early.
pub const PENDING: usize = 64;

/// Scans and truths waiting for their partner.
#[derive(Debug, Clone)]
pub struct Pairing {
    scans: RecordQueue<StepId>,
    truths: RecordQueue<u64>,
    last_scan: Option<u64>,
    last_truth: Option<u64>,
}

impl Pairing {
    /// Pairs steps of a grid of `cells` cells.
    pub fn new(cells: usize) -> Self {
        Self {
            scans: RecordQueue::new(PENDING, 2 * cells),
            truths: RecordQueue::new(PENDING, cells),
            last_scan: None,
            last_truth: None,
        }
    }

    /// Drops what waits from before a publisher restart: a scan `seq` that
    /// does not increase drops every waiting scan and truth (the truths of
    /// the new stream follow its scans); a truth `seq` that does not
    /// increase drops the waiting truths only, so that scans of the new
    /// stream that came first keep waiting for it. Returns how many were dropped.
    fn restart(&mut self, scan_side: bool, seq: u64) -> u64 {
        let last = if scan_side {
            self.last_scan
        } else {
            self.last_truth
        };
        if last.is_none_or(|l| seq > l) {
            return 0;
        }
        let mut dropped = self.truths.len();
        self.truths.clear();
        if scan_side {
            dropped += self.scans.len();
            self.scans.clear();
        }
        dropped as u64
    }

    /// A scan arrived (its observation as ring bytes): stores the pair in
    /// `ring` if its truth is already here, else keeps it waiting. Returns
    /// the number of steps dropped for want of a partner.
    pub fn scan(&mut self, id: StepId, observation: &[u8], ring: &mut Ring) -> u64 {
        let mut dropped = self.restart(true, id.seq);
        self.last_scan = Some(id.seq);
        while self.truths.front().is_some_and(|(&s, _)| s < id.seq) {
            self.truths.pop_front();
            dropped += 1;
        }
        match self.truths.front() {
            Some((&s, truth)) if s == id.seq => {
                ring.push(id, observation, Some(truth));
                self.truths.pop_front();
            }
            _ => {
                let (slot, evicted) = self.scans.push_back(id);
                slot.copy_from_slice(observation);
                dropped += u64::from(evicted.is_some());
            }
        }
        dropped
    }

    /// A truth arrived (0/1 per cell): stores the pair in `ring` if its scan
    /// is already here, else keeps it waiting. Returns the number of steps
    /// dropped for want of a partner.
    pub fn truth(&mut self, seq: u64, cells: &[u8], ring: &mut Ring) -> u64 {
        let mut dropped = self.restart(false, seq);
        self.last_truth = Some(seq);
        while self.scans.front().is_some_and(|(id, _)| id.seq < seq) {
            self.scans.pop_front();
            dropped += 1;
        }
        match self.scans.front() {
            Some((&id, observation)) if id.seq == seq => {
                ring.push(id, observation, Some(cells));
                self.scans.pop_front();
            }
            _ => {
                let (slot, evicted) = self.truths.push_back(seq);
                slot.copy_from_slice(cells);
                dropped += u64::from(evicted.is_some());
            }
        }
        dropped
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::GridSpec;
    use common::grid::{Observation, Occupancy};
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    const CELLS: usize = 2;

    fn grid() -> GridSpec {
        GridSpec {
            width: 2,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 0,
        }
    }

    fn id(seq: u64) -> StepId {
        StepId {
            seq,
            episode: 0,
            reset: false,
            pose: None,
        }
    }

    /// Scan bytes and truth bytes that both encode `seq % 4`.
    fn scan_bytes(seq: u64) -> [u8; 2 * CELLS] {
        [(seq & 1) as u8, ((seq >> 1) & 1) as u8, 0, 0]
    }

    fn truth_bytes(seq: u64) -> [u8; CELLS] {
        [(seq & 1) as u8, ((seq >> 1) & 1) as u8]
    }

    /// Every window of `steps` in the ring has each scan next to its own truth.
    fn assert_pairs_match(ring: &Ring, steps: usize) {
        let mut o = vec![Observation::empty(&grid()); steps];
        let mut t = vec![Occupancy::zeros(&grid()); steps];
        let mut rng = Pcg64Mcg::seed_from_u64(0);
        for _ in 0..20 {
            assert!(ring.draw_window(&mut rng, &mut o, None, Some(&mut t), None));
            for (o, t) in o.iter().zip(&t) {
                assert_eq!(&o.as_slice()[..CELLS], t.as_slice());
            }
        }
    }

    #[test]
    fn pairs_arrive_in_either_order() {
        let mut ring = Ring::new(16, CELLS, true);
        let mut p = Pairing::new(CELLS);
        // Scans 0..3, then their truths; then truth 3 before scan 3.
        for s in 0..3 {
            assert_eq!(p.scan(id(s), &scan_bytes(s), &mut ring), 0);
        }
        assert_eq!(ring.len(), 0);
        for s in 0..3 {
            assert_eq!(p.truth(s, &truth_bytes(s), &mut ring), 0);
        }
        assert_eq!(p.truth(3, &truth_bytes(3), &mut ring), 0);
        assert_eq!(p.scan(id(3), &scan_bytes(3), &mut ring), 0);
        assert_eq!(ring.len(), 4);
        assert_eq!(ring.segment_count(), 1);
        assert_pairs_match(&ring, 4);
    }

    #[test]
    fn a_lost_truth_drops_its_scan_and_cuts_the_segment() {
        let mut ring = Ring::new(16, CELLS, true);
        let mut p = Pairing::new(CELLS);
        for s in 0..6 {
            p.scan(id(s), &scan_bytes(s), &mut ring);
        }
        let mut dropped = 0;
        for s in [0, 1, 3, 4, 5] {
            dropped += p.truth(s, &truth_bytes(s), &mut ring);
        }
        assert_eq!(dropped, 1, "scan 2 lost its truth");
        assert_eq!(ring.len(), 5);
        assert_eq!(ring.segment_count(), 2);
        assert_eq!(ring.window_count(3), 1);
        assert_pairs_match(&ring, 2);
    }

    #[test]
    fn a_publisher_restart_drops_what_waits() {
        let mut ring = Ring::new(16, CELLS, true);
        let mut p = Pairing::new(CELLS);
        for s in 8..10 {
            p.scan(id(s), &scan_bytes(s), &mut ring);
            p.truth(s, &truth_bytes(s), &mut ring);
        }
        p.scan(id(10), &scan_bytes(10), &mut ring);
        p.scan(id(11), &scan_bytes(11), &mut ring);
        assert_eq!(ring.len(), 2);
        // Restart at seq 0: scans 10 and 11 will never get a truth.
        assert_eq!(p.scan(id(0), &scan_bytes(0), &mut ring), 2);
        p.scan(id(1), &scan_bytes(1), &mut ring);
        // The truth side restarts too, and the new scans are still paired.
        assert_eq!(p.truth(0, &truth_bytes(0), &mut ring), 0);
        assert_eq!(p.truth(1, &truth_bytes(1), &mut ring), 0);
        assert_eq!(ring.len(), 4);
        assert_eq!(ring.segment_count(), 2);
        assert_pairs_match(&ring, 2);
    }
}
