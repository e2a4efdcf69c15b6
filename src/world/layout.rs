//! The vector scene of a procedural town, in metres in the image frame (u east, v south,
//! origin at the image's top-left corner): terrain parameters, roads, blocks, buildings,
//! trees, vehicles, parking lots, pools and fires. Everything is drawn from one ChaCha8
//! stream seeded by (seed, style), so a layout is the same on every machine.

use std::collections::BTreeSet;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::geom::*;
use super::noise;
use super::Style;

/// Class ids of the class map (see `CLASSES` in mod.rs for names and palette).
pub mod class {
    pub const GRASS: u8 = 1;
    pub const FIELD: u8 = 2;
    pub const TREE: u8 = 3;
    pub const BARE_SOIL: u8 = 4;
    pub const WATER: u8 = 5;
    pub const ROAD: u8 = 6;
    pub const PAVEMENT: u8 = 7;
    pub const BUILDING: u8 = 8;
    pub const VEHICLE: u8 = 9;
    pub const FIRE: u8 = 10;
    pub const SMOKE: u8 = 11;
}

/// Per-style knobs.
struct Params {
    town_frac: f32,
    block: P2,
    jitter: f32,
    street_half: f32,
    sidewalk: f32,
    forest_thr: f32,
    soil_thr: f32,
}

