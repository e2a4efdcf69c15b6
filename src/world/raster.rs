//! Rasterises a [`Scene`] into the orthophoto (RGB), the class map and the building
//! instance map. The image is cut into bands of rows that render in parallel; each band
//! paints every primitive that touches it in the same fixed order (terrain, surfaces,
//! roads, shadows, roofs, vehicles, trees, charred roofs and glow, smoke, flames), and every
//! pixel depends only on its own position, so the result is the same for any number of
//! threads.

use rayon::prelude::*;

use super::geom::*;
use super::layout::{class, mix, mul, RoadKind, Roof, Scene, Surface, STALL_D, STALL_W};
use super::noise;

const BAND: usize = 16;

pub struct Raster {
    pub rgb: Vec<u8>,
    pub class: Vec<u8>,
    pub instance: Vec<u16>,
}

struct Band<'a> {
    i0: usize,
    w: usize,
    gsd: f32,
    col: &'a mut [[f32; 3]],
    class: &'a mut [u8],
    inst: &'a mut [u16],
    shade: Vec<f32>,
}

/// The pixel index range [lo, hi) whose centres can fall in [a, b] metres.
#[inline]
fn span(a: f32, b: f32, gsd: f32, n: usize) -> (usize, usize) {
    let lo = (a / gsd - 0.5).floor().max(0.0);
    let hi = ((b / gsd - 0.5).ceil() + 1.0).max(0.0);
    ((lo as usize).min(n), (hi as usize).min(n))
}

impl Band<'_> {
    fn rows(&self) -> usize {
        self.col.len() / self.w
    }
    /// Calls `f(p, idx)` for each pixel of the band whose centre lies in `bb`.
    #[inline]
    fn each(&mut self, bb: BBox, mut f: impl FnMut(&mut Self, P2, usize)) {
        let (i0, i1) = span(bb[1], bb[3], self.gsd, usize::MAX);
        let (i0, i1) = (i0.max(self.i0), i1.min(self.i0 + self.rows()));
        let (j0, j1) = span(bb[0], bb[2], self.gsd, self.w);
        for i in i0..i1 {
            let v = (i as f32 + 0.5) * self.gsd;
            for j in j0..j1 {
                let p = [(j as f32 + 0.5) * self.gsd, v];
                f(self, p, (i - self.i0) * self.w + j);
            }
        }
    }
    fn overlaps(&self, bb: BBox) -> bool {
        let v0 = self.i0 as f32 * self.gsd;
        let v1 = (self.i0 + self.rows()) as f32 * self.gsd;
        bb[3] >= v0 - self.gsd && bb[1] <= v1 + self.gsd
    }
    /// Coverage of a pixel by a shape at signed distance `d` metres (box filter, one pixel).
    #[inline]
    fn cov(&self, d: f32) -> f32 {
        (0.5 - d / self.gsd).clamp(0.0, 1.0)
    }
    #[inline]
    fn over(&mut self, k: usize, c: [f32; 3], a: f32) {
        self.col[k] = mix(self.col[k], c, a);
    }
    /// Paints a convex shape with antialiased edges: `shade(p, d)` gives the colour and
    /// class at p (d = its signed distance); the class is written where the shape covers
    /// at least half the pixel.
    fn fill(&mut self, poly: &Convex, mut shade: impl FnMut(P2, f32) -> ([f32; 3], u8)) {
        if !self.overlaps(poly.bb) {
            return;
        }
        self.each(grow(poly.bb, self.gsd), |b, p, k| {
            let d = poly.sdf(p);
            let a = b.cov(d);
            if a <= 0.0 {
                return;
            }
            let (c, cl) = shade(p, d);
            b.over(k, c, a);
            if a >= 0.5 {
                b.class[k] = cl;
            }
        });
    }
}

/// Pixel-sized hash noise at p (so textures stay the same when the band layout changes).
#[inline]
fn grain(p: P2, gsd: f32, seed: u32) -> f32 {
    noise::white((p[0] / gsd).floor() as i32, (p[1] / gsd).floor() as i32, seed)
}

/// Bands of rows the image is cut into (progress reports one tick per band).
pub fn bands(w: usize) -> usize {
    w.div_ceil(BAND)
}

