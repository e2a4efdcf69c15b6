//! The paper's sector sensor: range term R, field-of-view term A, V_t = R * A.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Logit at which a pose's visibility is cut to zero: sigmoid(-18.5) < 1e-8, so dropping
/// cells beyond `r_cut` changes each log(1 - V_t) term by less than 1e-8.
pub const CUT_LOGIT: f64 = 18.5;
/// Largest per-pose visibility (keeps log(1 - V_t) finite). Same constant as sensor.wgsl.
pub const V_MAX: f64 = 0.999999;
/// Below this squared distance from the pose the bearing is undefined (dtheta = 0).
pub const D2_MIN: f64 = 1e-12;
/// Epsilon of J = sum(B V) / (sum B + eps).
pub const EPS_J: f64 = 1e-6;

/// Sensor parameters; defaults are the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sensor {
    /// Maximum range in pixels.
    pub r_max: f64,
    /// Total field of view in degrees (the half-angle theta_fov is half of it).
    pub fov_deg: f64,
    /// Range sharpness.
    pub k_r: f64,
    /// Angle sharpness.
    pub k_theta: f64,
}

impl Default for Sensor {
    fn default() -> Self {
        Sensor { r_max: 25.0, fov_deg: 60.0, k_r: 1.0, k_theta: 5.0 }
    }
}

impl Sensor {
    /// Refuses values the model cannot use, naming the flag.
    pub fn validate(&self) -> Result<()> {
        let check = |name: &str, v: f64, ok: bool, what: &str| {
            if !v.is_finite() || !ok {
                Err(Error::invalid(name, format!("{v} is not {what}")))
            } else {
                Ok(())
            }
        };
        check("r_max", self.r_max, self.r_max > 0.0, "a positive range in pixels")?;
        check("fov_deg", self.fov_deg, self.fov_deg > 0.0 && self.fov_deg <= 360.0, "in (0, 360]")?;
        check("k_r", self.k_r, self.k_r > 0.0, "positive")?;
        check("k_theta", self.k_theta, self.k_theta > 0.0, "positive")?;
        Ok(())
    }

    pub fn half_fov(&self) -> f64 {
        (self.fov_deg * 0.5).to_radians()
    }

    /// Distance beyond which V_t is taken as 0 (V_t < 1e-8 there).
    pub fn r_cut(&self) -> f64 {
        self.r_max + CUT_LOGIT / self.k_r
    }
}
