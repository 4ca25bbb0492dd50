//! The simulated 2D laser scanner: analytic ray casting against the objects
//! and the static structure, with REP 117 range semantics, an optional
//! random-range noise and the quirks of real devices (dropouts, errors, the
//! "0 = no return" convention).
//!
//! Beam `i` leaves the robot-frame origin at bearing
//! `angle_min + i · angle_increment` (counter-clockwise from `+x`) and
//! returns the distance to the nearest object surface along it:
//! ray–circle intersection for circles, the slab test for axis-aligned
//! squares. A beam that hits nothing within `range_max` returns `+inf` ("no
//! return"); a hit closer than `range_min` returns `-inf` ("too close").
//!
//! Walls and box sides are intersected exactly ([`crate::structure::ray_segment`]);
//! the scanner does not move, so their ranges are computed once per episode
//! ([`Scanner::structure_ranges_into`]) and each scan starts from them, the
//! objects lowering a beam's range where they are nearer (nearest hit wins,
//! so objects and walls occlude each other).
//!
//! **Quirks**, applied after the noise, each from the sensor stream and only
//! when its rate is non-zero (so the paper's scans are unchanged):
//! `dropout` turns a beam into "no return" (dark, glancing or glass
//! surfaces), `error_rate` into NaN (a measurement error), and
//! [`NoReturn::Zero`] reports every no-return and too-close beam as `0`, as
//! the Hokuyo ROS drivers do (0 is below `range_min`, so the decoder reads it
//! as "says nothing", exactly as it reads the real device).
//!
//! Only the beams whose bearing falls inside an object's angular extent (as
//! seen from the robot, widened by one beam on each side) are intersected
//! with it, so the cost of a scan is the beam count plus the beams actually
//! covered by objects, not beams × objects.

use std::f64::consts::TAU;

use glam::Vec2;
use rand::Rng;
use thiserror::Error;

use super::BufferTooSmall;
use super::structure::{Structure, ray_segment};
use super::world::{Object, Shape};
use common::geometry::GridSpec;
use common::scan::{ScanError, ScanGeometry};

/// The scanner's configuration. `Default` is the paper's: 360° at 0.5°
/// (720 beams), `range_max` covering the grid, no noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScannerConfig {
    /// Number of beams, `1..=`[`common::msg::MAX_BEAMS`].
    pub beam_count: usize,
    /// Bearing of beam 0, radians, counter-clockwise from `+x`.
    pub angle_min: f32,
    /// Bearing step between consecutive beams, radians; non-zero, may be negative.
    pub angle_increment: f32,
    /// Shortest measurable range, metres.
    pub range_min: f32,
    /// Longest measurable range, metres; `None` = the grid's farthest cell
    /// corner ([`GridSpec::max_corner_distance`]), so every cell can be seen.
    pub range_max: Option<f32>,
    /// Probability in `[0, 1]` that a beam returns a uniformly random range in
    /// `[range_min, range_max]` instead of its true one (paper: 0.01).
    pub noise: f32,
    /// Probability in `[0, 1]` that a beam returns no echo at all.
    pub dropout: f32,
    /// Probability in `[0, 1]` that a beam reports a measurement error (NaN).
    pub error_rate: f32,
    /// How the scanner reports "no return" and "too close".
    pub no_return: NoReturn,
}

/// How a scanner reports a beam without a usable echo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoReturn {
    /// REP 117: `+inf` when nothing is within `range_max`, `-inf` when the
    /// echo is closer than `range_min` (the paper's simulator).
    Infinity,
    /// `0` for both, as the Hokuyo ROS drivers send (below `range_min`).
    Zero,
}

impl Default for ScannerConfig {
    fn default() -> Self {
        Self::field_of_view(720, std::f32::consts::TAU)
    }
}

impl ScannerConfig {
    /// `beam_count` beams spread evenly over `fov` radians centred on `+x`
    /// (the robot's forward direction). A full circle (`fov = 2π`) starts at
    /// `-π`, like a ROS 360° scanner, and does not repeat the first bearing.
    pub fn field_of_view(beam_count: usize, fov: f32) -> Self {
        let full = (fov - std::f32::consts::TAU).abs() < 1e-6;
        let increment = if full || beam_count <= 1 {
            fov / beam_count.max(1) as f32
        } else {
            fov / (beam_count - 1) as f32
        };
        Self {
            beam_count,
            angle_min: -fov / 2.0,
            angle_increment: increment,
            range_min: 0.05,
            range_max: None,
            noise: 0.0,
            dropout: 0.0,
            error_rate: 0.0,
            no_return: NoReturn::Infinity,
        }
    }