pub fn render(scene: &Scene, w: usize, gsd: f32, tick: &(dyn Fn() + Sync)) -> Raster {
    let h = w;
    let mut col = vec![[0f32; 3]; w * h];
    let mut cls = vec![0u8; w * h];
    let mut inst = vec![0u16; w * h];
    col.par_chunks_mut(BAND * w)
        .zip(cls.par_chunks_mut(BAND * w))
        .zip(inst.par_chunks_mut(BAND * w))
        .enumerate()
        .for_each(|(bi, ((c, k), n))| {
            let len = c.len();
            let mut band = Band { i0: bi * BAND, w, gsd, col: c, class: k, inst: n, shade: vec![0.0; len] };
            draw_band(scene, &mut band);
            tick();
        });
    let rgb = post(&col, w, h, scene.ground.seed);
    Raster { rgb, class: cls, instance: inst }
}

fn draw_band(s: &Scene, b: &mut Band) {
    let seed = s.ground.seed;
    let gsd = b.gsd;
    // Terrain.
    b.each([0.0, 0.0, f32::INFINITY, f32::INFINITY], |b, p, k| {
        let (c, cl) = s.ground.sample(p);
        b.col[k] = c;
        b.class[k] = cl;
    });
    // Block grounds, yards, driveways.
    for patch in &s.patches {
        b.fill(&patch.poly, |p, _| {
            let n = noise::fbm(p[0] / 5.0, p[1] / 5.0, 2, seed ^ 0x31);
            match patch.surface {
                Surface::Lawn => (mul([98.0, 132.0, 66.0], 0.85 + 0.3 * n), class::GRASS),
                Surface::Soil => (mul([152.0, 132.0, 104.0], 0.86 + 0.28 * n), class::BARE_SOIL),
                Surface::Pavement => (mul([156.0, 153.0, 146.0], 0.9 + 0.2 * n), class::PAVEMENT),
            }
        });
    }
    // Parking lots with painted stalls.
    let line_a = (0.3 / gsd).min(1.0);
    for lot in &s.lots {
        b.fill(&lot.poly, |p, _| {
            let n = noise::fbm(p[0] / 4.0, p[1] / 4.0, 2, seed ^ 0x32);
            let mut c = mul([112.0, 112.0, 110.0], 0.9 + 0.2 * n);
            let l = lot.rect.local(p);
            for &ry in &lot.rows {
                if (l[1] - ry).abs() < STALL_D * 0.5 {
                    let f = (l[0] + lot.rect.half[0] - 0.5) / STALL_W;
                    let dl = (f - f.round()).abs() * STALL_W;
                    let t = (1.0 - dl / (0.5 * gsd)).clamp(0.0, 1.0) * line_a;
                    c = mix(c, [226.0, 226.0, 220.0], t);
                }
            }
            (c, class::PAVEMENT)
        });
    }
    // Roads: all sidewalks, then all carriageways, then markings, so crossings stay clean.
    for pass in 0..3 {
        for r in &s.roads {
            let bb = r.bb();
            if !b.overlaps(bb) || (pass == 0 && r.sidewalk <= 0.0) || (pass == 2 && r.kind != RoadKind::Arterial) {
                continue;
            }
            b.each(bb, |b, p, k| {
                let (d, along) = seg_dist(p, r.a, r.b);
                let n = noise::fbm(p[0] / 3.0, p[1] / 3.0, 2, seed ^ 0x33);
                match pass {
                    0 => {
                        let a = b.cov(d - r.half - r.sidewalk);
                        if a > 0.0 {
                            b.over(k, mul([170.0, 166.0, 160.0], 0.9 + 0.2 * n), a);
                            if a >= 0.5 {
                                b.class[k] = class::PAVEMENT;
                            }
                        }
                    }
                    1 => {
                        let a = b.cov(d - r.half);
                        if a > 0.0 {
                            let c = match r.kind {
                                RoadKind::Track => mul([148.0, 128.0, 100.0], 0.88 + 0.24 * n),
                                _ => mul([84.0, 85.0, 88.0], 0.88 + 0.24 * n),
                            };
                            b.over(k, c, a);
                            if a >= 0.5 {
                                b.class[k] = class::ROAD;
                            }
                        }
                    }
                    _ => {
                        // Dashed centre line, 4.5 m dashes every 9 m.
                        let dash = along / 9.0 - (along / 9.0).floor() < 0.5;
                        if dash && d < gsd {
                            let t = (1.0 - d / (0.5 * gsd)).clamp(0.0, 1.0) * (0.25 / gsd).min(1.0);
                            b.over(k, [230.0, 228.0, 214.0], t);
                        }
                    }
                }
            });
        }
    }
    // Pools, with a pale coping.
    for r in &s.pools {
        b.fill(&r.convex(), |_, d| (if d > -0.6 { [206.0, 204.0, 198.0] } else { [84.0, 172.0, 204.0] }, class::WATER));
    }
    shadows(s, b);
    buildings(s, b);
    // Vehicles: body colour with darker glass front and back.
    for car in &s.cars {
        b.fill(&car.poly, |p, _| {
            let l = car.rect.local(p);
            let hx = car.rect.half[0];
            let glass = (l[0] > 0.2 * hx && l[0] < 0.55 * hx) || (l[0] < -0.6 * hx && l[0] > -0.85 * hx);
            let c = if glass { mix(car.colour, [36.0, 40.0, 48.0], 0.75) } else { car.colour };
            let sun = 1.0 + 0.08 * dot(perp(car.rect.ax), s.sun_dir) * l[1].signum();
            (mul(c, sun), class::VEHICLE)
        });
    }
    // Trees: irregular crowns lit from the sun's side.
    for t in &s.trees {
        let bb = grow([t.c[0], t.c[1], t.c[0], t.c[1]], t.r * 1.2 + gsd);
        if !b.overlaps(bb) {
            continue;
        }
        b.each(bb, |b, p, k| {
            let d = sub(p, t.c);
            let dist = len(d);
            let reff = t.r * (0.82 + 0.3 * noise::value(p[0] / 1.4, p[1] / 1.4, seed ^ 0x41));
            let a = b.cov(dist - reff);
            if a <= 0.0 {
                return;
            }
            let lit = 0.82 + 0.3 * dot(d, s.sun_dir) / t.r - 0.25 * (dist / t.r) * (dist / t.r);
            let lumps = 0.85 + 0.3 * noise::value(p[0] / 0.9, p[1] / 0.9, seed ^ 0x42);
            b.over(k, mul(t.colour, (lit * lumps).max(0.3)), a);
            if a >= 0.5 {
                b.class[k] = class::TREE;
            }
        });
    }
    fires(s, b);
}

