//! Static structure: walls (line segments) and boxes (rotated rectangles),
//! drawn per episode from the world stream and assembled into a scene kind —
//! a room around the scanner, a corridor through it, or an open floor — with
//! clutter on top.
//!
//! **Scene kinds** (all lengths in metres, robot frame, the robot at the
//! origin and never inside a wall or box):
//!
//! * *room*: a rectangle of walls around the robot, sides drawn from
//!   `room_side_m`, rotated by a uniform angle in `[-45°, 45°)`, the robot
//!   anywhere inside at least `robot_clearance_m` from every wall, with
//!   `doors` gaps of `door_width_m` on random sides (never within
//!   [`CORNER_M`] of a corner or of another door);
//! * *corridor*: two parallel walls `corridor_width_m` apart at a uniform
//!   orientation, the robot between them at least `robot_clearance_m` from
//!   each, long enough to cross the whole world region, with `doors` side
//!   openings near the grid;
//! * *open*: no walls.
//!
//! **Clutter.** Then `clutter_per_100m2` boxes per 100 m² of the room's
//! floor (or of the grid's area for the other kinds), at most
//! [`MAX_BLOCKS`], sides from `box_side_m`, half axis-aligned and half at a
//! uniform angle. A box is kept only if its circumscribed circle stays clear
//! of the walls, of the other boxes and of the robot by [`BOX_GAP_M`], and of
//! every door's centre by [`DOOR_KEEP_CLEAR_M`] (so furniture never seals a
//! door); rejected draws are not retried beyond `4 ×` the count.
//!
//! **Why a list of segments.** Beams and movers meet walls and box sides
//! alike, so both are kept as one list of segments ([`Structure::edges`]):
//! a beam's range is its exact analytic intersection with the nearest
//! segment ([`ray_segment`]), and a mover is clear of the structure iff it
//! is further than its radius from every segment and not inside a box.

use glam::{DVec2, Vec2};
use rand::Rng;
use rand_pcg::Pcg64Mcg;

use common::geometry::GridSpec;

/// Most wall segments of a scene (a room's four sides split by up to
/// [`MAX_DOORS`] doors, or a corridor's two).
pub const MAX_WALLS: usize = 4 + MAX_DOORS;
/// Most doors (gaps in walls) of a scene.
pub const MAX_DOORS: usize = 4;
/// Most boxes of a scene.
pub const MAX_BLOCKS: usize = 48;
/// Doors keep this far from a room's corners and from each other, metres.
pub const CORNER_M: f32 = 0.3;
/// Gap between a box's circumscribed circle and walls, other boxes and the robot, metres.
pub const BOX_GAP_M: f32 = 0.3;
/// No box's circumscribed circle comes within this distance of a door's centre, metres.
pub const DOOR_KEEP_CLEAR_M: f32 = 1.0;

/// How the structure of an episode is drawn. Lengths in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StructureConfig {
    /// Relative chances of a room, a corridor and an open floor.
    pub kind_weights: [f32; 3],
    /// Range of a room's side lengths.
    pub room_side_m: (f32, f32),
    /// Range of a corridor's width (wall to wall).
    pub corridor_width_m: (f32, f32),
    /// Range of the number of doors of a room or a corridor, at most [`MAX_DOORS`].
    pub doors: (usize, usize),
    /// Range of a door's width.
    pub door_width_m: (f32, f32),
    /// Boxes per 100 m² of floor (0 = none).
    pub clutter_per_100m2: f32,
    /// Range of a box's side lengths.
    pub box_side_m: (f32, f32),
    /// No wall comes closer to the robot than this.
    pub robot_clearance_m: f32,
}

impl Default for StructureConfig {
    /// The people-indoor scenes: rooms of 4–14 m, corridors of 1.8–4 m,
    /// 1–3 doors of 0.9–1.6 m, 3 boxes of 0.3–1.5 m per 100 m².
    fn default() -> Self {
        Self {
            kind_weights: [0.5, 0.3, 0.2],
            room_side_m: (4.0, 14.0),
            corridor_width_m: (1.8, 4.0),
            doors: (1, 3),
            door_width_m: (0.9, 1.6),
            clutter_per_100m2: 3.0,
            box_side_m: (0.3, 1.5),
            robot_clearance_m: 0.5,
        }
    }
}