    /// The scanner of the legtracker recordings the team measures on (a
    /// Hokuyo behind the leg_tracker bags, see docs/DESIGN-DECISIONS.md):
    /// 768 beams from -135° over 269.6° (beam 767 at +134.6°), 0.03–11 m,
    /// "0 = no return", 5% dropouts and 0.1% errors.
    ///
    /// The recordings show 11% zeros and 0.2% `+inf`; most zeros of a real
    /// room are beams that leave through doors and windows beyond 11 m,
    /// which the simulator produces by geometry, so only the rest is drawn
    /// as dropouts.
    pub fn legtracker() -> Self {
        Self {
            beam_count: 768,
            angle_min: (-135.0f32).to_radians(),
            angle_increment: (269.6f32 / 767.0).to_radians(),
            range_min: 0.03,
            range_max: Some(11.0),
            noise: 0.0,
            dropout: 0.05,
            error_rate: 0.001,
            no_return: NoReturn::Zero,
        }
    }

    /// Checks the configuration and resolves `range_max` for `grid`. The
    /// beam layout is checked by the decoder's own rules
    /// ([`ScanGeometry::validate`]), so the simulator never publishes a scan
    /// that a filter would refuse.
    pub fn resolve(&self, grid: &GridSpec) -> Result<ScanGeometry, ScannerConfigError> {
        let geometry = ScanGeometry {
            beam_count: self.beam_count,
            angle_min: self.angle_min,
            angle_increment: self.angle_increment,
            range_min: self.range_min,
            range_max: self.range_max.unwrap_or_else(|| grid.max_corner_distance()),
        };
        geometry.validate()?;
        if !(0.0..=1.0).contains(&self.noise) {
            return Err(ScannerConfigError::Noise(self.noise));
        }
        if !(0.0..=1.0).contains(&self.dropout) {
            return Err(ScannerConfigError::Dropout(self.dropout));
        }
        if !(0.0..=1.0).contains(&self.error_rate) {
            return Err(ScannerConfigError::ErrorRate(self.error_rate));
        }
        Ok(geometry)
    }
}

/// Why a [`ScannerConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScannerConfigError {
    /// The beam layout or range limits are invalid.
    #[error(transparent)]
    Geometry(#[from] ScanError),
    /// The noise probability is outside `[0, 1]` (or NaN).
    #[error("Unable to use a scan noise of {0} since it is a probability in [0, 1]")]
    Noise(f32),
    /// The dropout probability is outside `[0, 1]` (or NaN).
    #[error("Unable to use a beam dropout of {0} since it is a probability in [0, 1]")]
    Dropout(f32),
    /// The error probability is outside `[0, 1]` (or NaN).
    #[error("Unable to use a beam error rate of {0} since it is a probability in [0, 1]")]
    ErrorRate(f32),
}

/// Bearing of beam `i`, radians (in `f64` so that the last beam of a long
/// scan is as exact as the first).
fn bearing(g: &ScanGeometry, i: usize) -> f64 {
    f64::from(g.angle_min) + i as f64 * f64::from(g.angle_increment)
}

/// A scanner with its beam directions precomputed.
#[derive(Debug, Clone)]
pub struct Scanner {
    geometry: ScanGeometry,
    noise: f32,
    dropout: f32,
    error_rate: f32,
    no_return: NoReturn,
    /// Unit direction of every beam, robot frame.
    directions: Vec<Vec2>,
}

impl Scanner {
    pub fn new(config: &ScannerConfig, grid: &GridSpec) -> Result<Self, ScannerConfigError> {
        let geometry = config.resolve(grid)?;
        let directions = (0..geometry.beam_count)
            .map(|i| {
                let (sin, cos) = bearing(&geometry, i).sin_cos();
                Vec2::new(cos as f32, sin as f32)
            })
            .collect();
        Ok(Self {
            geometry,
            noise: config.noise,
            dropout: config.dropout,
            error_rate: config.error_rate,
            no_return: config.no_return,
            directions,
        })
    }

    pub fn geometry(&self) -> &ScanGeometry {
        &self.geometry
    }

    /// The noise-free ranges of all beams against `objects`, written to the
    /// first `beam_count` entries of `ranges`.
    pub fn cast_into(&self, objects: &[Object], ranges: &mut [f32]) -> Result<(), BufferTooSmall> {
        let out = self.prefix(ranges)?;
        out.fill(f32::INFINITY);
        self.cast_objects(objects, out);
        Ok(())
    }