fn params(style: Style) -> Params {
    match style {
        Style::Dense => Params {
            town_frac: 0.40,
            block: [88.0, 76.0],
            jitter: 0.05,
            street_half: 5.0,
            sidewalk: 2.5,
            forest_thr: 0.66,
            soil_thr: 0.70,
        },
        Style::Suburb => Params {
            town_frac: 0.43,
            block: [124.0, 66.0],
            jitter: 0.10,
            street_half: 3.5,
            sidewalk: 1.2,
            forest_thr: 0.60,
            soil_thr: 0.72,
        },
        Style::Industrial => Params {
            town_frac: 0.40,
            block: [172.0, 132.0],
            jitter: 0.04,
            street_half: 6.0,
            sidewalk: 0.0,
            forest_thr: 0.67,
            soil_thr: 0.64,
        },
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Roof {
    Flat,
    Gable,
    Hip,
    Metal,
}

impl Roof {
    pub fn name(self) -> &'static str {
        match self {
            Roof::Flat => "flat",
            Roof::Gable => "gable",
            Roof::Hip => "hip",
            Roof::Metal => "metal",
        }
    }
}

pub struct Part {
    pub rect: Rect,
    pub poly: Convex,
}

pub struct Building {
    pub parts: Vec<Part>,
    /// Footprint outline (4 corners, or 6 for an L shape).
    pub outline: Vec<P2>,
    pub height: f32,
    pub roof: Roof,
    pub colour: [f32; 3],
    /// Rooftop units (flat and metal roofs).
    pub details: Vec<Rect>,
    /// The footprint swept along the shadow vector, one hull per part.
    pub shadow: Vec<Convex>,
    pub bb: BBox,
    pub seed: u32,
    pub burning: bool,
    /// A farmstead outside the town.
    pub rural: bool,
}

impl Building {
    pub fn area(&self) -> f32 {
        let n = self.outline.len();
        let mut a = 0.0;
        for i in 0..n {
            let (p, q) = (self.outline[i], self.outline[(i + 1) % n]);
            a += p[0] * q[1] - q[0] * p[1];
        }
        (a * 0.5).abs()
    }
    #[inline]
    pub fn sdf(&self, p: P2) -> (f32, usize) {
        let mut best = (f32::INFINITY, 0);
        for (i, part) in self.parts.iter().enumerate() {
            let d = part.poly.sdf(p);
            if d < best.0 {
                best = (d, i);
            }
        }
        best
    }
}

pub struct Tree {
    pub c: P2,
    pub r: f32,
    pub colour: [f32; 3],
    pub height: f32,
}

pub struct Car {
    pub rect: Rect,
    pub poly: Convex,
    pub colour: [f32; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Surface {
    Lawn,
    Soil,
    Pavement,
}

pub struct Patch {
    pub poly: Convex,
    pub surface: Surface,
}

/// A parking lot: rows of stalls across its axis, back to back, with aisles between.
pub struct Lot {
    pub rect: Rect,
    pub poly: Convex,
    pub rows: Vec<f32>,
}

pub const STALL_W: f32 = 2.6;
pub const STALL_D: f32 = 5.0;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoadKind {
    Arterial,
    Street,
    Track,
}

pub struct Road {
    pub a: P2,
    pub b: P2,
    pub half: f32,
    pub sidewalk: f32,
    pub kind: RoadKind,
}

impl Road {
    pub fn bb(&self) -> BBox {
        grow(bbox_of(&[self.a, self.b]), self.half + self.sidewalk + 1.0)
    }
}

pub struct Fire {
    pub building: usize,
    pub src: P2,
    pub radius: f32,
    /// Unit vector the smoke drifts towards.
    pub wind: P2,
    pub plume: f32,
    pub seed: u32,
}

struct River {
    o: P2,
    dir: P2,
    amp: [f32; 2],
    k: [f32; 2],
    ph: [f32; 2],
    half: f32,
}

/// Terrain: land cover as a function of position (water, forest, soil, field parcels).
pub struct Ground {
    pub seed: u32,
    river: Option<River>,
    ponds: Vec<(P2, f32)>,
    forest_thr: f32,
    soil_thr: f32,
    parcel_ax: P2,
    parcel: P2,
}

pub fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

pub fn mul(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

impl Ground {
    /// How far inside open water p lies, in metres (negative outside).
    pub fn water(&self, p: P2) -> f32 {
        let mut w = f32::NEG_INFINITY;
        if let Some(r) = &self.river {
            let d = sub(p, r.o);
            let (a, b) = (dot(d, r.dir), dot(d, perp(r.dir)));
            let (p0, p1) = (r.k[0] * a + r.ph[0], r.k[1] * a + r.ph[1]);
            let centre = r.amp[0] * libm::sinf(p0) + r.amp[1] * libm::sinf(p1);
            let slope = r.amp[0] * r.k[0] * libm::cosf(p0) + r.amp[1] * r.k[1] * libm::cosf(p1);
            let dist = (b - centre).abs() / (1.0 + slope * slope).sqrt();
            let half = r.half * (0.8 + 0.4 * noise::value(a / 160.0, 0.5, self.seed ^ 0x11));
            w = half - dist;
        }
        for &(c, r) in &self.ponds {
            let wob = r * (0.75 + 0.5 * noise::fbm(p[0] / 30.0, p[1] / 30.0, 2, self.seed ^ 0x12));
            w = w.max(wob - len(sub(p, c)));
        }
        w
    }

    /// Colour (0-255 floats) and class of bare terrain at p.
    pub fn sample(&self, p: P2) -> ([f32; 3], u8) {
        let s = self.seed;
        let (x, y) = (p[0], p[1]);
        let grain = noise::fbm(x / 7.0, y / 7.0, 2, s ^ 0x21);
        let w = self.water(p);
        if w > 0.0 {
            let depth = (w / 7.0).min(1.0);
            let ripple = noise::value(x / 2.5, y / 4.0, s ^ 0x22) - 0.5;
            let c = mix([80.0, 94.0, 70.0], [26.0, 54.0, 74.0], depth);
            return (mix(c, [58.0, 92.0, 112.0], 0.15 + 0.2 * ripple), class::WATER);
        }
        let f = noise::fbm(x / 260.0, y / 260.0, 4, s ^ 0x01);
        if f > self.forest_thr {
            return (canopy(p, s ^ 0x02, 4.2), class::TREE);
        }
        if w > -2.5 {
            return (mul([96.0, 110.0, 70.0], 0.9 + 0.2 * grain), class::GRASS);
        }
        let soil = noise::fbm(x / 140.0, y / 140.0, 3, s ^ 0x03);
        if soil > self.soil_thr {
            let c = mix([158.0, 134.0, 104.0], [128.0, 108.0, 84.0], noise::fbm(x / 25.0, y / 25.0, 2, s ^ 0x04));
            let clods = noise::fbm(x / 1.6, y / 1.6, 2, s ^ 0x07);
            return (mul(c, 0.84 + 0.2 * grain + 0.14 * clods), class::BARE_SOIL);
        }
        // Field parcels on a rotated brick grid, some split in two.
        let q = [dot(p, self.parcel_ax), dot(p, perp(self.parcel_ax))];
        let (sa, sb) = (self.parcel[0], self.parcel[1]);
        let ib = (q[1] / sb).floor() as i32;
        let shift = noise::unit(noise::hash2(ib, 0, s ^ 0x05)) * sa;
        let qa = (q[0] + shift) / sa;
        let ia = qa.floor() as i32;
        let mut h = noise::hash2(ia, ib, s ^ 0x06);
        let mut fa = qa - qa.floor();
        let mut wa = sa;
        if h & 1 == 1 {
            let f2 = fa * 2.0;
            let half = f2.floor();
            fa = f2 - half;
            wa = sa * 0.5;
            h = noise::hash(h ^ (half as u32 + 1));
        }
        let qb = q[1] / sb;
        let fb = qb - qb.floor();
        let edge = (fa.min(1.0 - fa) * wa).min(fb.min(1.0 - fb) * sb);
        if edge < 1.2 {
            return (mul([88.0, 100.0, 62.0], 0.9 + 0.2 * grain), class::GRASS);
        }
        let tint = 0.92 + 0.16 * noise::unit(noise::hash(h));
        let kind = h % 100;
        let (base, cls, rows) = match kind {
            0..=27 => ([92.0, 128.0, 58.0], class::FIELD, true),
            28..=47 => ([186.0, 168.0, 104.0], class::FIELD, true),
            48..=61 => ([124.0, 100.0, 74.0], class::FIELD, true),
            62..=83 => ([106.0, 130.0, 70.0], class::GRASS, false),
            84..=93 => ([152.0, 142.0, 98.0], class::FIELD, true),
            _ => ([138.0, 144.0, 88.0], class::GRASS, false),
        };
        let mut c = mul(base, tint * (0.92 + 0.16 * grain));
        if rows {
            let along = if (h >> 8) & 1 == 0 { q[0] } else { q[1] };
            let t = along / 3.5 - (along / 3.5).floor();
            let stripe = (t - 0.5).abs() * 2.0;
            c = mul(c, 0.93 + 0.12 * stripe);
        }
        (c, cls)
    }
}

/// Tree canopy texture: cellular crowns of size `cell` metres, lit at the crown centre.
pub fn canopy(p: P2, seed: u32, cell: f32) -> [f32; 3] {
    let (d, h) = noise::worley(p[0] / cell, p[1] / cell, seed);
    let crown = (1.0 - d * 1.25).max(0.0);
    let tone = noise::unit(h);
    let lit = mix([58.0, 84.0, 44.0], [84.0, 108.0, 56.0], tone);
    let c = mix([26.0, 40.0, 24.0], lit, crown.sqrt());
    mul(c, 0.9 + 0.2 * noise::value(p[0] / 1.3, p[1] / 1.3, seed ^ 0x77))
}

pub struct Scene {
    pub size: f32,
    pub style: Style,
    /// Unit vector towards the sun in the u-v plane, and its elevation (radians).
    pub sun_dir: P2,
    pub sun_elev: f32,
    /// sin and cos of the elevation, for roof shading on every roof pixel.
    pub sun_sin_elev: f32,
    pub sun_cos_elev: f32,
    pub sun_azimuth_deg: f32,
    pub wind_towards_deg: f32,
    pub ground: Ground,
    pub patches: Vec<Patch>,
    pub lots: Vec<Lot>,
    pub roads: Vec<Road>,
    pub pools: Vec<Rect>,
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub cars: Vec<Car>,
    pub fires: Vec<Fire>,
}

const FLAT: &[[f32; 3]] = &[
    [150.0, 150.0, 148.0],
    [176.0, 172.0, 164.0],
    [120.0, 122.0, 126.0],
    [202.0, 200.0, 196.0],
    [96.0, 96.0, 100.0],
    [166.0, 150.0, 130.0],
    [140.0, 130.0, 120.0],
];
const PITCHED: &[[f32; 3]] = &[
    [170.0, 88.0, 62.0],
    [150.0, 70.0, 52.0],
    [124.0, 82.0, 64.0],
    [86.0, 88.0, 96.0],
    [112.0, 114.0, 120.0],
    [142.0, 102.0, 82.0],
    [72.0, 74.0, 82.0],
    [178.0, 112.0, 82.0],
];
const METAL: &[[f32; 3]] =
    &[[186.0, 190.0, 194.0], [210.0, 212.0, 214.0], [118.0, 134.0, 152.0], [160.0, 166.0, 170.0], [142.0, 92.0, 72.0]];
const TREES: &[[f32; 3]] =
    &[[52.0, 82.0, 42.0], [62.0, 92.0, 46.0], [46.0, 72.0, 40.0], [74.0, 98.0, 52.0], [58.0, 88.0, 58.0]];

fn car_colour(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let u: f32 = rng.random();
    if u < 0.25 {
        [222.0, 222.0, 220.0]
    } else if u < 0.45 {
        [30.0, 30.0, 34.0]
    } else if u < 0.70 {
        [142.0, 144.0, 148.0]
    } else if u < 0.80 {
        [40.0, 62.0, 124.0]
    } else if u < 0.90 {
        [156.0, 32.0, 30.0]
    } else {
        [rng.random_range(40.0..200.0), rng.random_range(40.0..200.0), rng.random_range(40.0..200.0)]
    }
}

fn pick(rng: &mut ChaCha8Rng, pal: &[[f32; 3]]) -> [f32; 3] {
    let c = pal[rng.random_range(0..pal.len())];
    mul(c, rng.random_range(0.92..1.08))
}

/// Scene construction state: the random stream, the grid frame and the scene so far.
struct Gen {
    rng: ChaCha8Rng,
    p: Params,
    c: P2,
    ex: P2,
    ey: P2,
    shadow: P2,
    s: Scene,
}

impl Gen {
    fn world(&self, l: P2) -> P2 {
        add(self.c, add(scale(self.ex, l[0]), scale(self.ey, l[1])))
    }
    fn local(&self, p: P2) -> P2 {
        let d = sub(p, self.c);
        [dot(d, self.ex), dot(d, self.ey)]
    }
    /// A rectangle given by its extent in the grid frame; its axis is the longer side.
    fn rect(&self, x0: f32, y0: f32, x1: f32, y1: f32) -> Rect {
        let c = self.world([(x0 + x1) * 0.5, (y0 + y1) * 0.5]);
        let (w, h) = ((x1 - x0) * 0.5, (y1 - y0) * 0.5);
        if w >= h {
            Rect { c, ax: self.ex, half: [w, h] }
        } else {
            Rect { c, ax: self.ey, half: [h, w] }
        }
    }
    /// Whether the rectangle stays `margin` metres clear of water (checked on a 5 x 5 grid,
    /// finer than the narrowest river).
    fn dry(&self, r: &Rect, margin: f32) -> bool {
        (0..25).all(|k| {
            let l = [r.half[0] * ((k % 5) as f32 * 0.5 - 1.0), r.half[1] * ((k / 5) as f32 * 0.5 - 1.0)];
            self.s.ground.water(r.at(l)) < -margin
        })
    }

    fn building(&mut self, parts: Vec<Rect>, outline: Vec<P2>, height: f32, roof: Roof) {
        let colour = match roof {
            Roof::Flat => pick(&mut self.rng, FLAT),
            Roof::Gable | Roof::Hip => pick(&mut self.rng, PITCHED),
            Roof::Metal => pick(&mut self.rng, METAL),
        };
        let off = scale(self.shadow, height);
        let mut details = Vec::new();
        if matches!(roof, Roof::Flat | Roof::Metal) {
            for _ in 0..self.rng.random_range(0..4) {
                let r = parts[0];
                let sz = [self.rng.random_range(0.8..1.8), self.rng.random_range(0.6..1.4)];
                let (mx, my) = (r.half[0] - 1.5 - sz[0], r.half[1] - 1.5 - sz[1]);
                if mx <= 0.0 || my <= 0.0 {
                    break;
                }
                let l = [self.rng.random_range(-mx..mx), self.rng.random_range(-my..my)];
                details.push(Rect { c: r.at(l), ax: r.ax, half: sz });
            }
        }
        if matches!(roof, Roof::Gable | Roof::Hip) && self.rng.random::<f32>() < 0.18 {
            // Solar panels on the facet that faces the sun.
            let r = parts[0];
            let side = if dot(perp(r.ax), self.s.sun_dir) >= 0.0 { 1.0 } else { -1.0 };
            let hx = if roof == Roof::Hip { (r.half[0] - r.half[1]).max(r.half[0] * 0.4) } else { r.half[0] * 0.75 };
            details.push(Rect { c: r.at([0.0, side * r.half[1] * 0.5]), ax: r.ax, half: [hx, r.half[1] * 0.3] });
        }
        let shadow: Vec<Convex> = parts
            .iter()
            .map(|r| {
                let cs = r.corners();
                let moved: Vec<P2> = cs.iter().map(|&p| add(p, off)).collect();
                Convex::new(convex_hull(cs.into_iter().chain(moved).collect()))
            })
            .collect();
        let bb = shadow.iter().fold(bbox_of(&outline), |b, s| union(b, s.bb));
        let seed = self.rng.random();
        let parts = parts.into_iter().map(|rect| Part { poly: rect.convex(), rect }).collect();
        self.s.buildings.push(Building {
            parts,
            outline,
            height,
            roof,
            colour,
            details,
            shadow,
            bb: grow(bb, 1.0),
            seed,
            burning: false,
            rural: false,
        });
    }

    /// A rectangular building, or an L shape filling the same box.
    fn box_building(&mut self, r: Rect, height: f32, roof: Roof, l_prob: f32) {
        if self.rng.random::<f32>() < l_prob && r.half[0] > 6.0 && r.half[1] > 5.0 {
            // Local frame at one corner; flip the axes at random for the four variants.
            let sx = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            let sy = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
            let (l, w2) = (2.0 * r.half[0], 2.0 * r.half[1]);
            let a = l * self.rng.random_range(0.35..0.55);
            let w1 = w2 * self.rng.random_range(0.45..0.65);
            let at = |x: f32, y: f32| r.at([sx * (x - r.half[0]), sy * (y - r.half[1])]);
            let outline = vec![at(0.0, 0.0), at(l, 0.0), at(l, w1), at(a, w1), at(a, w2), at(0.0, w2)];
            let main = Rect { c: at(l * 0.5, w1 * 0.5), ax: r.ax, half: [l * 0.5, w1 * 0.5] };
            let wing = Rect { c: at(a * 0.5, w2 * 0.5), ax: r.ax, half: [a * 0.5, w2 * 0.5] };
            let wing = if wing.half[1] > wing.half[0] {
                Rect { c: wing.c, ax: perp(r.ax), half: [wing.half[1], wing.half[0]] }
            } else {
                wing
            };
            self.building(vec![main, wing], outline, height, roof);
        } else {
            self.building(vec![r], r.corners(), height, roof);
        }
    }

    fn tree(&mut self, c: P2, r: f32) {
        if self.s.ground.water(c) > -r - 1.0
            || c[0] < -5.0
            || c[1] < -5.0
            || c[0] > self.s.size + 5.0
            || c[1] > self.s.size + 5.0
        {
            return;
        }
        let colour = pick(&mut self.rng, TREES);
        self.s.trees.push(Tree { c, r, colour, height: r * self.rng.random_range(2.0..3.0) });
    }

    fn car(&mut self, c: P2, ax: P2) {
        let colour = car_colour(&mut self.rng);
        let half = if self.rng.random::<f32>() < 0.12 { [2.7, 1.0] } else { [2.25, 0.9] };
        let rect = Rect { c, ax, half };
        self.s.cars.push(Car { poly: rect.convex(), rect, colour });
    }

    /// A parking lot over `r` with stall rows across its axis, partly filled with cars.
    fn lot(&mut self, r: Rect, occupancy: f32) {
        if !self.dry(&r, 1.0) {
            return;
        }
        let mut rows = Vec::new();
        let mut y = -r.half[1] + 0.5;
        // Pattern: stall row, stall row (back to back), aisle.
        while y + 2.0 * STALL_D <= r.half[1] - 0.5 {
            rows.push(y + STALL_D * 0.5);
            rows.push(y + STALL_D * 1.5);
            y += 2.0 * STALL_D + 6.5;
        }
        if y + STALL_D <= r.half[1] - 0.5 {
            rows.push(y + STALL_D * 0.5);
        }
        let n = ((2.0 * r.half[0] - 1.0) / STALL_W).floor() as i32;
        for &ry in &rows {
            for k in 0..n {
                if self.rng.random::<f32>() < occupancy {
                    let x = -r.half[0] + 0.5 + (k as f32 + 0.5) * STALL_W;
                    let jig = [self.rng.random_range(-0.15..0.15), self.rng.random_range(-0.3..0.3)];
                    self.car(r.at([x + jig[0], ry + jig[1]]), perp(r.ax));
                }
            }
        }
        self.s.lots.push(Lot { poly: r.convex(), rect: r, rows });
    }

    fn patch(&mut self, r: &Rect, surface: Surface) {
        if !self.dry(r, 0.5) {
            return;
        }
        self.s.patches.push(Patch { poly: r.convex(), surface });
    }

    fn height(&mut self, lo: f32, hi: f32) -> f32 {
        self.rng.random_range(lo..hi)
    }

    fn dense_block(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, centrality: f32) {
        let d = self.rng.random_range(12.0..18.0);
        let (w, h) = (x1 - x0, y1 - y0);
        let hmax = 14.0 + 22.0 * centrality * centrality;
        if w < 2.0 * d + 10.0 || h < 2.0 * d + 10.0 {
            let r = self.rect(x0, y0, x1, y1);
            let ht = self.height(10.0, hmax);
            self.box_building(r, ht, Roof::Flat, 0.3);
            return;
        }
        // Façades along the four sides, leaving a courtyard; each row faces its street.
        self.row(x0, y0, x1, y0 + d, true, true, hmax);
        self.row(x0, y1 - d, x1, y1, true, false, hmax);
        let (iy0, iy1) = (y0 + d + 1.0, y1 - d - 1.0);
        if iy1 - iy0 > 8.0 {
            self.row(x0, iy0, x0 + d, iy1, false, true, hmax);
            self.row(x1 - d, iy0, x1, iy1, false, false, hmax);
        }
        let (cx0, cy0, cx1, cy1) = (x0 + d + 2.0, y0 + d + 2.0, x1 - d - 2.0, y1 - d - 2.0);
        if cx1 - cx0 > 14.0 && cy1 - cy0 > 12.0 && self.rng.random::<f32>() < 0.35 {
            let r = self.rect(cx0, cy0, cx1, cy1);
            self.lot(r, 0.6);
        } else {
            for _ in 0..self.rng.random_range(0..4) {
                if cx1 - cx0 > 4.0 && cy1 - cy0 > 4.0 {
                    let l = [self.rng.random_range(cx0..cx1), self.rng.random_range(cy0..cy1)];
                    let c = self.world(l);
                    let r = self.rng.random_range(2.0..3.5);
                    self.tree(c, r);
                }
            }
        }
    }

    /// Buildings side by side from (x0, y0) to (x1, y1), along x when `along_x`, their
    /// fronts on the street at the low edge across the row when `street_low` (else the high
    /// edge); the backs are trimmed by up to 2.5 m so the courtyard side is ragged.
    fn row(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, along_x: bool, street_low: bool, hmax: f32) {
        let (a0, a1) = if along_x { (x0, x1) } else { (y0, y1) };
        let mut a = a0;
        while a1 - a > 8.0 {
            let mut w = self.rng.random_range(10.0..26.0);
            if a1 - a - w < 10.0 {
                w = a1 - a;
            }
            let gap = self.rng.random_range(0.6..1.6);
            let trim = self.rng.random_range(0.0..2.5);
            let (b0, b1) = if along_x { (y0, y1) } else { (x0, x1) };
            let (b0, b1) = if street_low { (b0, b1 - trim) } else { (b0 + trim, b1) };
            let r = if along_x { self.rect(a, b0, a + w - gap, b1) } else { self.rect(b0, a, b1, a + w - gap) };
            let u: f32 = self.rng.random();
            let roof = if u < 0.6 {
                Roof::Flat
            } else if u < 0.85 {
                Roof::Hip
            } else {
                Roof::Gable
            };
            let ht = self.height(9.0, hmax);
            if self.dry(&r, 1.0) {
                self.box_building(r, ht, roof, 0.0);
            }
            a += w;
        }
    }

    fn suburb_block(&mut self, x0: f32, y0: f32, x1: f32, y1: f32) {
        let mid = 0.5 * (y0 + y1);
        for (ry0, ry1, top) in [(y0, mid, true), (mid, y1, false)] {
            let mut x = x0;
            while x1 - x > 16.0 {
                let mut lw = self.rng.random_range(18.0..26.0);
                if x1 - x - lw < 16.0 {
                    lw = x1 - x;
                }
                self.house_lot(x, ry0, x + lw, ry1, top);
                x += lw;
            }
        }
    }

    fn house_lot(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, top: bool) {
        let depth = y1 - y0;
        let hw = self.rng.random_range(9.0..14.0f32).min(x1 - x0 - 4.0);
        let hd = self.rng.random_range(8.0..11.5f32).min(depth * 0.5);
        let setback = self.rng.random_range(4.0..7.5);
        let cx = 0.5 * (x0 + x1) + self.rng.random_range(-1.0..1.0);
        let (hy0, hy1) = if top { (y0 + setback, y0 + setback + hd) } else { (y1 - setback - hd, y1 - setback) };
        let mut r = self.rect(cx - hw * 0.5, hy0, cx + hw * 0.5, hy1);
        let turn: f32 = self.rng.random_range(-0.06..0.06);
        r.ax = [r.ax[0] - turn * r.ax[1], r.ax[1] + turn * r.ax[0]];
        r.ax = scale(r.ax, 1.0 / len(r.ax));
        if !self.dry(&r, 2.0) {
            return;
        }
        let u: f32 = self.rng.random();
        let roof = if u < 0.55 {
            Roof::Gable
        } else if u < 0.95 {
            Roof::Hip
        } else {
            Roof::Flat
        };
        let ht = self.height(5.0, 9.0);
        // Driveway from the house to the street.
        let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
        let dx = cx + side * (hw * 0.5 + 2.0);
        let (dy0, dy1) = if top { (y0 - 1.0, hy1) } else { (hy0, y1 + 1.0) };
        if (dx + 1.5 < x1) && (dx - 1.5 > x0) {
            let d = self.rect(dx - 1.5, dy0, dx + 1.5, dy1);
            self.patch(&d, Surface::Pavement);
            if self.rng.random::<f32>() < 0.4 {
                let cy = if top { hy0 - 3.0 } else { hy1 + 3.0 };
                self.car(self.world([dx, cy]), self.ey);
            }
        }
        self.box_building(r, ht, roof, 0.15);
        // Back garden: a pool, a shed, trees.
        let (by0, by1) = if top { (hy1 + 2.0, y1 - 1.5) } else { (y0 + 1.5, hy0 - 2.0) };
        if by1 - by0 > 6.0 {
            if self.rng.random::<f32>() < 0.12 {
                let (pw, ph) =
                    (self.rng.random_range(4.0..8.0), self.rng.random_range(3.0..4.5f32).min(by1 - by0 - 2.0));
                let px = self.rng.random_range(x0 + 1.0..(x1 - pw - 1.0).max(x0 + 1.5));
                let py = 0.5 * (by0 + by1) - ph * 0.5;
                let pr = self.rect(px, py, px + pw, py + ph);
                self.s.pools.push(pr);
            } else if self.rng.random::<f32>() < 0.15 {
                let s = self.rng.random_range(2.5..3.5);
                let px = self.rng.random_range(x0 + 1.0..(x1 - s - 1.0).max(x0 + 1.5));
                let sr = self.rect(px, by1 - s - 0.5, px + s, by1 - 0.5);
                self.building(vec![sr], sr.corners(), 2.5, Roof::Flat);
            }
            for _ in 0..self.rng.random_range(0..4) {
                let l = [self.rng.random_range(x0 + 1.5..x1 - 1.5), self.rng.random_range(by0..by1)];
                let r = self.rng.random_range(1.8..4.0);
                let c = self.world(l);
                self.tree(c, r);
            }
        }
    }

    fn industrial_block(&mut self, x0: f32, y0: f32, x1: f32, y1: f32) {
        let w = x1 - x0;
        // Parcels at least 30 m wide (narrow blocks get one).
        let k_max = ((w / 30.0).floor() as usize).clamp(1, if w > 150.0 { 3 } else { 2 });
        let k = self.rng.random_range(1..=k_max);
        let pw = w / k as f32;
        for i in 0..k {
            let (px0, px1) = (x0 + i as f32 * pw + 3.0, x0 + (i + 1) as f32 * pw - 3.0);
            let h = y1 - y0;
            let frac = self.rng.random_range(0.5..0.72);
            let top = self.rng.random::<bool>();
            let (by0, by1, ry0, ry1) = if top {
                (y0, y0 + h * frac, y0 + h * frac + 4.0, y1)
            } else {
                (y1 - h * frac, y1, y0, y1 - h * frac - 4.0)
            };
            let r = self.rect(px0 + 2.0, by0, px1 - 2.0, by1);
            if !self.dry(&r, 2.0) {
                continue;
            }
            let roof = if self.rng.random::<f32>() < 0.75 { Roof::Metal } else { Roof::Flat };
            let ht = self.height(7.0, 16.0);
            self.box_building(r, ht, roof, 0.2);
            if ry1 - ry0 > 12.0 {
                let rr = self.rect(px0, ry0, px1, ry1);
                let u: f32 = self.rng.random();
                if u < 0.6 {
                    let occ = self.rng.random_range(0.25..0.65);
                    self.lot(rr, occ);
                } else if u < 0.85 {
                    self.patch(&rr, Surface::Soil);
                } else {
                    self.patch(&rr, Surface::Pavement);
                    // A few trucks in a loading yard.
                    for _ in 0..self.rng.random_range(0..4) {
                        if px1 - px0 < 14.0 {
                            break;
                        }
                        let l = [self.rng.random_range(px0 + 6.0..px1 - 6.0), 0.5 * (ry0 + ry1)];
                        let c = self.world(l);
                        let colour = car_colour(&mut self.rng);
                        let rect = Rect { c, ax: self.ey, half: [6.0, 1.25] };
                        self.s.cars.push(Car { poly: rect.convex(), rect, colour });
                    }
                }
            }
        }
    }

    fn park_block(&mut self, x0: f32, y0: f32, x1: f32, y1: f32) {
        let area = (x1 - x0) * (y1 - y0);
        let n = (area / 180.0) as usize;
        for _ in 0..n {
            let l = [self.rng.random_range(x0..x1), self.rng.random_range(y0..y1)];
            let c = self.world(l);
            let r = self.rng.random_range(2.0..5.0);
            self.tree(c, r);
        }
    }
}

/// Builds the scene. Errors only when `fires` exceeds the buildings there are.
pub fn build(seed: u64, style: Style, size: f32, fires: usize) -> Result<Scene, String> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ ((style.number() as u64) << 56));
    let p = params(style);
    let nseed: u32 = rng.random();
    let sun_az = rng.random_range(110.0f32..250.0);
    let sun_elev = rng.random_range(35.0f32..60.0).to_radians();
    // Azimuth from north, clockwise; u is east and v is south.
    let az = sun_az.to_radians();
    let sun_dir = [libm::sinf(az), -libm::cosf(az)];
    let wind_deg = rng.random_range(0.0f32..360.0);
    let river = if rng.random::<f32>() < 0.75 {
        let a = rng.random_range(0.0f32..std::f32::consts::PI);
        let half = rng.random_range(9.0..22.0);
        Some(River {
            o: [size * rng.random_range(0.15..0.85), size * rng.random_range(0.15..0.85)],
            dir: [libm::cosf(a), libm::sinf(a)],
            amp: [rng.random_range(20.0..70.0), rng.random_range(5.0..20.0)],
            k: [
                std::f32::consts::TAU / rng.random_range(300.0..700.0),
                std::f32::consts::TAU / rng.random_range(80.0..160.0),
            ],
            ph: [rng.random_range(0.0..6.3), rng.random_range(0.0..6.3)],
            half,
        })
    } else {
        None
    };
    let ponds = (0..rng.random_range(0..3))
        .map(|_| {
            ([size * rng.random_range(0.05..0.95), size * rng.random_range(0.05..0.95)], rng.random_range(12.0..35.0))
        })
        .collect();
    let pa = rng.random_range(-0.6f32..0.6);
    let ground = Ground {
        seed: nseed,
        river,
        ponds,
        forest_thr: p.forest_thr,
        soil_thr: p.soil_thr,
        parcel_ax: [libm::cosf(pa), libm::sinf(pa)],
        parcel: [rng.random_range(90.0..170.0), rng.random_range(60.0..120.0)],
    };
    let alpha = rng.random_range(-0.5f32..0.5);
    let ex = [libm::cosf(alpha), libm::sinf(alpha)];
    let ey = perp(ex);
    let c = [size * (0.5 + rng.random_range(-0.08..0.08)), size * (0.5 + rng.random_range(-0.08..0.08))];
    let shadow = scale(sun_dir, -1.0 / libm::tanf(sun_elev));
    let scene = Scene {
        size,
        style,
        sun_dir,
        sun_elev,
        sun_sin_elev: libm::sinf(sun_elev),
        sun_cos_elev: libm::cosf(sun_elev),
        sun_azimuth_deg: sun_az,
        wind_towards_deg: wind_deg,
        ground,
        patches: Vec::new(),
        lots: Vec::new(),
        roads: Vec::new(),
        pools: Vec::new(),
        buildings: Vec::new(),
        trees: Vec::new(),
        cars: Vec::new(),
        fires: Vec::new(),
    };
    let mut g = Gen { rng, p, c, ex, ey, shadow, s: scene };
    town(&mut g, size);
    countryside(&mut g, size);
    // Blocks at the border reach past the image; buildings wholly outside it are dropped.
    g.s.buildings.retain(|b| {
        let bb = bbox_of(&b.outline);
        bb[2] > 0.0 && bb[3] > 0.0 && bb[0] < size && bb[1] < size
    });
    if g.s.buildings.len() > u16::MAX as usize {
        return Err(format!("{} buildings do not fit the 16-bit instance map", g.s.buildings.len()));
    }
    ignite(&mut g, fires)?;
    Ok(g.s)
}

fn town(g: &mut Gen, size: f32) {
    let r_town = (g.p.town_frac * size).min(700.0);
    let mseed: u32 = g.rng.random();
    let c = g.c;
    let mask = |p: P2| len(sub(p, c)) / r_town + 0.45 * (noise::fbm(p[0] / 300.0, p[1] / 300.0, 3, mseed) - 0.5);
    let [bx, by] = g.p.block;
    let (ni, nj) = ((0.8 * size / bx).ceil() as i32 + 1, (0.8 * size / by).ceil() as i32 + 1);
    let (w, h) = (2 * ni + 1, 2 * nj + 1);
    let mut nodes = Vec::with_capacity((w * h) as usize);
    for i in -ni..=ni {
        for j in -nj..=nj {
            // Nodes on the two arterials (i = 0, j = 0) stay on their straight line.
            let jx = if i == 0 { 0.0 } else { g.rng.random_range(-1.0..1.0) * g.p.jitter * bx };
            let jy = if j == 0 { 0.0 } else { g.rng.random_range(-1.0..1.0) * g.p.jitter * by };
            nodes.push(g.world([i as f32 * bx + jx, j as f32 * by + jy]));
        }
    }
    let node = |i: i32, j: i32| nodes[((i + ni) * h + (j + nj)) as usize];
    let art_half = g.p.street_half + 2.0;
    let mut edges = BTreeSet::new();
    let mut blocks = Vec::new();
    let mut art_x = (i32::MAX, i32::MIN);
    let mut art_y = (i32::MAX, i32::MIN);
    for i in -ni..ni {
        for j in -nj..nj {
            let corners = [node(i, j), node(i + 1, j), node(i + 1, j + 1), node(i, j + 1)];
            let centre = scale(corners.iter().fold([0.0, 0.0], |a, &b| add(a, b)), 0.25);
            let inside = centre[0] > -bx && centre[1] > -by && centre[0] < size + bx && centre[1] < size + by;
            // The four blocks around the centre always stand, so that small worlds have a town.
            let core = (i == -1 || i == 0) && (j == -1 || j == 0);
            if !inside || (mask(centre) >= 1.0 && !core) {
                continue;
            }
            blocks.push((i, j, corners, mask(centre)));
            edges.insert((0u8, i, j));
            edges.insert((0u8, i, j + 1));
            edges.insert((1u8, i, j));
            edges.insert((1u8, i + 1, j));
            if j == 0 || j + 1 == 0 {
                art_x = (art_x.0.min(i), art_x.1.max(i + 1));
            }
            if i == 0 || i + 1 == 0 {
                art_y = (art_y.0.min(j), art_y.1.max(j + 1));
            }
        }
    }
    // Arterials: the grid's two axes across the whole map, with sidewalks in town.
    let far = 1.5 * size;
    for (axis, range) in [(g.ex, art_x), (g.ey, art_y)] {
        let (a, b) = (sub(c, scale(axis, far)), add(c, scale(axis, far)));
        if range.0 <= range.1 {
            let (ta, tb) =
                if axis == g.ex { (node(range.0, 0), node(range.1, 0)) } else { (node(0, range.0), node(0, range.1)) };
            g.s.roads.push(Road { a, b: ta, half: art_half, sidewalk: 0.0, kind: RoadKind::Arterial });
            g.s.roads.push(Road { a: ta, b: tb, half: art_half, sidewalk: g.p.sidewalk, kind: RoadKind::Arterial });
            g.s.roads.push(Road { a: tb, b, half: art_half, sidewalk: 0.0, kind: RoadKind::Arterial });
        } else {
            g.s.roads.push(Road { a, b, half: art_half, sidewalk: 0.0, kind: RoadKind::Arterial });
        }
    }
    for &(dir, i, j) in &edges {
        if (dir == 0 && j == 0) || (dir == 1 && i == 0) {
            continue;
        }
        let (a, b) = if dir == 0 { (node(i, j), node(i + 1, j)) } else { (node(i, j), node(i, j + 1)) };
        g.s.roads.push(Road { a, b, half: g.p.street_half, sidewalk: g.p.sidewalk, kind: RoadKind::Street });
    }
    let style = g.s.style;
    for (i, j, corners, m) in blocks {
        let base = Convex::new(corners.to_vec());
        let l: Vec<P2> = corners.iter().map(|&p| g.local(p)).collect();
        let inset = |on_art: bool| (if on_art { art_half } else { g.p.street_half }) + g.p.sidewalk + 1.5;
        let x0 = l[0][0].max(l[3][0]) + inset(i == 0);
        let x1 = l[1][0].min(l[2][0]) - inset(i + 1 == 0);
        let y0 = l[0][1].max(l[1][1]) + inset(j == 0);
        let y1 = l[3][1].min(l[2][1]) - inset(j + 1 == 0);
        if x1 - x0 < 14.0 || y1 - y0 < 14.0 {
            g.s.patches.push(Patch { poly: base, surface: Surface::Lawn });
            continue;
        }
        let mut wet = 0;
        for a in 0..5 {
            for b in 0..5 {
                let q = g.world([x0 + (x1 - x0) * a as f32 / 4.0, y0 + (y1 - y0) * b as f32 / 4.0]);
                wet += (g.s.ground.water(q) > -4.0) as usize;
            }
        }
        let u: f32 = g.rng.random();
        let centrality = (1.0 - m).clamp(0.0, 1.0);
        let surface = match style {
            Style::Industrial if u < 0.5 => Surface::Soil,
            _ => Surface::Lawn,
        };
        if wet > 10 {
            // Mostly river: keep the water, plant trees on the dry part.
            g.park_block(x0, y0, x1, y1);
            continue;
        }
        // A block the river only touches keeps its natural banks; what is built there
        // checks for water itself.
        if wet == 0 {
            g.s.patches.push(Patch { poly: base, surface });
        }
        let u: f32 = g.rng.random();
        match style {
            Style::Dense if u < 0.05 => g.park_block(x0, y0, x1, y1),
            Style::Dense if u < 0.12 => {
                let r = g.rect(x0, y0, x1, y1);
                g.lot(r, 0.7);
            }
            Style::Dense => g.dense_block(x0, y0, x1, y1, centrality),
            Style::Suburb if u < 0.08 => g.park_block(x0, y0, x1, y1),
            Style::Suburb => g.suburb_block(x0, y0, x1, y1),
            Style::Industrial if u < 0.12 => {
                let r = g.rect(x0, y0, x1, y1);
                g.lot(r, 0.5);
            }
            Style::Industrial => g.industrial_block(x0, y0, x1, y1),
        }
    }
    // Street trees (dense centre and suburb) and traffic on every street.
    let roads: Vec<(P2, P2, f32, f32, RoadKind)> =
        g.s.roads.iter().map(|r| (r.a, r.b, r.half, r.sidewalk, r.kind)).collect();
    for (a, b, half, sidewalk, kind) in roads {
        let d = sub(b, a);
        let l = len(d);
        if l < 1.0 {
            continue;
        }
        let t = scale(d, 1.0 / l);
        let n = perp(t);
        let rural = kind == RoadKind::Arterial && sidewalk == 0.0;
        if !rural && style != Style::Industrial && kind != RoadKind::Track {
            let spacing = if style == Style::Dense { 11.0 } else { 13.0 };
            let off = half + sidewalk + if style == Style::Dense { -0.8 } else { 1.8 };
            let mut s = 9.0;
            while s < l - 9.0 {
                for side in [-1.0, 1.0] {
                    if g.rng.random::<f32>() < 0.55 {
                        let p = add(add(a, scale(t, s)), scale(n, side * off));
                        let r = g.rng.random_range(2.0..3.6);
                        g.tree(p, r);
                    }
                }
                s += spacing * g.rng.random_range(0.8..1.2);
            }
        }
        let (lo, hi) = if rural {
            (25.0, 160.0)
        } else if style == Style::Dense {
            (6.0, 22.0)
        } else {
            (10.0, 45.0)
        };
        for side in [-1.0f32, 1.0] {
            let mut s = 8.0 + g.rng.random_range(0.0..lo);
            while s < l - 8.0 {
                let p = add(add(a, scale(t, s)), scale(n, side * half * 0.5));
                if p[0] > -5.0 && p[1] > -5.0 && p[0] < size + 5.0 && p[1] < size + 5.0 {
                    g.car(p, t);
                }
                s += g.rng.random_range(lo..hi);
            }
        }
    }
}

fn countryside(g: &mut Gen, size: f32) {
    let c = g.c;
    let r_town = (g.p.town_frac * size).min(700.0);
    let rural = |p: P2| len(sub(p, c)) > r_town * 1.25;
    // Dirt tracks off the arterials.
    let arts: Vec<(P2, P2)> = g.s.roads.iter().filter(|r| r.kind == RoadKind::Arterial).map(|r| (r.a, r.b)).collect();
    for _ in 0..g.rng.random_range(3..8) {
        let (a, b) = arts[g.rng.random_range(0..arts.len())];
        let p = add(a, scale(sub(b, a), g.rng.random_range(0.0..1.0)));
        if !rural(p) || p[0] < 0.0 || p[1] < 0.0 || p[0] > size || p[1] > size {
            continue;
        }
        let t = sub(b, a);
        let n = scale(perp(t), if g.rng.random::<bool>() { 1.0 } else { -1.0 } / len(t));
        let bend = scale(t, g.rng.random_range(-0.2..0.2) / len(t));
        let q = add(p, scale(add(n, bend), g.rng.random_range(120.0..380.0)));
        g.s.roads.push(Road { a: p, b: q, half: 2.0, sidewalk: 0.0, kind: RoadKind::Track });
    }
    // Farmsteads: a house, often a barn, a few trees.
    let n_farms = ((size * size / 1.0e6) * g.rng.random_range(4.0..10.0)) as usize;
    let mut tries = 0;
    let mut placed = 0;
    while placed < n_farms && tries < 200 {
        tries += 1;
        let p = [g.rng.random_range(20.0..size - 20.0), g.rng.random_range(20.0..size - 20.0)];
        let clear = g.s.ground.sample(p).1;
        if !rural(p) || !matches!(clear, class::GRASS | class::FIELD | class::BARE_SOIL) || g.s.ground.water(p) > -40.0
        {
            continue;
        }
        let near_road = g.s.roads.iter().any(|r| seg_dist(p, r.a, r.b).0 < r.half + 12.0);
        if near_road {
            continue;
        }
        placed += 1;
        let a = g.rng.random_range(0.0f32..std::f32::consts::PI);
        let ax = [libm::cosf(a), libm::sinf(a)];
        let house = Rect { c: p, ax, half: [g.rng.random_range(5.0..7.5), g.rng.random_range(4.0..5.5)] };
        let ht = g.height(5.0, 8.0);
        g.building(vec![house], house.corners(), ht, Roof::Gable);
        g.s.buildings.last_mut().expect("just pushed").rural = true;
        g.patch(&Rect { c: p, ax, half: [house.half[0] + 12.0, house.half[1] + 12.0] }, Surface::Soil);
        if g.rng.random::<f32>() < 0.6 {
            let bc = add(p, scale(perp(ax), house.half[1] + 12.0));
            let barn = Rect { c: bc, ax, half: [g.rng.random_range(9.0..15.0), g.rng.random_range(6.0..9.0)] };
            if g.s.ground.water(bc) < -20.0 {
                let ht = g.height(6.0, 10.0);
                g.building(vec![barn], barn.corners(), ht, Roof::Metal);
                g.s.buildings.last_mut().expect("just pushed").rural = true;
            }
        }
        for _ in 0..g.rng.random_range(2..6) {
            let t = add(p, [g.rng.random_range(-25.0..25.0), g.rng.random_range(-25.0..25.0)]);
            if g.s.buildings.iter().rev().take(2).all(|b| b.sdf(t).0 > 5.0) {
                let r = g.rng.random_range(2.5..5.0);
                g.tree(t, r);
            }
        }
    }
    // Lone trees and hedgerow clumps on grass.
    let n_trees = ((size * size / 1.0e6) * 350.0) as usize;
    for _ in 0..n_trees {
        let p = [g.rng.random_range(0.0..size), g.rng.random_range(0.0..size)];
        if rural(p) && g.s.ground.sample(p).1 == class::GRASS {
            let r = g.rng.random_range(2.0..5.0);
            g.tree(p, r);
        }
    }
}

fn ignite(g: &mut Gen, fires: usize) -> Result<(), String> {
    if fires == 0 {
        return Ok(());
    }
    let n = g.s.buildings.len();
    if fires > n {
        return Err(format!("{fires} burning buildings exceed the {n} buildings of this world"));
    }
    // Town buildings of some size first; farmsteads and sheds only when those run out.
    let size = g.s.size;
    let whole = |b: &Building| {
        let bb = bbox_of(&b.outline);
        bb[0] > 2.0 && bb[1] > 2.0 && bb[2] < size - 2.0 && bb[3] < size - 2.0
    };
    let b = &g.s.buildings;
    let mut candidates: Vec<usize> = (0..n).filter(|&i| b[i].area() >= 80.0 && !b[i].rural && whole(&b[i])).collect();
    if candidates.len() < fires {
        candidates = (0..n).filter(|&i| whole(&b[i])).collect();
    }
    if candidates.len() < fires {
        candidates = (0..n).collect();
    }
    for _ in 0..fires {
        let k = g.rng.random_range(0..candidates.len());
        let b = candidates.swap_remove(k);
        let wa = g.s.wind_towards_deg.to_radians();
        let wind = [libm::sinf(wa), -libm::cosf(wa)];
        let bld = &g.s.buildings[b];
        let main = bld.parts[0].rect;
        let extent = bld.area().sqrt();
        let radius = (0.5 * extent).clamp(4.0, 20.0);
        // The fire sits on the upwind side so that the plume drifts over the rest of the roof.
        let back = (0.25 * extent).min(main.half[0].min(main.half[1]) * 0.6);
        let mut src = sub(main.c, scale(wind, back));
        if bld.sdf(src).0 > -1.0 {
            src = main.c;
        }
        let plume = g.rng.random_range(160.0..320.0);
        let seed = g.rng.random();
        g.s.buildings[b].burning = true;
        g.s.fires.push(Fire { building: b, src, radius, wind, plume, seed });
    }
    Ok(())
}