/// Why a [`StructureConfig`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StructureConfigError {
    /// A length range is not finite, positive and ordered.
    #[error(
        "Unable to draw the {what} from [{lo}, {hi}] m since the bounds must be finite, positive and ordered"
    )]
    Range {
        what: &'static str,
        lo: f32,
        hi: f32,
    },
    /// The kind weights are negative, not finite, or all zero.
    #[error(
        "Unable to choose a scene kind from the weights {0:?} since they must be finite, >= 0 and not all 0"
    )]
    KindWeights([f32; 3]),
    /// The door counts are not ordered or exceed [`MAX_DOORS`].
    #[error(
        "Unable to make {0}..={1} doors since the counts must be ordered and at most {MAX_DOORS}"
    )]
    Doors(usize, usize),
    /// The clutter density is negative or not finite.
    #[error("Unable to place {0} boxes per 100 m² since the density must be finite and >= 0")]
    Clutter(f32),
    /// The robot clearance is negative or not finite, or leaves no room in
    /// the smallest room or corridor.
    #[error(
        "Unable to keep walls {0} m from the robot since it must be finite, >= 0 and leave room in the smallest room and corridor"
    )]
    RobotClearance(f32),
}

impl StructureConfig {
    pub fn validate(&self) -> Result<(), StructureConfigError> {
        let range = |what, (lo, hi): (f32, f32)| {
            if lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi {
                Ok(())
            } else {
                Err(StructureConfigError::Range { what, lo, hi })
            }
        };
        range("room sides", self.room_side_m)?;
        range("corridor widths", self.corridor_width_m)?;
        range("door widths", self.door_width_m)?;
        range("box sides", self.box_side_m)?;
        let w = self.kind_weights;
        if !(w.iter().all(|x| x.is_finite() && *x >= 0.0) && w.iter().sum::<f32>() > 0.0) {
            return Err(StructureConfigError::KindWeights(w));
        }
        if self.doors.0 > self.doors.1 || self.doors.1 > MAX_DOORS {
            return Err(StructureConfigError::Doors(self.doors.0, self.doors.1));
        }
        if !(self.clutter_per_100m2.is_finite() && self.clutter_per_100m2 >= 0.0) {
            return Err(StructureConfigError::Clutter(self.clutter_per_100m2));
        }
        let c = self.robot_clearance_m;
        let narrowest = self.room_side_m.0.min(self.corridor_width_m.0);
        if !(c.is_finite() && c >= 0.0 && 2.0 * c < narrowest) {
            return Err(StructureConfigError::RobotClearance(c));
        }
        Ok(())
    }
}

/// A straight wall or box side from `a` to `b`, robot frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    pub a: Vec2,
    pub b: Vec2,
}

/// A box: a rectangle of half sides `half` around `centre`, its first axis
/// at `angle` radians from `+x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    pub centre: Vec2,
    pub half: Vec2,
    pub angle: f32,
}

impl Block {
    /// The box's first axis as a unit vector.
    fn axis(&self) -> Vec2 {
        Vec2::from_angle(self.angle)
    }

    /// Whether `p` lies strictly inside the box.
    #[inline]
    pub fn contains(&self, p: Vec2) -> bool {
        let (u, d) = (self.axis(), p - self.centre);
        d.dot(u).abs() < self.half.x && d.dot(u.perp()).abs() < self.half.y
    }

    /// Radius of the circle around the centre through the corners.
    pub fn circumradius(&self) -> f32 {
        self.half.length()
    }

    /// The corners, counter-clockwise.
    pub fn corners(&self) -> [Vec2; 4] {
        let u = self.axis() * self.half.x;
        let v = self.axis().perp() * self.half.y;
        let c = self.centre;
        [c - u - v, c + u - v, c + u + v, c - u + v]
    }
}

/// A door: the centre of a gap in a wall and the wall's unit normal, so a
/// walker can aim at either side of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Door {
    pub centre: Vec2,
    pub normal: Vec2,
}

/// Which kind of scene an episode has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    Room,
    Corridor,
    Open,
}