    /// As [`Self::cast_into`], starting from the raw ranges of the static
    /// structure (from [`Self::structure_ranges_into`]) instead of nothing.
    pub fn cast_onto_into(
        &self,
        structure_ranges: &[f32],
        objects: &[Object],
        ranges: &mut [f32],
    ) -> Result<(), BufferTooSmall> {
        let out = self.prefix(ranges)?;
        out.copy_from_slice(&structure_ranges[..out.len()]);
        self.cast_objects(objects, out);
        Ok(())
    }

    /// The raw (unclipped) distance along every beam to the nearest wall or
    /// box side of `structure`, `+inf` where none: what
    /// [`Self::cast_onto_into`] starts from. Each segment is tested only
    /// against the beams within its bearing arc (as movers are), so a
    /// driving robot can afford it every step.
    pub fn structure_ranges_into(
        &self,
        structure: &Structure,
        ranges: &mut [f32],
    ) -> Result<(), BufferTooSmall> {
        let out = self.prefix(ranges)?;
        out.fill(f32::INFINITY);
        let beams = out.len();
        for s in structure.edges() {
            let hit = |i: usize| {
                let t = ray_segment(self.directions[i], s);
                if t < out[i] {
                    out[i] = t;
                }
            };
            // A segment not through the origin is seen within the arc from
            // one end's bearing to the other's (narrower than π); a beam
            // hits it only there.
            let (a, b) = (s.a.as_dvec2(), s.b.as_dvec2());
            let width = a.perp_dot(b).atan2(a.dot(b));
            if width.abs() < std::f64::consts::PI - 1e-6 {
                let start = if width >= 0.0 { a } else { b };
                for_each_beam_in_arc(&self.geometry, start.y.atan2(start.x), width.abs(), hit);
            } else {
                (0..beams).for_each(hit);
            }
        }
        Ok(())
    }

    /// The first `beam_count` entries of `ranges`.
    fn prefix<'a>(&self, ranges: &'a mut [f32]) -> Result<&'a mut [f32], BufferTooSmall> {
        let (needed, got) = (self.geometry.beam_count, ranges.len());
        ranges
            .get_mut(..needed)
            .ok_or(BufferTooSmall { needed, got })
    }

    /// Lowers `out` where objects are nearer, then applies REP 117's limits.
    fn cast_objects(&self, objects: &[Object], out: &mut [f32]) {
        for object in objects {
            self.cast_object(object, out);
        }
        let (lo, hi) = (self.geometry.range_min, self.geometry.range_max);
        for r in out.iter_mut() {
            if *r > hi {
                *r = f32::INFINITY;
            } else if *r < lo {
                *r = f32::NEG_INFINITY;
            }
        }
    }

    /// Replaces each of the first `beam_count` ranges, independently with
    /// probability `noise`, by a uniform random range in
    /// `[range_min, range_max]`.
    pub fn add_noise<R: Rng>(&self, rng: &mut R, ranges: &mut [f32]) {
        let (lo, hi) = (self.geometry.range_min, self.geometry.range_max);
        let n = self.geometry.beam_count.min(ranges.len());
        for_each_chosen(rng, self.noise, n, |rng, i| {
            ranges[i] = rng.random_range(lo..=hi);
        });
    }

    /// The device's quirks, in order: dropouts (no return), errors (NaN),
    /// then the no-return convention. Draws nothing for a zero rate.
    pub fn add_quirks<R: Rng>(&self, rng: &mut R, ranges: &mut [f32]) {
        let n = self.geometry.beam_count.min(ranges.len());
        for_each_chosen(rng, self.dropout, n, |_, i| ranges[i] = f32::INFINITY);
        for_each_chosen(rng, self.error_rate, n, |_, i| ranges[i] = f32::NAN);
        if self.no_return == NoReturn::Zero {
            for r in &mut ranges[..n] {
                if r.is_infinite() {
                    *r = 0.0;
                }
            }
        }
    }

    /// Lowers the ranges of the beams that hit `object`.
    fn cast_object(&self, object: &Object, out: &mut [f32]) {
        let c = object.centre;
        let reach = object.bounding_radius();
        let dist = c.length();
        if dist - reach > self.geometry.range_max {
            return;
        }
        let mut hit = |i: usize| {
            let t = ray_hit(object, self.directions[i]);
            if t < out[i] {
                out[i] = t;
            }
        };
        if dist <= reach {
            // The robot is inside the bounding circle: every bearing may hit.
            (0..self.geometry.beam_count).for_each(&mut hit);
            return;
        }
        let half_width = f64::from(reach / dist).asin();
        let centre_bearing = f64::from(c.y).atan2(f64::from(c.x));
        for_each_beam_in_arc(
            &self.geometry,
            centre_bearing - half_width,
            2.0 * half_width,
            hit,
        );
    }
}