/// Every shadow (buildings, trees, vehicles) into one coverage buffer, then applied once,
/// so overlapping shadows do not darken twice.
fn shadows(s: &Scene, b: &mut Band) {
    let gsd = b.gsd;
    // A wider filter than a pixel: a sun of 0.5 deg blurs long shadows' edges.
    let soft = |d: f32| (0.5 - d / (1.6 * gsd)).clamp(0.0, 1.0);
    b.shade.iter_mut().for_each(|v| *v = 0.0);
    for bl in &s.buildings {
        if !b.overlaps(bl.bb) {
            continue;
        }
        for hull in &bl.shadow {
            b.each(grow(hull.bb, gsd), |b, p, k| {
                let a = soft(hull.sdf(p));
                b.shade[k] = b.shade[k].max(a);
            });
        }
    }
    let off_unit = scale(s.sun_dir, -1.0 / libm::tanf(s.sun_elev));
    for t in &s.trees {
        let tip = add(t.c, scale(off_unit, t.height));
        let bb = grow(bbox_of(&[t.c, tip]), t.r + gsd);
        if !b.overlaps(bb) {
            continue;
        }
        b.each(bb, |b, p, k| {
            let a = 0.85 * soft(seg_dist(p, t.c, tip).0 - t.r * 0.85);
            b.shade[k] = b.shade[k].max(a);
        });
    }
    for car in &s.cars {
        let sh = car.poly.translated(scale(off_unit, 1.4));
        if !b.overlaps(sh.bb) {
            continue;
        }
        b.each(grow(sh.bb, gsd), |b, p, k| {
            let a = 0.8 * soft(sh.sdf(p));
            b.shade[k] = b.shade[k].max(a);
        });
    }
    for k in 0..b.col.len() {
        let a = b.shade[k];
        if a > 0.0 {
            let c = b.col[k];
            b.col[k] = [c[0] * (1.0 - 0.58 * a), c[1] * (1.0 - 0.55 * a), c[2] * (1.0 - 0.45 * a)];
        }
    }
}

/// Brightness of a roof facet tilted by 30 deg towards `dir`, relative to a flat roof.
#[inline]
fn facet(dir: P2, s: &Scene) -> f32 {
    let (sin_t, cos_t) = (0.5f32, 0.866_025_4f32);
    let (sin_e, cos_e) = (s.sun_sin_elev, s.sun_cos_elev);
    let ndl = sin_t * cos_e * dot(dir, s.sun_dir) + cos_t * sin_e;
    (0.35 + 0.65 * ndl.max(0.0)) / (0.35 + 0.65 * sin_e)
}