/// The static structure of one episode. All lists have their capacity from
/// construction: drawing a new episode's structure allocates nothing.
#[derive(Debug, Clone)]
pub struct Structure {
    kind: SceneKind,
    walls: Vec<Segment>,
    blocks: Vec<Block>,
    doors: Vec<Door>,
    /// Walls and box sides: everything a beam or a mover meets.
    edges: Vec<Segment>,
}

impl Default for Structure {
    fn default() -> Self {
        Self::empty()
    }
}

impl Structure {
    /// No structure (the paper's scenario), with room for any scene.
    pub fn empty() -> Self {
        Self {
            kind: SceneKind::Open,
            walls: Vec::with_capacity(MAX_WALLS),
            blocks: Vec::with_capacity(MAX_BLOCKS),
            doors: Vec::with_capacity(MAX_DOORS),
            edges: Vec::with_capacity(MAX_WALLS + 4 * MAX_BLOCKS),
        }
    }

    /// A hand-built structure (for tests and fixed scenes); at most
    /// [`MAX_WALLS`] walls and [`MAX_BLOCKS`] boxes are kept.
    pub fn from_parts(walls: &[Segment], blocks: &[Block]) -> Self {
        let mut s = Self::empty();
        s.walls.extend(walls.iter().take(MAX_WALLS));
        s.blocks.extend(blocks.iter().take(MAX_BLOCKS));
        s.collect_edges();
        s
    }

    pub fn kind(&self) -> SceneKind {
        self.kind
    }
    pub fn blocks(&self) -> &[Block] {
        &self.blocks
    }
    pub fn doors(&self) -> &[Door] {
        &self.doors
    }
    /// Walls and box sides.
    pub fn edges(&self) -> &[Segment] {
        &self.edges
    }

    /// Whether a disc of `radius` at `p` is clear of the structure: further
    /// than `radius` from every wall and box side and not inside a box.
    #[inline]
    pub fn disc_is_clear(&self, p: Vec2, radius: f32) -> bool {
        self.edges
            .iter()
            .all(|s| point_segment_distance(p, s) > radius)
            && !self.blocks.iter().any(|b| b.contains(p))
    }

    /// Whether a disc of `radius` moving straight from `p` to `q` stays
    /// clear of the structure (`p` itself clear): a disc can only enter a
    /// box by crossing one of its sides.
    pub fn path_is_clear(&self, p: Vec2, q: Vec2, radius: f32) -> bool {
        let path = Segment { a: p, b: q };
        self.edges
            .iter()
            .all(|s| segment_distance(&path, s) > radius)
    }

    /// `self` seen from another frame (`frame` maps its points there),
    /// written into `out`'s lists (their capacity is kept: nothing
    /// allocates). The driving robot's scans and truth see the structure so,
    /// in the current sensor frame.
    pub(crate) fn moved_into(&self, frame: &crate::robot::Rigid, out: &mut Structure) {
        let segment = |s: &Segment| Segment {
            a: frame.point(s.a),
            b: frame.point(s.b),
        };
        out.kind = self.kind;
        out.walls.clear();
        out.walls.extend(self.walls.iter().map(segment));
        out.blocks.clear();
        out.blocks.extend(self.blocks.iter().map(|b| Block {
            centre: frame.point(b.centre),
            half: b.half,
            angle: b.angle + frame.angle,
        }));
        out.doors.clear();
        out.doors.extend(self.doors.iter().map(|d| Door {
            centre: frame.point(d.centre),
            normal: frame.vector(d.normal),
        }));
        out.edges.clear();
        out.edges.extend(self.edges.iter().map(segment));
    }

    /// Draws the structure of a new episode from `rng`; `region` is the
    /// world's rectangle (lo, hi) a corridor must cross, `grid` the grid's.
    pub(crate) fn generate(
        &mut self,
        config: &StructureConfig,
        grid: (Vec2, Vec2),
        region: (Vec2, Vec2),
        rng: &mut Pcg64Mcg,
    ) {
        self.walls.clear();
        self.blocks.clear();
        self.doors.clear();
        let w = config.kind_weights;
        let pick = rng.random_range(0.0..w.iter().sum::<f32>());
        self.kind = if pick < w[0] {
            SceneKind::Room
        } else if pick < w[0] + w[1] {
            SceneKind::Corridor
        } else {
            SceneKind::Open
        };
        let room = match self.kind {
            SceneKind::Room => Some(self.room(config, rng)),
            SceneKind::Corridor => {
                self.corridor(config, region, rng);
                None
            }
            SceneKind::Open => None,
        };
        self.clutter(config, grid, room, rng);
        self.collect_edges();
    }