/// Calls `f(rng, i)` for each `i` in `0..n` chosen independently with
/// probability `p`, in increasing order.
///
/// Rather than one draw per beam, it draws the gap to the next chosen beam
/// (geometric: `P(gap = k) = (1 − p)^k · p`), so a scan costs one draw per
/// chosen beam plus whatever `f` draws — about 15 at the paper's 1% of 720
/// beams — and none at all for `p = 0`. Beams are visited in order, so the
/// draws are reproducible.
fn for_each_chosen<R: Rng>(rng: &mut R, p: f32, n: usize, mut f: impl FnMut(&mut R, usize)) {
    if p <= 0.0 {
        return;
    }
    // ln(1 − p) < 0, accurate for tiny p; −inf for p = 1 makes every gap 0.
    let log_keep = (-f64::from(p)).ln_1p();
    let mut next = 0usize;
    loop {
        // 1 − U ∈ (0, 1], so the logarithm is finite and ≤ 0 and the
        // gap a non-negative number (never NaN).
        let gap = ((1.0 - rng.random::<f64>()).ln() / log_keep).floor();
        if gap >= (n - next) as f64 {
            return;
        }
        let i = next + gap as usize;
        f(rng, i);
        next = i + 1;
    }
}

/// Calls `f` once for every beam whose bearing lies in the arc
/// `[start, start + width]` (modulo 2π, `width <= π`), plus possibly one
/// neighbour on either side; `f` must therefore test exactly.
fn for_each_beam_in_arc(g: &ScanGeometry, start: f64, width: f64, mut f: impl FnMut(usize)) {
    // Mirror a negative increment into a positive one: bearing θ of the
    // original fan is -θ of the mirrored one.
    let (first_bearing, step, start) = if g.angle_increment > 0.0 {
        (f64::from(g.angle_min), f64::from(g.angle_increment), start)
    } else {
        (
            -f64::from(g.angle_min),
            -f64::from(g.angle_increment),
            -(start + width),
        )
    };
    let n = g.beam_count as i64;
    let fan_end = n as f64 * step;
    // Arc start relative to beam 0, in [0, 2π); the copy one turn earlier
    // catches an arc that straddles beam 0, later turns a fan wider than 2π.
    let mut offset = (start - first_bearing).rem_euclid(TAU) - TAU;
    while offset <= fan_end {
        let lo = ((offset / step).ceil() as i64 - 1).max(0);
        let hi = (((offset + width) / step).floor() as i64 + 1).min(n - 1);
        for i in lo..=hi {
            f(i as usize);
        }
        offset += TAU;
    }
}

/// Distance along the unit ray `dir` from the origin to `object`'s surface;
/// `+inf` if it misses, `0` if the origin is inside.
#[inline]
fn ray_hit(object: &Object, dir: Vec2) -> f32 {
    let c = object.centre;
    let s = object.size;
    match object.shape {
        Shape::Circle => {
            let along = c.dot(dir);
            let across = dir.perp_dot(c);
            let slack = s * s - across * across;
            if slack < 0.0 {
                return f32::INFINITY;
            }
            let half_chord = slack.sqrt();
            if along - half_chord >= 0.0 {
                along - half_chord
            } else if along + half_chord >= 0.0 {
                0.0
            } else {
                f32::INFINITY
            }
        }
        Shape::Square => {
            let (x_in, x_out) = slab(c.x, s, dir.x);
            let (y_in, y_out) = slab(c.y, s, dir.y);
            let t_in = x_in.max(y_in);
            let t_out = x_out.min(y_out);
            if t_in > t_out || t_out < 0.0 {
                f32::INFINITY
            } else {
                t_in.max(0.0)
            }
        }
    }
}