fn buildings(s: &Scene, b: &mut Band) {
    let gsd = b.gsd;
    let detail_off = scale(s.sun_dir, -1.2 / libm::tanf(s.sun_elev));
    for (id, bl) in s.buildings.iter().enumerate() {
        let bb = grow(bbox_of(&bl.outline), gsd);
        if !b.overlaps(bb) {
            continue;
        }
        b.each(bb, |b, p, k| {
            let (d, pi) = bl.sdf(p);
            let a = b.cov(d);
            if a <= 0.0 {
                return;
            }
            let r = bl.parts[pi].rect;
            let l = r.local(p);
            let (hx, hy) = (r.half[0], r.half[1]);
            let weather = 0.9 + 0.2 * noise::fbm(p[0] / 4.0, p[1] / 4.0, 2, bl.seed);
            let g = 1.0 + 0.05 * grain(p, gsd, bl.seed);
            let mut c = mul(bl.colour, weather * g);
            match bl.roof {
                Roof::Flat | Roof::Metal => {
                    if bl.roof == Roof::Metal {
                        let t = l[0] / 3.0 - (l[0] / 3.0).floor();
                        c = mul(c, 0.95 + 0.1 * (t - 0.5).abs() * 2.0);
                        let sky = l[0] / 14.0 - (l[0] / 14.0).floor();
                        if sky < 0.12 && l[1].abs() < hy - 2.0 && l[0].abs() < hx - 2.0 {
                            c = mix(c, [196.0, 212.0, 224.0], 0.7);
                        }
                    }
                    if -d < 0.8 {
                        c = mul(c, 1.12);
                    }
                    for u in &bl.details {
                        let ul = u.local(p);
                        if ul[0].abs() < u.half[0] && ul[1].abs() < u.half[1] {
                            c = mul([196.0, 198.0, 200.0], g);
                        } else {
                            let sl = u.local(sub(p, detail_off));
                            if sl[0].abs() < u.half[0] && sl[1].abs() < u.half[1] {
                                c = mul(c, 0.6);
                            }
                        }
                    }
                }
                Roof::Gable | Roof::Hip => {
                    let end = l[0].abs() - (hx - hy);
                    let hip_end = bl.roof == Roof::Hip && end > l[1].abs();
                    let dir = if hip_end { scale(r.ax, l[0].signum()) } else { scale(perp(r.ax), l[1].signum()) };
                    // Solar panels lie on the facet and take its light.
                    for u in &bl.details {
                        let ul = u.local(p);
                        if ul[0].abs() < u.half[0] && ul[1].abs() < u.half[1] {
                            c = mul([40.0, 50.0, 82.0], g);
                        }
                    }
                    c = mul(c, facet(dir, s));
                    let ridge = if bl.roof == Roof::Hip {
                        (end - l[1].abs()).abs() < 0.3 || (end < 0.0 && l[1].abs() < 0.3)
                    } else {
                        l[1].abs() < 0.35
                    };
                    if ridge {
                        c = mul(c, 1.08);
                    }
                }
            }
            b.over(k, c, a);
            if a >= 0.5 {
                b.class[k] = class::BUILDING;
                b.inst[k] = (id + 1) as u16;
            }
        });
    }
}