    /// Walls of a room around the robot; returns the room's frame (its
    /// boxes go inside it).
    fn room(&mut self, config: &StructureConfig, rng: &mut Pcg64Mcg) -> RoomFrame {
        let angle = rng.random_range(-std::f32::consts::FRAC_PI_4..std::f32::consts::FRAC_PI_4);
        let (u, v) = (Vec2::from_angle(angle), Vec2::from_angle(angle).perp());
        let side =
            |rng: &mut Pcg64Mcg| rng.random_range(config.room_side_m.0..=config.room_side_m.1);
        let size = Vec2::new(side(rng), side(rng));
        let c = config.robot_clearance_m;
        // The robot's position in the room's frame (origin at the room's centre).
        let at = Vec2::new(
            rng.random_range(-size.x / 2.0 + c..=size.x / 2.0 - c),
            rng.random_range(-size.y / 2.0 + c..=size.y / 2.0 - c),
        );
        let centre = -(u * at.x + v * at.y);
        let corner = |sx: f32, sy: f32| centre + u * (sx * size.x / 2.0) + v * (sy * size.y / 2.0);
        // Counter-clockwise, so each side's inward normal is its direction's perp.
        let corners = [
            corner(-1.0, -1.0),
            corner(1.0, -1.0),
            corner(1.0, 1.0),
            corner(-1.0, 1.0),
        ];
        let sides: [Segment; 4] = std::array::from_fn(|k| Segment {
            a: corners[k],
            b: corners[(k + 1) % 4],
        });
        let mut doors = DoorPlan::default();
        doors.draw(config, &sides, CORNER_M, rng);
        for (k, side) in sides.iter().enumerate() {
            self.split_by_doors(side, doors.on_side(k), true);
        }
        RoomFrame {
            centre,
            u,
            half: size / 2.0,
        }
    }

    /// Two walls of a corridor through the robot's position, long enough to
    /// cross `region`, with doors near the grid.
    fn corridor(&mut self, config: &StructureConfig, region: (Vec2, Vec2), rng: &mut Pcg64Mcg) {
        let angle = rng.random_range(-std::f32::consts::FRAC_PI_2..std::f32::consts::FRAC_PI_2);
        let (u, v) = (Vec2::from_angle(angle), Vec2::from_angle(angle).perp());
        let width = rng.random_range(config.corridor_width_m.0..=config.corridor_width_m.1);
        let c = config.robot_clearance_m;
        let offset = rng.random_range(-width / 2.0 + c..=width / 2.0 - c);
        let reach = region.0.abs().max(region.1.abs()).length();
        let wall = |side: f32| {
            let across = v * (side * width / 2.0 - offset);
            Segment {
                a: across - u * reach,
                b: across + u * reach,
            }
        };
        let sides = [wall(-1.0), wall(1.0)];
        // Doors anywhere along the middle half of the walls' length within reach.
        let mut doors = DoorPlan::default();
        doors.draw(config, &sides, reach * 0.75, rng);
        for (k, side) in sides.iter().enumerate() {
            self.split_by_doors(side, doors.on_side(k), k == 0);
        }
    }

    /// Pushes `side` as walls with the gaps `doors` (sorted positions along
    /// it and widths), and the doors; the normal points to the left of the
    /// side's direction when `left` (inward for a counter-clockwise room).
    fn split_by_doors(
        &mut self,
        side: &Segment,
        doors: impl Iterator<Item = (f32, f32)>,
        left: bool,
    ) {
        let dir = (side.b - side.a).normalize();
        let normal = if left { dir.perp() } else { -dir.perp() };
        let mut from = 0.0f32;
        for (at, width) in doors {
            let (start, end) = (at - width / 2.0, at + width / 2.0);
            self.walls.push(Segment {
                a: side.a + dir * from,
                b: side.a + dir * start,
            });
            self.doors.push(Door {
                centre: side.a + dir * at,
                normal,
            });
            from = end;
        }
        self.walls.push(Segment {
            a: side.a + dir * from,
            b: side.b,
        });
    }

