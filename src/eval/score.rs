//! Running one predictor over one episode and counting every figure of the
//! evaluation (the definitions are in the [module docs](super)). Every
//! predictor goes through this one function, so they are scored on exactly
//! the same cells and frames.

use common::grid::{Observation, Occupancy};
use network::forward::ShapeError;

use super::episode::Episode;
use super::metrics::{HiddenObjects, Split};
use super::predictor::Predictor;
use super::schedule::FrameSchedule;

/// How a sequence is presented and scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Protocol {
    /// Steps at the start of each sequence that are run but not scored.
    pub warmup: usize,
    /// Which frames the predictors are shown.
    pub schedule: FrameSchedule,
    /// Longest prediction horizon scored, steps.
    pub horizon: usize,
}

impl Default for Protocol {
    /// 20 warm-up steps, the official 10/10 schedule, horizons 0–10.
    fn default() -> Self {
        Self {
            warmup: 20,
            schedule: FrameSchedule::OFFICIAL,
            horizon: 10,
        }
    }
}

/// Every count of one predictor (see the [module docs](super) for the
/// definitions).
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    /// Every cell of every scored frame, shown or blanked: the overall BCE.
    pub all: Split,
    /// Shown frames, cells the scanner sees.
    pub visible: Split,
    /// Shown frames, cells the scanner does not see.
    pub occluded: Split,
    /// Blanked frames, every cell.
    pub blind: Split,
    /// `blind_by_k[k − 1]`: blanked frames `k` steps into a dropout.
    pub blind_by_k: Vec<Split>,
    /// `horizon[n]`: from each scored shown frame `t`, the output after `n`
    /// further empty frames against the truth of `t + n`, every cell.
    pub horizon: Vec<Split>,
    /// Fully hidden objects in shown frames.
    pub hidden: HiddenObjects,
    /// Frames scored (shown and blanked).
    pub frames: u64,
}

impl Scores {
    /// Empty counts for `protocol`.
    pub fn new(protocol: &Protocol) -> Self {
        Self {
            all: Split::default(),
            visible: Split::default(),
            occluded: Split::default(),
            blind: Split::default(),
            blind_by_k: vec![Split::default(); protocol.schedule.blanked()],
            horizon: vec![Split::default(); protocol.horizon + 1],
            hidden: HiddenObjects::default(),
            frames: 0,
        }
    }

    /// Adds `other`'s counts (of the same protocol).
    pub fn merge(&mut self, other: &Scores) {
        self.all.merge(&other.all);
        self.visible.merge(&other.visible);
        self.occluded.merge(&other.occluded);
        self.blind.merge(&other.blind);
        for (a, b) in self.blind_by_k.iter_mut().zip(&other.blind_by_k) {
            a.merge(b);
        }
        for (a, b) in self.horizon.iter_mut().zip(&other.horizon) {
            a.merge(b);
        }
        self.hidden.merge(&other.hidden);
        self.frames += other.frames;
    }

    /// F1 per blanked step `k = 1..`, index `k − 1`.
    pub fn blind_f1_by_k(&self) -> Vec<f64> {
        self.blind_by_k.iter().map(Split::f1).collect()
    }

    /// F1 per horizon `n = 0..`, index `n`.
    pub fn horizon_f1(&self) -> Vec<f64> {
        self.horizon.iter().map(Split::f1).collect()
    }
}

/// Reusable buffers for [`score_episode`].
#[derive(Debug, Clone)]
pub struct Scratch {
    empty: Observation,
    out: Occupancy,
    ahead: Vec<Occupancy>,
}

impl Scratch {
    pub fn new(grid: &common::geometry::GridSpec, protocol: &Protocol) -> Self {
        Self {
            empty: Observation::empty(grid),
            out: Occupancy::zeros(grid),
            ahead: vec![Occupancy::zeros(grid); protocol.horizon],
        }
    }
}

