//! Mission files for the tools drone operators use: QGroundControl `.plan` files (PX4 and
//! ArduPilot load them) and GeoJSON (RFC 7946: QGIS, geojson.io, Leaflet).

pub mod geojson;
pub mod qgc;
