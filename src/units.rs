//! Metres on a grid: the scale of a belief map (metres per cell and the ENU position of cell
//! (0, 0)'s centre), from world.json or given, and the conversions of lengths and poses
//! between it and the grid frame (DESIGN.md: x right, y down, theta atan2 in that frame;
//! ENU: x east, y north, heading counter-clockwise from east).

use std::path::Path;

use serde::Serialize;

use crate::error::{Error, Result};
use crate::trajectory::Pose;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GridScale {
    pub metres_per_px: f64,
    /// ENU metres (east, north) of the centre of cell (0, 0).
    pub origin: [f64; 2],
}

impl GridScale {
    pub fn new(metres_per_px: f64, origin: [f64; 2]) -> Result<Self> {
        if !(metres_per_px.is_finite() && metres_per_px > 0.0) {
            return Err(Error::invalid("metres_per_px", format!("{metres_per_px} is not a positive length")));
        }
        if !origin.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid("origin", "not finite"));
        }
        Ok(GridScale { metres_per_px, origin })
    }

    /// The scale of a `width` x `height` cell grid laid over the whole image of the world in
    /// `dir` (its world.json): the grid `belief` makes of the world's rgb.png, and the one of
    /// belief_buildings.npy.
    pub fn of_world(dir: &Path, width: usize, height: usize) -> Result<Self> {
        let path = dir.join("world.json");
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let j: serde_json::Value = serde_json::from_str(&text).map_err(|e| Error::format(&path, e.to_string()))?;
        let num =
            |k: &str| j[k].as_f64().ok_or_else(|| Error::format(&path, format!("world.json lacks the number {k:?}")));
        let (w_px, h_px, m) = (num("width")?, num("height")?, num("metres_per_px")?);
        let o = j["origin"]
            .as_array()
            .and_then(|a| Some([a.first()?.as_f64()?, a.get(1)?.as_f64()?]))
            .ok_or_else(|| Error::format(&path, "world.json lacks origin [east, north]"))?;
        Self::new(m, o)?.over_image(w_px, h_px, width, height, "world")
    }

    /// The scale of a `width` x `height` cell grid laid over a whole image of `w_px` x `h_px`
    /// pixels whose pixels have this scale (`what` names the image in errors).
    pub fn over_image(&self, w_px: f64, h_px: f64, width: usize, height: usize, what: &str) -> Result<Self> {
        let (m, o) = (self.metres_per_px, self.origin);
        if width == 0 || height == 0 {
            return Err(Error::invalid("belief", "an empty grid has no scale"));
        }
        let (cw, ch) = (w_px * m / width as f64, h_px * m / height as f64);
        if (cw - ch).abs() > 1e-9 * cw.max(ch) {
            return Err(Error::invalid(
                what,
                format!("a {width} x {height} grid over the {w_px} x {h_px} px image has non-square cells"),
            ));
        }
        // the image's top-left corner, then the first cell's centre
        let (left, top) = (o[0] - m / 2.0, o[1] + m / 2.0);
        Self::new(cw, [left + cw / 2.0, top - cw / 2.0])
    }

    pub fn px(&self, metres: f64) -> f64 {
        metres / self.metres_per_px
    }

    pub fn metres(&self, px: f64) -> f64 {
        px * self.metres_per_px
    }

    /// The grid pose of ENU position (east, north) with ENU heading `heading` (radians,
    /// counter-clockwise from east).
    pub fn to_grid(&self, east: f64, north: f64, heading: f64) -> Pose {
        Pose::new((east - self.origin[0]) / self.metres_per_px, (self.origin[1] - north) / self.metres_per_px, -heading)
    }

    /// ENU (east, north, heading) of a grid pose.
    pub fn to_enu(&self, p: Pose) -> [f64; 3] {
        [self.origin[0] + p.x * self.metres_per_px, self.origin[1] - p.y * self.metres_per_px, -p.theta]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_grid_has_the_truth_belief_s_scale_and_poses_round_trip() {
        // world.json of the default 1 km town: 1000 px at 1 m/px, pixel (0, 0) centred at
        // (0.5, 999.5); its 256-cell truth belief has 3.90625 m cells centred from
        // (1.953125, 998.046875)
        let dir = tempfile::tempdir().unwrap();
        let j = serde_json::json!({"width": 1000, "height": 1000, "metres_per_px": 1.0, "origin": [0.5, 999.5]});
        std::fs::write(dir.path().join("world.json"), j.to_string()).unwrap();
        let s = GridScale::of_world(dir.path(), 256, 256).unwrap();
        assert_eq!((s.metres_per_px, s.origin), (3.90625, [1.953125, 998.046875]));
        let full = GridScale::of_world(dir.path(), 1000, 1000).unwrap();
        assert_eq!((full.metres_per_px, full.origin), (1.0, [0.5, 999.5]));
        // north-east of the first cell's centre is right of it and up the image
        let p = s.to_grid(s.origin[0] + 39.0625, s.origin[1] + 19.53125, std::f64::consts::FRAC_PI_2);
        assert_eq!((p.x, p.y), (10.0, -5.0));
        assert!((p.theta + std::f64::consts::FRAC_PI_2).abs() < 1e-12, "north is -y in the grid frame");
        let back = s.to_enu(p);
        assert!((back[0] - s.origin[0] - 39.0625).abs() < 1e-9 && (back[1] - s.origin[1] - 19.53125).abs() < 1e-9);
        assert!(GridScale::of_world(dir.path(), 100, 50).is_err(), "non-square cells");
        assert!(GridScale::new(0.0, [0.0, 0.0]).is_err());
        assert!(GridScale::of_world(&dir.path().join("none"), 10, 10).is_err());
    }
}
