//! QGroundControl plan files (fileType "Plan", version 1; mission version 2): a take-off, one
//! waypoint per pose, a return to launch. Altitudes are relative to home (MAV_FRAME 3,
//! GLOBAL_RELATIVE_ALT); yaw is a compass heading in degrees (clockwise from north).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::atomic_write;

/// MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_RETURN_TO_LAUNCH.
pub const NAV_WAYPOINT: u32 = 16;
pub const NAV_TAKEOFF: u32 = 22;
pub const NAV_RETURN_TO_LAUNCH: u32 = 20;
/// MAV_FRAME_GLOBAL_RELATIVE_ALT and MAV_FRAME_MISSION.
pub const FRAME_RELATIVE_ALT: u32 = 3;
pub const FRAME_MISSION: u32 = 2;
/// MAV_AUTOPILOT_PX4, MAV_TYPE_QUADROTOR.
pub const FIRMWARE_PX4: u32 = 12;
pub const VEHICLE_QUADROTOR: u32 = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct PlanFile {
    pub file_type: String,
    pub version: u32,
    pub ground_station: String,
    pub mission: Mission,
    pub geo_fence: GeoFence,
    pub rally_points: RallyPoints,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Mission {
    pub version: u32,
    pub firmware_type: u32,
    pub vehicle_type: u32,
    pub cruise_speed: f64,
    pub hover_speed: f64,
    pub global_plan_altitude_mode: u32,
    /// [latitude, longitude, altitude AMSL].
    pub planned_home_position: [f64; 3],
    pub items: Vec<Item>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "camelCase")]
pub struct Item {
    #[serde(rename = "type")]
    pub kind: String,
    pub auto_continue: bool,
    pub command: u32,
    pub do_jump_id: u32,
    pub frame: u32,
    /// The seven MAVLink mission parameters; QGC writes NaN (unset) as null.
    pub params: [Option<f64>; 7],
    #[serde(rename = "Altitude", skip_serializing_if = "Option::is_none", default)]
    pub altitude: Option<f64>,
    #[serde(rename = "AltitudeMode", skip_serializing_if = "Option::is_none", default)]
    pub altitude_mode: Option<u32>,
    #[serde(rename = "AMSLAltAboveTerrain", default)]
    pub amsl_alt_above_terrain: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeoFence {
    pub circles: Vec<serde_json::Value>,
    pub polygons: Vec<serde_json::Value>,
    pub version: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RallyPoints {
    pub points: Vec<serde_json::Value>,
    pub version: u32,
}

/// One waypoint: latitude, longitude (degrees), altitude above home (m), compass yaw (degrees,
/// None: the vehicle's choice).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Waypoint {
    pub lat: f64,
    pub lon: f64,
    pub alt: f64,
    pub yaw_deg: Option<f64>,
}

/// Compass heading (degrees clockwise from north, in [0, 360)) of an ENU heading (radians
/// counter-clockwise from east).
pub fn compass_deg(enu_heading: f64) -> f64 {
    (90.0 - enu_heading.to_degrees()).rem_euclid(360.0)
}

fn simple(n: u32, command: u32, frame: u32, params: [Option<f64>; 7], alt: Option<f64>) -> Item {
    Item {
        kind: "SimpleItem".into(),
        auto_continue: true,
        command,
        do_jump_id: n,
        frame,
        params,
        altitude: alt,
        altitude_mode: alt.map(|_| 1),
        amsl_alt_above_terrain: None,
    }
}

impl PlanFile {
    /// Take-off at home to the first waypoint's altitude, the waypoints, return to launch.
    /// `home` is [latitude, longitude, ground altitude AMSL].
    pub fn new(home: [f64; 3], waypoints: &[Waypoint], cruise_speed: f64) -> Result<Self> {
        if waypoints.is_empty() {
            return Err(Error::invalid("plan", "a mission needs at least one waypoint"));
        }
        let finite = |v: f64| v.is_finite();
        if !home.iter().all(|&v| finite(v))
            || !waypoints
                .iter()
                .all(|w| finite(w.lat) && finite(w.lon) && finite(w.alt) && w.yaw_deg.is_none_or(finite))
        {
            return Err(Error::invalid("plan", "waypoints and home must be finite"));
        }
        let alt0 = waypoints[0].alt;
        let mut items = vec![simple(
            1,
            NAV_TAKEOFF,
            FRAME_RELATIVE_ALT,
            [Some(0.0), Some(0.0), Some(0.0), None, Some(home[0]), Some(home[1]), Some(alt0)],
            Some(alt0),
        )];
        for w in waypoints {
            let n = items.len() as u32 + 1;
            items.push(simple(
                n,
                NAV_WAYPOINT,
                FRAME_RELATIVE_ALT,
                [Some(0.0), Some(0.0), Some(0.0), w.yaw_deg, Some(w.lat), Some(w.lon), Some(w.alt)],
                Some(w.alt),
            ));
        }
        let n = items.len() as u32 + 1;
        items.push(simple(n, NAV_RETURN_TO_LAUNCH, FRAME_MISSION, [Some(0.0); 7], None));
        Ok(PlanFile {
            file_type: "Plan".into(),
            version: 1,
            ground_station: format!("diffippo-gpu {}", env!("CARGO_PKG_VERSION")),
            mission: Mission {
                version: 2,
                firmware_type: FIRMWARE_PX4,
                vehicle_type: VEHICLE_QUADROTOR,
                cruise_speed,
                hover_speed: cruise_speed,
                global_plan_altitude_mode: 1,
                planned_home_position: home,
                items,
            },
            geo_fence: GeoFence { circles: vec![], polygons: vec![], version: 2 },
            rally_points: RallyPoints { points: vec![], version: 2 },
        })
    }

    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(|e| Error::invalid("plan", e.to_string()))?;
        atomic_write(path, |w| w.write_all(text.as_bytes()))
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| Error::format(path, format!("not a QGroundControl plan: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_has_take_off_waypoints_and_return_and_reads_back() {
        let wps = [
            Waypoint { lat: 47.1, lon: 8.1, alt: 40.0, yaw_deg: Some(90.0) },
            Waypoint { lat: 47.2, lon: 8.2, alt: 40.0, yaw_deg: None },
        ];
        let p = PlanFile::new([47.0, 8.0, 410.0], &wps, 5.0).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.plan");
        p.write(&path).unwrap();
        let raw: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(raw["fileType"], "Plan");
        assert_eq!(raw["mission"]["items"][2]["params"][3], serde_json::Value::Null, "unset yaw is null");
        let back = PlanFile::read(&path).unwrap();
        assert_eq!(back, p);
        let items = &back.mission.items;
        assert_eq!(items.iter().map(|i| i.command).collect::<Vec<_>>(), [22, 16, 16, 20]);
        assert_eq!(items.iter().map(|i| i.do_jump_id).collect::<Vec<_>>(), [1, 2, 3, 4]);
        assert_eq!(items[1].params[4..], [Some(47.1), Some(8.1), Some(40.0)]);
        assert!(PlanFile::new([47.0, 8.0, 0.0], &[], 5.0).is_err());
        assert_eq!(compass_deg(0.0), 90.0);
        assert_eq!(compass_deg(std::f64::consts::FRAC_PI_2), 0.0);
        assert_eq!(compass_deg(std::f64::consts::PI), 270.0);
    }
}