/// The interval of ray parameters `t` for which `t·d` lies in the slab
/// `[centre - half, centre + half]` along one axis.
#[inline]
fn slab(centre: f32, half: f32, d: f32) -> (f32, f32) {
    let (near, far) = (centre - half, centre + half);
    if d == 0.0 {
        if near < 0.0 && 0.0 < far {
            (f32::NEG_INFINITY, f32::INFINITY)
        } else {
            (f32::INFINITY, f32::NEG_INFINITY)
        }
    } else {
        let (a, b) = (near / d, far / d);
        (a.min(b), a.max(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry(beam_count: usize, angle_min: f32, angle_increment: f32) -> ScanGeometry {
        ScanGeometry {
            beam_count,
            angle_min,
            angle_increment,
            range_min: 0.0,
            range_max: 10.0,
        }
    }

    /// The beams whose bearing (mod 2π) lies in the arc, by brute force.
    fn brute_force(g: &ScanGeometry, start: f64, width: f64) -> Vec<usize> {
        (0..g.beam_count)
            .filter(|&i| (bearing(g, i) - start).rem_euclid(TAU) <= width)
            .collect()
    }

    fn visited(g: &ScanGeometry, start: f64, width: f64) -> Vec<usize> {
        let mut v = Vec::new();
        for_each_beam_in_arc(g, start, width, |i| v.push(i));
        v
    }

    #[test]
    fn arc_visits_every_covered_beam_and_few_others() {
        let fans = [
            geometry(720, -std::f32::consts::PI, 0.5f32.to_radians()),
            geometry(100, 0.3, -0.01),
            geometry(37, 2.0, 0.2),
            geometry(1000, -1.0, 0.01),
        ];
        for g in &fans {
            for k in 0..97 {
                let start = -4.0 + 0.09 * k as f64;
                let width = 0.013 * (k % 23) as f64;
                let want = brute_force(g, start, width);
                let got = visited(g, start, width);
                for i in &want {
                    assert!(
                        got.contains(i),
                        "beam {i} missed for arc {start}+{width} on {g:?}"
                    );
                }
                assert!(
                    got.len() <= want.len() + 4,
                    "{} visited, {} needed",
                    got.len(),
                    want.len()
                );
            }
        }
    }

    #[test]
    fn ray_hits_circle_and_square_at_analytic_distance() {
        let circle = Object::new(0, Shape::Circle, Vec2::new(3.0, 4.0), Vec2::ZERO, 1.0);
        let d = Vec2::new(3.0, 4.0) / 5.0;
        assert!((ray_hit(&circle, d) - 4.0).abs() < 1e-6);
        assert_eq!(ray_hit(&circle, -d), f32::INFINITY);

        let square = Object::new(0, Shape::Square, Vec2::new(0.0, 5.0), Vec2::ZERO, 1.5);
        assert!((ray_hit(&square, Vec2::Y) - 3.5).abs() < 1e-6);
        // The 45° ray reaches the near face y = 3.5 at x = 3.5, beyond the
        // square's extent |x| <= 1.5: a miss.
        let diag = Vec2::new(1.0, 1.0).normalize();
        assert_eq!(ray_hit(&square, diag), f32::INFINITY);
        // A ray exactly along an axis with the origin outside the other slab.
        let beside = Object::new(0, Shape::Square, Vec2::new(5.0, 2.0), Vec2::ZERO, 1.0);
        assert_eq!(ray_hit(&beside, Vec2::X), f32::INFINITY);
        let ahead = Object::new(0, Shape::Square, Vec2::new(5.0, 0.5), Vec2::ZERO, 1.0);
        assert_eq!(ray_hit(&ahead, Vec2::X), 4.0);
    }

    #[test]
    fn origin_inside_gives_zero() {
        let circle = Object::new(0, Shape::Circle, Vec2::new(0.2, 0.0), Vec2::ZERO, 1.0);
        assert_eq!(ray_hit(&circle, Vec2::Y), 0.0);
        let square = Object::new(0, Shape::Square, Vec2::new(0.2, 0.0), Vec2::ZERO, 1.0);
        assert_eq!(ray_hit(&square, -Vec2::X), 0.0);
    }

    #[test]
    fn field_of_view_layouts() {
        let full = ScannerConfig::default();
        assert_eq!(full.beam_count, 720);
        assert_eq!(full.angle_min, -std::f32::consts::PI);
        assert!((full.angle_increment - 0.5f32.to_radians()).abs() < 1e-9);
        let front = ScannerConfig::field_of_view(181, 180f32.to_radians());
        assert!((front.angle_min + std::f32::consts::FRAC_PI_2).abs() < 1e-6);
        let last = front.angle_min + 180.0 * front.angle_increment;
        assert!((last - std::f32::consts::FRAC_PI_2).abs() < 1e-5);
    }
}