fn fires(s: &Scene, b: &mut Band) {
    let gsd = b.gsd;
    for f in &s.fires {
        let bl = &s.buildings[f.building];
        let rr = f.radius;
        // Charred roof (under the smoke; the flames come last).
        let bb = grow(bbox_of(&bl.outline), gsd);
        if b.overlaps(bb) {
            b.each(bb, |b, p, k| {
                let a = b.cov(bl.sdf(p).0);
                if a > 0.0 {
                    let q = len(sub(p, f.src)) / rr;
                    let char_ = (1.5 - 0.55 * q).clamp(0.0, 1.0);
                    let n = noise::fbm(p[0] / 2.2, p[1] / 2.2, 3, f.seed);
                    b.col[k] = mix(b.col[k], mul([40.0, 33.0, 28.0], 0.8 + 0.4 * n), 0.85 * char_ * a);
                }
            });
        }
        // Glow: warm light added around the fire.
        let gb = grow([f.src[0], f.src[1], f.src[0], f.src[1]], 4.0 * rr);
        if b.overlaps(gb) {
            b.each(gb, |b, p, k| {
                let q = len(sub(p, f.src)) / rr;
                let g = 0.9 * libm::expf(-q * 0.9);
                let c = b.col[k];
                b.col[k] = [c[0] + 95.0 * g, c[1] + 42.0 * g, c[2] + 8.0 * g];
            });
        }
    }
    // Smoke plumes: a widening, thinning, turbulent Gaussian drifting downwind.
    for f in &s.fires {
        let rr = f.radius;
        let reach = 2.5 * f.plume;
        let wide = 2.2 * (0.5 * rr + 0.2 * reach);
        let side = perp(f.wind);
        let corners = [
            add(sub(f.src, scale(f.wind, rr)), scale(side, wide)),
            sub(sub(f.src, scale(f.wind, rr)), scale(side, wide)),
            add(add(f.src, scale(f.wind, reach)), scale(side, wide)),
            sub(add(f.src, scale(f.wind, reach)), scale(side, wide)),
        ];
        let bb = bbox_of(&corners);
        if !b.overlaps(bb) {
            continue;
        }
        b.each(bb, |b, p, k| {
            let d = sub(p, f.src);
            let a = dot(d, f.wind);
            if a < 0.0 {
                return;
            }
            let lat = dot(d, side);
            let sigma = 0.5 * rr + 0.2 * a;
            let z = lat / sigma;
            if z.abs() > 3.0 {
                return;
            }
            let ramp = ((a - 0.2 * rr) / (0.8 * rr)).clamp(0.0, 1.0);
            let density = libm::expf(-z * z) * ramp * libm::expf(-a / f.plume);
            if density < 0.003 {
                return;
            }
            let drift = sub(p, scale(f.wind, a * 0.35));
            let turb = (0.45 + 1.1 * noise::fbm(drift[0] / 9.0, drift[1] / 9.0, 4, f.seed ^ 0x51)).max(0.0);
            let op = (1.7 * density * turb).min(0.97);
            let c =
                mul(mix([96.0, 92.0, 88.0], [188.0, 186.0, 184.0], (a / f.plume).min(1.0)), 0.9 + 0.2 * turb.min(1.0));
            b.over(k, c, op);
            if op >= 0.5 {
                b.class[k] = class::SMOKE;
            }
        });
    }
    // Flames over everything, inside the footprint only: a fire under another fire's
    // plume still shows (a search for it relies on that), and its own plume starts thin.
    for f in &s.fires {
        let bl = &s.buildings[f.building];
        let rr = f.radius;
        let bb = grow(bbox_of(&bl.outline), gsd);
        if !b.overlaps(bb) {
            continue;
        }
        b.each(bb, |b, p, k| {
            let a = b.cov(bl.sdf(p).0);
            if a <= 0.0 {
                return;
            }
            let q = len(sub(p, f.src)) / rr;
            let n = noise::fbm(p[0] / 2.2, p[1] / 2.2, 3, f.seed);
            let i = 1.15 - q + 0.8 * (n - 0.5);
            let fa = ((i - 0.25) / 0.12).clamp(0.0, 1.0) * a;
            if fa > 0.0 {
                let t = ((i - 0.25) / 0.6).clamp(0.0, 1.0);
                let flame = if t < 0.5 {
                    mix([196.0, 48.0, 14.0], [255.0, 150.0, 32.0], t * 2.0)
                } else {
                    mix([255.0, 150.0, 32.0], [255.0, 242.0, 176.0], (t - 0.5) * 2.0)
                };
                b.over(k, flame, fa);
            }
            if fa >= 0.5 {
                b.class[k] = class::FIRE;
            }
        });
    }
}

/// Optics and sensor: a slight blur ([1 2 1] / 4 both ways), atmospheric haze, sensor
/// noise, then 8-bit quantisation.
fn post(col: &[[f32; 3]], w: usize, h: usize, seed: u32) -> Vec<u8> {
    let mut tmp = vec![[0f32; 3]; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(i, row)| {
        let src = &col[i * w..(i + 1) * w];
        for j in 0..w {
            let (l, r) = (src[j.saturating_sub(1)], src[(j + 1).min(w - 1)]);
            let c = src[j];
            row[j] = [
                (l[0] + 2.0 * c[0] + r[0]) * 0.25,
                (l[1] + 2.0 * c[1] + r[1]) * 0.25,
                (l[2] + 2.0 * c[2] + r[2]) * 0.25,
            ];
        }
    });
    let haze = [168.0f32, 178.0, 190.0];
    let mut out = vec![0u8; w * h * 3];
    out.par_chunks_mut(w * 3).enumerate().for_each(|(i, row)| {
        let (up, dn) = (i.saturating_sub(1), (i + 1).min(h - 1));
        for j in 0..w {
            let (a, c, e) = (tmp[up * w + j], tmp[i * w + j], tmp[dn * w + j]);
            let n = 2.2 * noise::white(j as i32, i as i32, seed ^ 0x61);
            for ch in 0..3 {
                let v = (a[ch] + 2.0 * c[ch] + e[ch]) * 0.25;
                let v = v * 0.94 + haze[ch] * 0.06 + n;
                row[j * 3 + ch] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    });
    out
}