    /// Boxes at `clutter_per_100m2`, inside the room if there is one, else
    /// anywhere on the grid.
    fn clutter(
        &mut self,
        config: &StructureConfig,
        grid: (Vec2, Vec2),
        room: Option<RoomFrame>,
        rng: &mut Pcg64Mcg,
    ) {
        let area = room.map_or((grid.1 - grid.0).element_product(), |r| {
            4.0 * r.half.element_product()
        });
        let wanted = ((config.clutter_per_100m2 * area / 100.0).round() as usize).min(MAX_BLOCKS);
        for _ in 0..4 * wanted {
            if self.blocks.len() >= wanted {
                break;
            }
            let half = Vec2::new(
                rng.random_range(config.box_side_m.0..=config.box_side_m.1),
                rng.random_range(config.box_side_m.0..=config.box_side_m.1),
            ) / 2.0;
            let tilted: bool = rng.random();
            let angle = if tilted {
                rng.random_range(-std::f32::consts::PI..std::f32::consts::PI)
            } else {
                room.map_or(0.0, |r| r.u.to_angle())
            };
            let centre = match room {
                Some(r) => {
                    let local = Vec2::new(
                        rng.random_range(-r.half.x..=r.half.x),
                        rng.random_range(-r.half.y..=r.half.y),
                    );
                    r.centre + r.u * local.x + r.u.perp() * local.y
                }
                None => Vec2::new(
                    rng.random_range(grid.0.x..=grid.1.x),
                    rng.random_range(grid.0.y..=grid.1.y),
                ),
            };
            let b = Block {
                centre,
                half,
                angle,
            };
            let reach = b.circumradius() + BOX_GAP_M;
            let clear = centre.length() > reach + config.robot_clearance_m
                && self
                    .walls
                    .iter()
                    .all(|w| point_segment_distance(centre, w) > reach)
                && self
                    .blocks
                    .iter()
                    .all(|o| (o.centre - centre).length() > reach + o.circumradius())
                && self
                    .doors
                    .iter()
                    .all(|d| (d.centre - centre).length() > b.circumradius() + DOOR_KEEP_CLEAR_M);
            if clear {
                self.blocks.push(b);
            }
        }
    }

    fn collect_edges(&mut self) {
        self.edges.clear();
        self.edges.extend_from_slice(&self.walls);
        for b in &self.blocks {
            let c = b.corners();
            for k in 0..4 {
                self.edges.push(Segment {
                    a: c[k],
                    b: c[(k + 1) % 4],
                });
            }
        }
    }
}

/// A room's centre, first axis and half sides, where its boxes go.
#[derive(Debug, Clone, Copy)]
struct RoomFrame {
    centre: Vec2,
    u: Vec2,
    half: Vec2,
}

/// The doors of a scene before the walls are split: per door its side,
/// its centre's distance along the side and its width.
#[derive(Debug, Default)]
struct DoorPlan {
    doors: [(usize, f32, f32); MAX_DOORS],
    count: usize,
}

impl DoorPlan {
    /// Draws `config.doors` doors on `sides`, each at least `keep` from
    /// either end of its side (a corner for a room, the far ends for a
    /// corridor) and [`CORNER_M`] from other doors; a door that finds no
    /// place in a few draws is left out.
    fn draw(&mut self, config: &StructureConfig, sides: &[Segment], keep: f32, rng: &mut Pcg64Mcg) {
        let n = rng.random_range(config.doors.0..=config.doors.1);
        for _ in 0..n {
            for _attempt in 0..8 {
                let k = rng.random_range(0..sides.len());
                let width = rng.random_range(config.door_width_m.0..=config.door_width_m.1);
                let length = (sides[k].b - sides[k].a).length();
                let (lo, hi) = (keep + width / 2.0, length - keep - width / 2.0);
                if lo > hi {
                    continue;
                }
                let at = rng.random_range(lo..=hi);
                let apart = self.doors[..self.count].iter().all(|&(side, other, w)| {
                    side != k || (other - at).abs() > (w + width) / 2.0 + CORNER_M
                });
                if apart {
                    self.doors[self.count] = (k, at, width);
                    self.count += 1;
                    break;
                }
            }
        }
        self.doors[..self.count]
            .sort_unstable_by(|a, b| (a.0, a.1).partial_cmp(&(b.0, b.1)).expect("finite"));
    }

