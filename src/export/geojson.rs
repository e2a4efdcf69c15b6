//! GeoJSON (RFC 7946) FeatureCollections of a mission: WGS84 positions [longitude, latitude,
//! altitude], each feature with properties saying what it is.

use std::path::Path;

use geojson::{Feature, FeatureCollection, Geometry, JsonObject};

use crate::error::{Error, Result};
use crate::io::atomic_write;

/// A feature at [lon, lat, alt] with `props`.
pub fn point(lon_lat_alt: [f64; 3], props: serde_json::Value) -> Feature {
    feature(Geometry::new_point(lon_lat_alt.to_vec()), props)
}

/// A line through [lon, lat, alt] positions with `props` (at least two positions: a single
/// one is doubled, as RFC 7946 asks of a LineString).
pub fn line(positions: &[[f64; 3]], props: serde_json::Value) -> Feature {
    let mut pts: Vec<Vec<f64>> = positions.iter().map(|p| p.to_vec()).collect();
    if pts.len() == 1 {
        pts.push(pts[0].clone());
    }
    feature(Geometry::new_line_string(pts), props)
}

fn feature(g: Geometry, props: serde_json::Value) -> Feature {
    let properties: Option<JsonObject> = match props {
        serde_json::Value::Object(m) => Some(m),
        _ => None,
    };
    Feature { geometry: Some(g), properties, ..Default::default() }
}

/// Writes the collection atomically; every position must be finite.
pub fn write(path: &Path, features: Vec<Feature>) -> Result<()> {
    let fc = FeatureCollection::new(features);
    let text = serde_json::to_string_pretty(&fc).map_err(|e| Error::invalid("geojson", e.to_string()))?;
    if text.contains("NaN") || text.contains("inf") {
        return Err(Error::invalid("geojson", "a position is not finite"));
    }
    atomic_write(path, |w| w.write_all(text.as_bytes()))
}

/// Reads a FeatureCollection back (tests, and users' tools).
pub fn read(path: &Path) -> Result<FeatureCollection> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    text.parse::<geojson::GeoJson>()
        .map_err(|e| Error::format(path, format!("not GeoJSON: {e}")))
        .and_then(|g| FeatureCollection::try_from(g).map_err(|e| Error::format(path, e.to_string())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_collection_of_a_line_and_a_point_reads_back_in_lon_lat_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.geojson");
        let f = vec![
            line(&[[8.0, 47.0, 40.0], [8.001, 47.001, 40.0]], serde_json::json!({"kind": "planned", "drone": 1})),
            point([8.0, 47.0, 0.0], serde_json::json!({"kind": "home"})),
            line(&[[8.0, 47.0, 40.0]], serde_json::json!({"kind": "flown"})),
        ];
        write(&p, f).unwrap();
        let fc = read(&p).unwrap();
        assert_eq!(fc.features.len(), 3);
        let props = fc.features[0].properties.as_ref().unwrap();
        assert_eq!(props["kind"], "planned");
        match &fc.features[0].geometry.as_ref().unwrap().value {
            geojson::GeometryValue::LineString { coordinates } => {
                assert_eq!(coordinates[1].as_slice(), &[8.001, 47.001, 40.0])
            }
            g => panic!("{g:?}"),
        }
        match &fc.features[2].geometry.as_ref().unwrap().value {
            geojson::GeometryValue::LineString { coordinates } => assert_eq!(coordinates.len(), 2),
            g => panic!("{g:?}"),
        }
    }
}