/// Runs `predictor` from a reset over `episode` under `protocol` and adds
/// its counts to `scores`.
///
/// Step `t` feeds the observation if the schedule shows frame `t`, else an
/// all-unobserved grid. Steps `t < warmup` are run, not scored. A scored
/// shown frame counts towards `visible`/`occluded` (split by the scanner's
/// visible channel at `t`), the hidden objects of `t`, `horizon[0]`, and —
/// through one [`Predictor::forecast`] — `horizon[n]` for every `n` with
/// `t + n` inside the episode (not on a moving scanner, whose later truth
/// is in another frame). Each frame's motion goes to the predictor before
/// its step ([`Predictor::moved`]). A scored blanked frame counts towards
/// `blind` and `blind_by_k[k − 1]`. Both count towards `all`.
pub fn score_episode(
    episode: &Episode,
    protocol: &Protocol,
    predictor: &mut dyn Predictor,
    scratch: &mut Scratch,
    scores: &mut Scores,
) -> Result<(), ShapeError> {
    let frames = episode.frames();
    let cells = episode.grid().cells();
    predictor.reset();
    // A forecast assumes the scanner stands still for its horizon: on a
    // moving one it is not scored against later frames' truth.
    let moving = frames.iter().any(|f| f.motion.is_some());
    for (t, frame) in frames.iter().enumerate() {
        if let Some(motion) = &frame.motion {
            predictor.moved(motion);
        }
        let blind = protocol.schedule.blind_step(t);
        let input = if blind.is_some() {
            &scratch.empty
        } else {
            &frame.observation
        };
        predictor.step(input, &mut scratch.out)?;
        if t < protocol.warmup {
            continue;
        }
        let p = scratch.out.as_slice();
        scores.frames += 1;
        scores.all.add_frame(p, &frame.truth);
        if let Some(k) = blind {
            scores.blind.add_frame(p, &frame.truth);
            scores.blind_by_k[k - 1].add_frame(p, &frame.truth);
            continue;
        }
        let visible = &frame.observation.as_slice()[..cells];
        for ((&p, &y), &v) in p.iter().zip(&frame.truth).zip(visible) {
            let split = if v >= 0.5 {
                &mut scores.visible
            } else {
                &mut scores.occluded
            };
            split.add(p, y != 0);
        }
        for object in &frame.objects {
            scores.hidden.add_object(object, visible, p);
        }
        scores.horizon[0].add_frame(p, &frame.truth);
        let reachable = match moving {
            true => 0,
            false => protocol.horizon.min(frames.len() - 1 - t),
        };
        if reachable > 0 {
            let ahead = &mut scratch.ahead[..reachable];
            predictor.forecast(ahead)?;
            for (n, forecast) in ahead.iter().enumerate() {
                scores.horizon[n + 1].add_frame(forecast.as_slice(), &frames[t + n + 1].truth);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::baselines::{LastSeen, ObservationOnly};
    use crate::eval::episode::Frame;
    use crate::eval::metrics::Confusion;
    use common::geometry::GridSpec;

    /// A 1×3 grid.
    fn grid() -> GridSpec {
        GridSpec {
            width: 3,
            height: 1,
            resolution: 1.0,
            robot_row: 0,
            robot_col: 1,
        }
    }

    /// A frame from per-cell codes: observation '.' unseen, 'f' seen free,
    /// 'o' seen occupied; truth '#' occupied, '-' free; objects as cell lists.
    fn frame(observation: &str, truth: &str, objects: &[&[u32]]) -> Frame {
        let mut o = Observation::empty(&grid());
        for (i, c) in observation.chars().enumerate() {
            let (v, r) = match c {
                '.' => (0.0, 0.0),
                'f' => (1.0, 0.0),
                'o' => (1.0, 1.0),
                _ => panic!("bad code {c}"),
            };
            o.visible_mut()[[0, i]] = v;
            o.occupied_mut()[[0, i]] = r;
        }
        Frame {
            observation: o,
            truth: truth.chars().map(|c| u8::from(c == '#')).collect(),
            objects: objects.iter().map(|c| c.to_vec()).collect(),
            motion: None,
        }
    }

    /// Outputs a fixed sequence of grids, one per step, and forecasts a fixed
    /// grid per horizon; records what it was fed.
    struct Scripted {
        outputs: Vec<[f32; 3]>,
        forecasts: Vec<[f32; 3]>,
        t: usize,
        fed: Vec<bool>,
        forecast_calls: Vec<(usize, usize)>,
    }

    impl Scripted {
        fn new(outputs: Vec<[f32; 3]>, forecasts: Vec<[f32; 3]>) -> Self {
            Self {
                outputs,
                forecasts,
                t: 0,
                fed: Vec::new(),
                forecast_calls: Vec::new(),
            }
        }
    }

    impl Predictor for Scripted {
        fn reset(&mut self) {
            self.t = 0;
        }
        fn step(&mut self, input: &Observation, out: &mut Occupancy) -> Result<(), ShapeError> {
            self.fed.push(input.data.iter().any(|&x| x != 0.0));
            out.as_slice_mut().copy_from_slice(&self.outputs[self.t]);
            self.t += 1;
            Ok(())
        }
        fn forecast(&mut self, out: &mut [Occupancy]) -> Result<(), ShapeError> {
            self.forecast_calls.push((self.t - 1, out.len()));
            for (o, f) in out.iter_mut().zip(&self.forecasts) {
                o.as_slice_mut().copy_from_slice(f);
            }
            Ok(())
        }
    }

    fn c(tp: u64, fp: u64, fn_: u64, tn: u64) -> Confusion {
        Confusion { tp, fp, fn_, tn }
    }

    #[test]
    fn visible_occluded_blind_and_horizon_bookkeeping_on_a_1x3_sequence() {
        // Schedule: 2 shown, 1 blanked → frames 0,1 shown, 2 blanked, 3,4 shown, 5 blanked.
        let protocol = Protocol {
            warmup: 1,
            schedule: FrameSchedule::new(2, 1).unwrap(),
            horizon: 2,
        };
        let episode = Episode::new(
            grid(),
            vec![
                frame("o..", "#--", &[&[0]]),
                frame("fo.", "-#-", &[&[1]]),
                frame("ffo", "--#", &[&[2]]),
                frame("f..", "-##", &[&[1, 2]]),
                frame("ff.", "--#", &[&[2]]),
                frame("fff", "---", &[]),
            ],
        )
        .unwrap();
        let mut predictor = Scripted::new(
            vec![
                [0.9, 0.0, 0.0],
                [0.0, 0.8, 0.6],
                [0.0, 0.0, 0.7],
                [0.0, 0.9, 0.2],
                [0.0, 0.0, 0.5],
                [0.3, 0.3, 0.3],
            ],
            vec![[0.0, 0.0, 0.9], [0.9, 0.0, 0.0]],
        );
        let mut scores = Scores::new(&protocol);
        let mut scratch = Scratch::new(&grid(), &protocol);
        score_episode(
            &episode,
            &protocol,
            &mut predictor,
            &mut scratch,
            &mut scores,
        )
        .unwrap();

        // Blanked frames 2 and 5 got empty input, the others their observation.
        assert_eq!(predictor.fed, [true, true, false, true, true, false]);
        // Forecasts from the scored shown frames 1, 3, 4, cut at the episode end.
        assert_eq!(predictor.forecast_calls, [(1, 2), (3, 2), (4, 1)]);
        assert_eq!(scores.frames, 5);

        // Shown scored frames 1, 3, 4. Visible cells: f1: 0,1; f3: 0; f4: 0,1.
        //  f1: c0 p0 y0 tn, c1 p.8 y1 tp | f3: c0 p0 y0 tn | f4: c0 tn, c1 p0 y0 tn
        assert_eq!(scores.visible.confusion, c(1, 0, 0, 4));
        // Occluded: f1 c2 p.6 y0 fp | f3 c1 p.9 y1 tp, c2 p.2 y1 fn | f4 c2 p.5 y1 tp
        assert_eq!(scores.occluded.confusion, c(2, 1, 1, 0));
        // Blind frames 2 (k=1) and 5 (k=1): f2 c2 p.7 y1 tp, rest tn; f5 all p.3 y0.
        assert_eq!(scores.blind.confusion, c(1, 0, 0, 5));
        assert_eq!(scores.blind_by_k.len(), 1);
        assert_eq!(scores.blind_by_k[0].confusion, c(1, 0, 0, 5));
        // All = visible + occluded + blind.
        assert_eq!(scores.all.confusion, c(4, 1, 1, 9));
        let expected_bce = scores.visible.bce_sum + scores.occluded.bce_sum + scores.blind.bce_sum;
        assert!((scores.all.bce_sum - expected_bce).abs() < 1e-9);

        // Horizon 0 = the shown frames' outputs on every cell.
        assert_eq!(scores.horizon[0].confusion, c(3, 1, 1, 4));
        // Horizon 1 ([0,0,.9]) vs truth of frames 2, 4, 5: tp, tp, fp + tn.
        assert_eq!(scores.horizon[1].confusion, c(2, 1, 0, 6));
        // Horizon 2 ([.9,0,0]) vs truth of frames 3, 5: f3 fp fn fn; f5 fp tn tn.
        assert_eq!(scores.horizon[2].confusion, c(0, 2, 2, 2));
        assert_eq!(scores.horizon_f1()[2], 0.0);

        // Hidden objects in shown scored frames: f1 object [1] visible; f3
        // object [1,2] hidden, p .9/.2 → 1 of 2 → recalled; f4 object [2]
        // hidden, p .5 → recalled.
        assert_eq!(
            scores.hidden,
            HiddenObjects {
                hidden: 2,
                recalled: 2
            }
        );
    }

    #[test]
    fn baselines_on_a_hand_written_sequence() {
        // An object moving right along the row; the scanner sees only cell 0.
        // Schedule 3 shown / 2 blanked, no warm-up, horizon 1.
        let protocol = Protocol {
            warmup: 0,
            schedule: FrameSchedule::new(3, 2).unwrap(),
            horizon: 1,
        };
        let episode = Episode::new(
            grid(),
            vec![
                frame("o..", "#--", &[&[0]]),
                frame("f..", "-#-", &[&[1]]),
                frame("o..", "#--", &[&[0]]),
                frame("o..", "#--", &[&[0]]), // blanked, k = 1
                frame("f..", "-#-", &[&[1]]), // blanked, k = 2
            ],
        )
        .unwrap();
        let score = |p: &mut dyn Predictor| {
            let mut s = Scores::new(&protocol);
            let mut scratch = Scratch::new(&grid(), &protocol);
            score_episode(&episode, &protocol, p, &mut scratch, &mut s).unwrap();
            s
        };
        let obs_only = score(&mut ObservationOnly);
        let last = score(&mut LastSeen::new(&grid()));
        // Visible cell 0 in frames 0–2: both baselines are right (tp, tn, tp).
        assert_eq!(obs_only.visible.confusion, c(2, 0, 0, 1));
        assert_eq!(last.visible.confusion, c(2, 0, 0, 1));
        // Occluded cells 1, 2: neither predicts anything there; frame 1's
        // object in cell 1 is missed.
        assert_eq!(obs_only.occluded.confusion, c(0, 0, 1, 5));
        assert_eq!(last.occluded.confusion, c(0, 0, 1, 5));
        // Frame 1's object is fully hidden and missed by both.
        assert_eq!(
            last.hidden,
            HiddenObjects {
                hidden: 1,
                recalled: 0
            }
        );
        // Blind: observation only predicts nothing; last seen holds cell 0
        // occupied from frame 2: right at k = 1, wrong at k = 2.
        assert_eq!(obs_only.blind_by_k[0].confusion, c(0, 0, 1, 2));
        assert_eq!(obs_only.blind_by_k[1].confusion, c(0, 0, 1, 2));
        assert_eq!(last.blind_by_k[0].confusion, c(1, 0, 0, 2));
        assert_eq!(last.blind_by_k[1].confusion, c(0, 1, 1, 1));
        assert_eq!(last.blind_f1_by_k(), [1.0, 0.0]);
        // Horizon 1 from frames 0, 1, 2 against frames 1, 2, 3: observation
        // only forecasts nothing (3 misses); last seen forecasts its memory:
        // [1,0,0] vs truth 1 (fp, fn), [0,0,0] vs truth 2 (fn), [1,0,0] vs truth 3 (tp).
        assert_eq!(obs_only.horizon[1].confusion, c(0, 0, 3, 6));
        assert_eq!(last.horizon[1].confusion, c(1, 1, 2, 5));
    }
}