    /// The doors on side `k`, by position along it, as (position, width).
    fn on_side(&self, k: usize) -> impl Iterator<Item = (f32, f32)> + '_ {
        self.doors[..self.count]
            .iter()
            .filter(move |d| d.0 == k)
            .map(|&(_, at, w)| (at, w))
    }
}

// ------------------------------------------------------------ geometry

/// Distance along the unit ray `dir` from the origin to segment `s`;
/// `+inf` if it misses. Exact up to rounding: the intersection of the ray
/// `t·dir` with `a + u·(b − a)` solved in closed form (in `f64`). A ray
/// parallel to the segment misses it (a beam grazing a wall edge-on sees
/// nothing).
#[inline]
pub fn ray_segment(dir: Vec2, s: &Segment) -> f32 {
    let (d, a, e) = (dir.as_dvec2(), s.a.as_dvec2(), (s.b - s.a).as_dvec2());
    let denom = d.perp_dot(e);
    if denom == 0.0 {
        return f32::INFINITY;
    }
    let t = a.perp_dot(e) / denom;
    let u = a.perp_dot(d) / denom;
    if t >= 0.0 && (0.0..=1.0).contains(&u) {
        t as f32
    } else {
        f32::INFINITY
    }
}

/// Distance from `p` to the closest point of segment `s`.
#[inline]
pub fn point_segment_distance(p: Vec2, s: &Segment) -> f32 {
    let e = s.b - s.a;
    let ee = e.length_squared();
    let t = if ee > 0.0 {
        ((p - s.a).dot(e) / ee).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (s.a + e * t)).length()
}

/// Distance between two segments: 0 if they cross, else the smallest
/// endpoint-to-segment distance.
pub fn segment_distance(p: &Segment, q: &Segment) -> f32 {
    let orient = |a: DVec2, b: DVec2, c: DVec2| (b - a).perp_dot(c - a);
    let (p0, p1, q0, q1) = (
        p.a.as_dvec2(),
        p.b.as_dvec2(),
        q.a.as_dvec2(),
        q.b.as_dvec2(),
    );
    let (d1, d2) = (orient(q0, q1, p0), orient(q0, q1, p1));
    let (d3, d4) = (orient(p0, p1, q0), orient(p0, p1, q1));
    if d1 * d2 < 0.0 && d3 * d4 < 0.0 {
        return 0.0;
    }
    point_segment_distance(p.a, q)
        .min(point_segment_distance(p.b, q))
        .min(point_segment_distance(q.a, p))
        .min(point_segment_distance(q.b, p))
}

