//! Plane geometry of the world layout, in metres in the image frame (u east, v south,
//! origin at the top-left corner of the image).

pub type P2 = [f32; 2];

#[inline]
pub fn add(a: P2, b: P2) -> P2 {
    [a[0] + b[0], a[1] + b[1]]
}
#[inline]
pub fn sub(a: P2, b: P2) -> P2 {
    [a[0] - b[0], a[1] - b[1]]
}
#[inline]
pub fn scale(a: P2, s: f32) -> P2 {
    [a[0] * s, a[1] * s]
}
#[inline]
pub fn dot(a: P2, b: P2) -> f32 {
    a[0] * b[0] + a[1] * b[1]
}
#[inline]
pub fn len(a: P2) -> f32 {
    dot(a, a).sqrt()
}
#[inline]
pub fn perp(a: P2) -> P2 {
    [-a[1], a[0]]
}

/// Axis-aligned bounding box [u0, v0, u1, v1].
pub type BBox = [f32; 4];

pub fn bbox_of(pts: &[P2]) -> BBox {
    let mut b = [f32::INFINITY, f32::INFINITY, f32::NEG_INFINITY, f32::NEG_INFINITY];
    for p in pts {
        b = [b[0].min(p[0]), b[1].min(p[1]), b[2].max(p[0]), b[3].max(p[1])];
    }
    b
}

pub fn grow(b: BBox, m: f32) -> BBox {
    [b[0] - m, b[1] - m, b[2] + m, b[3] + m]
}

pub fn union(a: BBox, b: BBox) -> BBox {
    [a[0].min(b[0]), a[1].min(b[1]), a[2].max(b[2]), a[3].max(b[3])]
}

/// A convex polygon as the intersection of half-planes n . p <= c (n outward, unit).
#[derive(Debug, Clone)]
pub struct Convex {
    pub pts: Vec<P2>,
    planes: Vec<(P2, f32)>,
    pub bb: BBox,
}

impl Convex {
    /// From the vertices of a convex polygon in either winding.
    pub fn new(pts: Vec<P2>) -> Convex {
        let n = pts.len();
        let mut area = 0.0;
        for i in 0..n {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            area += a[0] * b[1] - b[0] * a[1];
        }
        let sign = if area >= 0.0 { 1.0 } else { -1.0 };
        let mut planes = Vec::with_capacity(n);
        for i in 0..n {
            let (a, b) = (pts[i], pts[(i + 1) % n]);
            let e = sub(b, a);
            let l = len(e);
            if l < 1e-6 {
                continue;
            }
            // Outward normal of a counter-clockwise (in u-v, area > 0) edge.
            let nrm = scale([e[1], -e[0]], sign / l);
            planes.push((nrm, dot(nrm, a)));
        }
        let bb = bbox_of(&pts);
        Convex { pts, planes, bb }
    }

    /// Signed distance-like value: exact inside and along edges, a lower bound near corners.
    #[inline]
    pub fn sdf(&self, p: P2) -> f32 {
        let mut d = f32::NEG_INFINITY;
        for &(n, c) in &self.planes {
            d = d.max(dot(n, p) - c);
        }
        d
    }

    pub fn translated(&self, d: P2) -> Convex {
        Convex::new(self.pts.iter().map(|&p| add(p, d)).collect())
    }
}

/// An oriented rectangle: centre, unit long axis, half sizes along (axis, perp(axis)).
#[derive(Debug, Clone, Copy)]
pub struct Rect {
    pub c: P2,
    pub ax: P2,
    pub half: P2,
}

impl Rect {
    pub fn corners(&self) -> Vec<P2> {
        let (a, b) = (scale(self.ax, self.half[0]), scale(perp(self.ax), self.half[1]));
        vec![sub(sub(self.c, a), b), sub(add(self.c, a), b), add(add(self.c, a), b), add(sub(self.c, a), b)]
    }
    pub fn convex(&self) -> Convex {
        Convex::new(self.corners())
    }
    /// Local coordinates (along the axis, across it).
    #[inline]
    pub fn local(&self, p: P2) -> P2 {
        let d = sub(p, self.c);
        [dot(d, self.ax), dot(d, perp(self.ax))]
    }
    pub fn at(&self, l: P2) -> P2 {
        add(add(self.c, scale(self.ax, l[0])), scale(perp(self.ax), l[1]))
    }
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in u-v.
pub fn convex_hull(mut pts: Vec<P2>) -> Vec<P2> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: P2, a: P2, b: P2| (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
    let mut hull: Vec<P2> = Vec::with_capacity(pts.len() * 2);
    for &p in pts.iter().chain(pts.iter().rev().skip(1)) {
        while hull.len() >= 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(p);
    }
    hull.pop();
    hull
}

/// Distance from p to the segment a-b, and the position along it (metres from a).
#[inline]
pub fn seg_dist(p: P2, a: P2, b: P2) -> (f32, f32) {
    let ab = sub(b, a);
    let l2 = dot(ab, ab);
    let t = if l2 > 0.0 { (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
    let q = add(a, scale(ab, t));
    (len(sub(p, q)), t * l2.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn convex_sdf_and_hull() {
        let r = Rect { c: [10.0, 5.0], ax: [0.6, 0.8], half: [4.0, 2.0] };
        let c = r.convex();
        assert!((c.sdf(r.c) + 2.0).abs() < 1e-5);
        assert!((c.sdf(r.at([0.0, 3.0])) - 1.0).abs() < 1e-5);
        assert!(c.sdf(r.at([4.5, 0.0])) > 0.0);
        let hull =
            convex_hull(r.corners().into_iter().chain(r.corners().into_iter().map(|p| add(p, [5.0, 0.0]))).collect());
        let h = Convex::new(hull);
        assert!(h.sdf(add(r.c, [2.5, 0.0])) < 0.0);
        assert!(h.sdf(add(r.at([4.0, 0.0]), [4.9, 0.0])) < 0.0);
        assert!(h.sdf(add(r.c, [-5.0, 0.0])) > 0.0);
    }
}