/// The static part of the truth raster: a cell is occupied iff its centre
/// lies within half a cell diagonal (`h = 0.7071 · resolution`, strictly)
/// of a wall or box side, or strictly inside a box. Writes `1` over the
/// first `grid.cells()` entries of `cells` where occupied and leaves the
/// rest.
///
/// *Why this rule for walls:* a wall is a line without thickness, so no
/// cell centre is ever inside it, and the movers' centre-inside rule would
/// leave it out of truth. `h` is the decoder's own tolerance (a cell is
/// observed occupied iff its centre is within `h` of the beam's end along
/// the beam, docs/ARCHITECTURE.md#scan-decoding), so every cell a
/// noise-free scan shows occupied on structure is occupied in truth, up to
/// the beams' lateral spacing (tested: `scanned_structure_is_in_truth`);
/// it also contains every cell the wall passes through, so no wall is ever
/// absent. A stricter rule (only the cells the wall touches) left 5% of the
/// scanned structure cells free in truth. The price is a band one to two
/// cells wide.
pub fn rasterise_structure(grid: &GridSpec, structure: &Structure, cells: &mut [u8]) {
    let res = grid.resolution;
    let h = std::f32::consts::FRAC_1_SQRT_2 * res;
    // (row, col) span of the cells a point range may touch, clipped to the grid.
    let span = |lo: Vec2, hi: Vec2| {
        let rows = crate::truth::index_span(
            grid.robot_row,
            (lo.x + hi.x) / 2.0,
            (hi.x - lo.x) / 2.0,
            res,
            grid.height,
        )?;
        let cols = crate::truth::index_span(
            grid.robot_col,
            (lo.y + hi.y) / 2.0,
            (hi.y - lo.y) / 2.0,
            res,
            grid.width,
        )?;
        Some((rows, cols))
    };
    for s in structure.edges() {
        let Some(((r0, r1), (c0, c1))) = span(s.a.min(s.b), s.a.max(s.b)) else {
            continue;
        };
        for row in r0..=r1 {
            let Some((lo, hi)) = row_candidates(grid, s, row, h) else {
                continue;
            };
            for col in lo.max(c0)..=hi.min(c1) {
                if point_segment_distance(grid.robot_from_cell(row, col), s) < h {
                    cells[grid.index(row, col)] = 1;
                }
            }
        }
    }
    for b in structure.blocks() {
        let r = Vec2::splat(b.circumradius());
        let Some(((r0, r1), (c0, c1))) = span(b.centre - r, b.centre + r) else {
            continue;
        };
        for row in r0..=r1 {
            for col in c0..=c1 {
                if b.contains(grid.robot_from_cell(row, col)) {
                    cells[grid.index(row, col)] = 1;
                }
            }
        }
    }
}

/// The columns of `row` whose centres may lie within `h` of `s` (a
/// superset, widened against rounding; the caller tests each exactly), so a
/// long wall across the grid costs its band, not its bounding box: a point
/// of the row within `h` of `s` is within `h` of the part of `s` whose `x`
/// is within `h` of the row's.
fn row_candidates(grid: &GridSpec, s: &Segment, row: usize, h: f32) -> Option<(usize, usize)> {
    let x = (grid.robot_row as f32 - row as f32) * grid.resolution;
    let w = h * 1.01 + 1e-4;
    let e = s.b - s.a;
    let (t0, t1) = if e.x == 0.0 {
        if (s.a.x - x).abs() > w {
            return None;
        }
        (0.0, 1.0)
    } else {
        let (ta, tb) = ((x - w - s.a.x) / e.x, (x + w - s.a.x) / e.x);
        (ta.min(tb).max(0.0), ta.max(tb).min(1.0))
    };
    if t0 > t1 {
        return None;
    }
    let (ya, yb) = (s.a.y + e.y * t0, s.a.y + e.y * t1);
    let (lo, hi) = (ya.min(yb) - w, ya.max(yb) + w);
    crate::truth::index_span(
        grid.robot_col,
        (lo + hi) / 2.0,
        (hi - lo) / 2.0,
        grid.resolution,
        grid.width,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distances_between_segments() {
        let s = Segment {
            a: Vec2::new(0.0, 0.0),
            b: Vec2::new(4.0, 0.0),
        };
        assert_eq!(point_segment_distance(Vec2::new(2.0, 3.0), &s), 3.0);
        assert_eq!(point_segment_distance(Vec2::new(7.0, 4.0), &s), 5.0);
        let crossing = Segment {
            a: Vec2::new(1.0, -1.0),
            b: Vec2::new(1.0, 1.0),
        };
        assert_eq!(segment_distance(&s, &crossing), 0.0);
        let above = Segment {
            a: Vec2::new(1.0, 2.0),
            b: Vec2::new(3.0, 5.0),
        };
        assert_eq!(segment_distance(&s, &above), 2.0);
    }

    #[test]
    fn rotated_box_contains_and_corners() {
        let b = Block {
            centre: Vec2::new(2.0, 1.0),
            half: Vec2::new(1.0, 0.5),
            angle: std::f32::consts::FRAC_PI_2,
        };
        assert!(b.contains(Vec2::new(2.0, 1.9)));
        assert!(!b.contains(Vec2::new(2.9, 1.0)));
        for c in b.corners() {
            assert!((c - b.centre).length() - b.circumradius() < 1e-5);
        }
    }
}
