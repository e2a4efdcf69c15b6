//! Georeferencing: the mission's local frame (ENU metres: x east, y north, as world.json's)
//! tied to WGS84 latitude and longitude, and the georeference of an input image (its world
//! file or GeoTIFF tags) as a grid scale in that frame. The geodesy is map_3d's (the tangent
//! plane of a local frame) and utm's (UTM grids); none of it is written here.
//!
//! The local frame is always the image's own coordinate frame shifted so that numbers stay
//! small (the GPU simulation runs in f32): a UTM image's local (0, 0) is its lower-left
//! corner, a procedural world's is world.json's (0, 0).

use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::error::{Error, Result};
use crate::units::GridScale;

/// Where the local frame sits on the Earth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Frame {
    /// The tangent plane (ENU) at latitude/longitude `lat0`, `lon0` (degrees, WGS84, height
    /// 0): local (east, north) is that plane's, offset by (e0, n0).
    Enu { lat0: f64, lon0: f64, e0: f64, n0: f64 },
    /// A UTM grid of WGS84: local (east, north) = (easting - e0, northing - n0).
    Utm { zone: u8, north: bool, e0: f64, n0: f64 },
}

impl Frame {
    /// The tangent plane at (lat, lon) with local (0, 0) there.
    pub fn at(lat: f64, lon: f64) -> Result<Self> {
        check_latlon(lat, lon, "origin_latlon")?;
        Ok(Frame::Enu { lat0: lat, lon0: lon, e0: 0.0, n0: 0.0 })
    }

    /// [latitude, longitude] in degrees of local (east, north) metres.
    pub fn to_latlon(&self, east: f64, north: f64) -> Result<[f64; 2]> {
        match *self {
            Frame::Enu { lat0, lon0, e0, n0 } => {
                let e = map_3d::Ellipsoid::WGS84;
                let (lat, lon, _) =
                    map_3d::enu2geodetic(east + e0, north + n0, 0.0, lat0.to_radians(), lon0.to_radians(), 0.0, e);
                Ok([lat.to_degrees(), wrap_lon(lon.to_degrees())])
            }
            Frame::Utm { zone, north: hemisphere_north, e0, n0 } => {
                // utm takes a latitude band letter only for its hemisphere: N and above is north
                let letter = if hemisphere_north { 'N' } else { 'M' };
                utm::wsg84_utm_to_lat_lon(east + e0, north + n0, zone, letter)
                    .map(|(lat, lon)| [lat, lon])
                    .map_err(|e| Error::invalid("georeference", format!("UTM zone {zone}: {e:?} at ({east}, {north})")))
            }
        }
    }

    /// Local (east, north) metres of [latitude, longitude] in degrees.
    pub fn from_latlon(&self, lat: f64, lon: f64) -> Result<[f64; 2]> {
        check_latlon(lat, lon, "latlon")?;
        match *self {
            Frame::Enu { lat0, lon0, e0, n0 } => {
                let (e, n, _) = map_3d::geodetic2enu(
                    lat.to_radians(),
                    lon.to_radians(),
                    0.0,
                    lat0.to_radians(),
                    lon0.to_radians(),
                    0.0,
                    map_3d::Ellipsoid::WGS84,
                );
                Ok([e - e0, n - n0])
            }
            Frame::Utm { zone, north, e0, n0 } => {
                let (n, e, _) = utm::to_utm_wgs84(lat, lon, zone);
                // utm adds the southern false northing by the point's own hemisphere, not the grid's
                let n = match (north, lat > 0.0) {
                    (true, false) => n - 10_000_000.0,
                    (false, true) => n + 10_000_000.0,
                    _ => n,
                };
                Ok([e - e0, n - n0])
            }
        }
    }
}

fn wrap_lon(lon: f64) -> f64 {
    (lon + 540.0).rem_euclid(360.0) - 180.0
}

fn check_latlon(lat: f64, lon: f64, flag: &str) -> Result<()> {
    if !(lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0) {
        return Err(Error::invalid(
            flag,
            format!("({lat}, {lon}) is not a latitude in [-90, 90] and longitude in [-180, 180]"),
        ));
    }
    Ok(())
}

/// `LAT,LON` in degrees.
pub fn parse_latlon(s: &str) -> std::result::Result<[f64; 2], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|t| t.trim().parse::<f64>().map_err(|_| format!("{t:?} is not a number")))
        .collect::<std::result::Result<_, _>>()?;
    match v[..] {
        [lat, lon] if lat.is_finite() && lon.is_finite() && lat.abs() <= 90.0 && lon.abs() <= 180.0 => Ok([lat, lon]),
        _ => Err(format!("{s:?} is not LAT,LON in degrees (latitude in [-90, 90], longitude in [-180, 180])")),
    }
}

/// The coordinate reference system of an image's georeference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Crs {
    /// Latitude/longitude degrees (EPSG:4326).
    Wgs84,
    /// UTM metres of WGS84 (EPSG:326zz north, 327zz south).
    Utm { zone: u8, north: bool },
    /// Metres of a local ENU frame whose (0, 0) is at `--origin-latlon`.
    Local,
}

impl std::str::FromStr for Crs {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        let t = s.trim().to_ascii_lowercase();
        let bad = || format!("{s:?} is not a CRS: wgs84 (epsg:4326), utm:ZONE{{n|s}} (epsg:326ZZ / 327ZZ) or local");
        match t.as_str() {
            "wgs84" | "epsg:4326" => return Ok(Crs::Wgs84),
            "local" | "enu" => return Ok(Crs::Local),
            _ => {}
        }
        if let Some(code) = t.strip_prefix("epsg:") {
            let c: u32 = code.parse().map_err(|_| bad())?;
            return Crs::from_epsg(c).ok_or_else(bad);
        }
        if let Some(z) = t.strip_prefix("utm:") {
            let (num, hemi) = z.split_at(z.len().saturating_sub(1));
            let zone: u8 = num.parse().map_err(|_| bad())?;
            let north = match hemi {
                "n" => true,
                "s" => false,
                _ => return Err(bad()),
            };
            if !(1..=60).contains(&zone) {
                return Err(bad());
            }
            return Ok(Crs::Utm { zone, north });
        }
        Err(bad())
    }
}

impl Crs {
    pub fn from_epsg(code: u32) -> Option<Self> {
        match code {
            4326 => Some(Crs::Wgs84),
            32601..=32660 => Some(Crs::Utm { zone: (code - 32600) as u8, north: true }),
            32701..=32760 => Some(Crs::Utm { zone: (code - 32700) as u8, north: false }),
            _ => None,
        }
    }
}

/// The affine map of a world file: x = a col + b row + c, y = d col + e row + f for the
/// centre of pixel (col, row), in the CRS's units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Affine {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub d: f64,
    pub e: f64,
    pub f: f64,
}

/// The world files GIS tools write beside an image, in the order they are looked for.
pub fn world_file_candidates(image: &Path) -> Vec<PathBuf> {
    let ext = image.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let short = match ext.as_str() {
        "png" => Some("pgw"),
        "jpg" | "jpeg" => Some("jgw"),
        "tif" | "tiff" => Some("tfw"),
        _ => None,
    };
    let mut v: Vec<PathBuf> = short.into_iter().map(|s| image.with_extension(s)).collect();
    if !ext.is_empty() {
        v.push(image.with_extension(format!("{ext}w")));
    }
    v.push(image.with_extension("wld"));
    v
}

/// Reads a world file: six numbers, one per line (A, D, B, E, C, F).
pub fn read_world_file(path: &Path) -> Result<Affine> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let nums: Vec<f64> = text
        .split_whitespace()
        .enumerate()
        .map(|(i, t)| {
            t.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| Error::format(path, format!("line {}: {t:?} is not a finite number", i + 1)))
        })
        .collect::<Result<_>>()?;
    if nums.len() != 6 {
        return Err(Error::format(path, format!("a world file has 6 numbers, this one {}", nums.len())));
    }
    Ok(Affine { a: nums[0], d: nums[1], b: nums[2], e: nums[3], c: nums[4], f: nums[5] })
}

/// The affine map and the CRS (when its GeoKeys name one this reads) of a GeoTIFF; None when
/// the TIFF has no model tie point and pixel scale.
pub fn read_geotiff(path: &Path) -> Result<Option<(Affine, Option<Crs>)>> {
    use tiff::tags::Tag;
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(file))
        .map_err(|e| Error::format(path, format!("not a TIFF: {e}")))?;
    let bad = |e: tiff::TiffError| Error::format(path, format!("GeoTIFF tags: {e}"));
    let scale = dec.find_tag(Tag::ModelPixelScaleTag).map_err(bad)?;
    let tie = dec.find_tag(Tag::ModelTiepointTag).map_err(bad)?;
    let (Some(scale), Some(tie)) = (scale, tie) else { return Ok(None) };
    let s = scale.into_f64_vec().map_err(bad)?;
    let t = tie.into_f64_vec().map_err(bad)?;
    if s.len() < 2 || t.len() < 6 || !s.iter().chain(&t).all(|v| v.is_finite()) {
        return Err(Error::format(path, "ModelPixelScale needs 2 numbers and ModelTiepoint 6, all finite"));
    }
    let keys: Vec<u64> = match dec.find_tag(Tag::GeoKeyDirectoryTag).map_err(bad)? {
        Some(v) => v.into_u64_vec().map_err(bad)?,
        None => Vec::new(),
    };
    // GeoKey directory: header (4 shorts) then (key, location, count, value) quadruples
    let key = |k: u64| keys.get(4..).and_then(|q| q.chunks_exact(4).find(|c| c[0] == k && c[1] == 0).map(|c| c[3]));
    let point = key(1025) == Some(2); // GTRasterTypeGeoKey: 2 = PixelIsPoint
    let crs = key(3072).or(key(2048)).and_then(|c| Crs::from_epsg(c as u32));
    // tie point (i, j) -> (x, y): PixelIsArea ties the corner of pixel (i, j), PixelIsPoint its centre
    let (i, j, x, y) = (t[0], t[1], t[3], t[4]);
    let (sx, sy) = (s[0], s[1]);
    let shift = if point { 0.0 } else { 0.5 };
    let a = Affine { a: sx, b: 0.0, c: x + (shift - i) * sx, d: 0.0, e: -sy, f: y - (shift - j) * sy };
    Ok(Some((a, crs)))
}

/// An image's place on the Earth: the scale of its pixels in the local frame, and the frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ImageGeoref {
    /// Metres per image pixel and the local ENU position of pixel (0, 0)'s centre.
    pub pixels: GridScale,
    pub frame: Frame,
}

impl ImageGeoref {
    /// The georeference of an image `width` x `height` px with the affine map `t` in `crs`
    /// (`origin` = the latitude/longitude of a local CRS's (0, 0)).
    pub fn from_affine(
        t: &Affine,
        crs: Crs,
        width: usize,
        height: usize,
        origin: Option<[f64; 2]>,
        source: &Path,
    ) -> Result<Self> {
        let fail = |m: String| Err(Error::format(source, m));
        if t.b.abs() > 1e-9 * t.a.abs() || t.d.abs() > 1e-9 * t.e.abs() {
            return fail(
                "a rotated georeference (non-zero rotation terms) is not supported: warp the image north-up".into(),
            );
        }
        if !(t.a > 0.0 && t.e < 0.0) {
            return fail(format!("pixel sizes {} x {} are not a north-up image (x size > 0, y size < 0)", t.a, t.e));
        }
        // the lower-left corner of the image in CRS units
        let (left, bottom) = (t.c - t.a / 2.0, t.f + t.e * (height as f64 - 0.5));
        let square = |mx: f64, my: f64| -> Result<f64> {
            if (mx - my).abs() > 0.02 * mx.max(my) {
                return Err(Error::format(
                    source,
                    format!("pixels are {mx:.4} x {my:.4} m, not square: resample to square metre pixels (e.g. gdalwarp -t_srs EPSG:326ZZ)"),
                ));
            }
            Ok((mx + my) / 2.0)
        };
        let (frame, m, o) = match crs {
            Crs::Utm { zone, north } => {
                let m = square(t.a, -t.e)?;
                (Frame::Utm { zone, north, e0: left, n0: bottom }, m, [t.c - left, t.f - bottom])
            }
            Crs::Local => {
                let [lat, lon] = origin.ok_or_else(|| {
                    Error::invalid(
                        "origin_latlon",
                        format!("{} is in local metres: give --origin-latlon LAT,LON of its (0, 0)", source.display()),
                    )
                })?;
                check_latlon(lat, lon, "origin_latlon")?;
                let m = square(t.a, -t.e)?;
                (Frame::Enu { lat0: lat, lon0: lon, e0: left, n0: bottom }, m, [t.c - left, t.f - bottom])
            }
            Crs::Wgs84 => {
                check_latlon(bottom, left, "georeference")?;
                let f = Frame::Enu { lat0: bottom, lon0: left, e0: 0.0, n0: 0.0 };
                // the metres of one pixel at the image's centre
                let (cx, cy) = (t.c + t.a * (width as f64 - 1.0) / 2.0, t.f + t.e * (height as f64 - 1.0) / 2.0);
                let p = f.from_latlon(cy, cx)?;
                let px = f.from_latlon(cy, cx + t.a)?;
                let py = f.from_latlon(cy + t.e, cx)?;
                let m = square((px[0] - p[0]).hypot(px[1] - p[1]), (py[0] - p[0]).hypot(py[1] - p[1]))?;
                (f, m, [m / 2.0, m * (height as f64 - 0.5)])
            }
        };
        Ok(ImageGeoref { pixels: GridScale::new(m, o)?, frame })
    }

    /// Pixel size in metres and the frame of an image with no georeference of its own: its
    /// lower-left corner at local (0, 0), which lies at `origin` (latitude, longitude).
    pub fn plain(metres_per_px: f64, height: usize, origin: [f64; 2]) -> Result<Self> {
        let pixels = GridScale::new(metres_per_px, [metres_per_px / 2.0, metres_per_px * (height as f64 - 0.5)])?;
        Ok(ImageGeoref { pixels, frame: Frame::at(origin[0], origin[1])? })
    }
}

/// The georeference of `image` (`width` x `height` px): its GeoTIFF tags, else a world file
/// beside it, in `crs` (a GeoTIFF's own GeoKeys when not given). None when it has neither.
pub fn georef_of_image(
    image: &Path,
    width: usize,
    height: usize,
    crs: Option<Crs>,
    origin: Option<[f64; 2]>,
) -> Result<Option<(ImageGeoref, PathBuf)>> {
    let ext = image.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    if ext == "tif" || ext == "tiff" {
        if let Some((t, own)) = read_geotiff(image)? {
            let crs = crs.or(own).ok_or_else(|| {
                Error::invalid(
                    "crs",
                    format!(
                        "{}: its GeoKeys name no CRS this reads (EPSG:4326, 326ZZ, 327ZZ): give --crs",
                        image.display()
                    ),
                )
            })?;
            return Ok(Some((ImageGeoref::from_affine(&t, crs, width, height, origin, image)?, image.to_path_buf())));
        }
    }
    for wf in world_file_candidates(image) {
        if wf.is_file() {
            let t = read_world_file(&wf)?;
            let crs = crs.ok_or_else(|| {
                Error::invalid(
                    "crs",
                    format!("{} has no CRS: give --crs wgs84, utm:ZONE{{n|s}} or local", wf.display()),
                )
            })?;
            return Ok(Some((ImageGeoref::from_affine(&t, crs, width, height, origin, &wf)?, wf)));
        }
    }
    Ok(None)
}

/// The scale of a `width` x `height` cell grid laid over the whole of a georeferenced
/// image (GeoTIFF tags or a world file beside it), in the image's local metres (UTM:
/// metres from its lower-left corner).
pub fn grid_over_image(image: &Path, crs: Option<Crs>, width: usize, height: usize) -> Result<GridScale> {
    let (w, h) = image::image_dimensions(image).map_err(|e| Error::format(image, e.to_string()))?;
    // a local CRS needs a latitude/longitude only for its frame, which no grid uses
    let (g, _) = georef_of_image(image, w as usize, h as usize, crs, Some([0.0, 0.0]))?.ok_or_else(|| {
        Error::invalid(
            "georef",
            format!(
                "{} has no georeference (no GeoTIFF tags, no .pgw/.jgw/.tfw world file beside it)",
                image.display()
            ),
        )
    })?;
    g.pixels.over_image(w as f64, h as f64, width, height, "georef")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_local_frame_round_trips_and_a_kilometre_east_is_about_the_right_longitude() {
        let f = Frame::at(47.0, 8.0).unwrap();
        let [lat, lon] = f.to_latlon(1000.0, 0.0).unwrap();
        // one degree of longitude at 47 N is about 75.9 km
        assert!((lon - 8.0 - 1000.0 / 75_900.0).abs() < 2e-4, "{lon}");
        assert!((lat - 47.0).abs() < 1e-4);
        let back = f.from_latlon(lat, lon).unwrap();
        assert!((back[0] - 1000.0).abs() < 1e-4 && back[1].abs() < 1e-4, "{back:?}");
        assert!(Frame::at(95.0, 0.0).is_err());
    }

    #[test]
    fn crs_names_parse_and_bad_ones_are_refused() {
        assert_eq!("wgs84".parse::<Crs>(), Ok(Crs::Wgs84));
        assert_eq!("EPSG:32633".parse::<Crs>(), Ok(Crs::Utm { zone: 33, north: true }));
        assert_eq!("utm:19s".parse::<Crs>(), Ok(Crs::Utm { zone: 19, north: false }));
        assert_eq!("local".parse::<Crs>(), Ok(Crs::Local));
        for bad in ["utm:61n", "utm:33x", "epsg:3857", "mercator"] {
            assert!(bad.parse::<Crs>().is_err(), "{bad}");
        }
    }

    #[test]
    fn a_utm_world_file_puts_the_image_where_the_utm_inverse_says() {
        // 0.5 m pixels, upper-left pixel centre at easting 465000.25, northing 5428000.75 (zone 32 N)
        let dir = tempfile::tempdir().unwrap();
        let img = dir.path().join("ortho.png");
        std::fs::write(img.with_extension("pgw"), "0.5\n0\n0\n-0.5\n465000.25\n5428000.75\n").unwrap();
        let (g, src) =
            georef_of_image(&img, 2000, 1000, Some(Crs::Utm { zone: 32, north: true }), None).unwrap().unwrap();
        assert_eq!(src, img.with_extension("pgw"));
        assert_eq!(g.pixels.metres_per_px, 0.5);
        // the upper-left pixel's centre: 0.25 m in, 0.25 m down from the top of a 500 m tall image
        assert_eq!(g.pixels.origin, [0.25, 499.75]);
        let [lat, lon] = g.frame.to_latlon(0.25, 499.75).unwrap();
        let (elat, elon) = utm::wsg84_utm_to_lat_lon(465000.25, 5428000.75, 32, 'N').unwrap();
        assert!((lat - elat).abs() < 1e-9 && (lon - elon).abs() < 1e-9);
        let back = g.frame.from_latlon(lat, lon).unwrap();
        assert!((back[0] - 0.25).abs() < 1e-3 && (back[1] - 499.75).abs() < 1e-3, "{back:?}");
        // without a CRS, rotated, or with non-square pixels: refused, naming what to do
        assert!(georef_of_image(&img, 2000, 1000, None, None).is_err());
        std::fs::write(img.with_extension("pgw"), "0.5\n0.1\n0\n-0.5\n465000\n5428000\n").unwrap();
        assert!(georef_of_image(&img, 20, 10, Some(Crs::Utm { zone: 32, north: true }), None).is_err());
        std::fs::write(img.with_extension("pgw"), "0.5\n0\n0\n-0.7\n465000\n5428000\n").unwrap();
        assert!(georef_of_image(&img, 20, 10, Some(Crs::Utm { zone: 32, north: true }), None).is_err());
        std::fs::write(img.with_extension("pgw"), "0.5\n0\n0\n").unwrap();
        assert!(georef_of_image(&img, 20, 10, Some(Crs::Utm { zone: 32, north: true }), None).is_err());
        // a local world file needs the latitude/longitude of its (0, 0)
        std::fs::write(img.with_extension("pgw"), "1\n0\n0\n-1\n0.5\n99.5\n").unwrap();
        assert!(georef_of_image(&img, 100, 100, Some(Crs::Local), None).is_err());
        let (g, _) = georef_of_image(&img, 100, 100, Some(Crs::Local), Some([10.0, 20.0])).unwrap().unwrap();
        assert_eq!((g.pixels.metres_per_px, g.pixels.origin), (1.0, [0.5, 99.5]));
        let [lat, lon] = g.frame.to_latlon(0.0, 0.0).unwrap();
        assert!((lat - 10.0).abs() < 1e-12 && (lon - 20.0).abs() < 1e-12);
    }

    #[test]
    fn a_geotiff_in_wgs84_is_read_from_its_tags() {
        use tiff::encoder::{colortype, TiffEncoder};
        use tiff::tags::Tag;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ortho.tif");
        let (w, h) = (64u32, 48u32);
        // 1e-5 degree pixels at the equator: about 1.11 m both ways
        {
            let f = std::fs::File::create(&path).unwrap();
            let mut enc = TiffEncoder::new(f).unwrap();
            let mut img = enc.new_image::<colortype::RGB8>(w, h).unwrap();
            img.encoder().write_tag(Tag::ModelPixelScaleTag, &[1e-5f64, 1e-5, 0.0][..]).unwrap();
            img.encoder().write_tag(Tag::ModelTiepointTag, &[0f64, 0.0, 0.0, 30.0, 0.001, 0.0][..]).unwrap();
            let keys: [u16; 16] = [1, 1, 0, 3, 1024, 0, 1, 2, 1025, 0, 1, 1, 2048, 0, 1, 4326];
            img.encoder().write_tag(Tag::GeoKeyDirectoryTag, &keys[..]).unwrap();
            img.write_data(&vec![128u8; (w * h * 3) as usize]).unwrap();
        }
        let (g, _) = georef_of_image(&path, w as usize, h as usize, None, None).unwrap().unwrap();
        assert!((g.pixels.metres_per_px - 1.11).abs() < 0.01, "{}", g.pixels.metres_per_px);
        // the image's upper-left corner is the tie point (lat 0.001, lon 30), within the
        // error of square pixels of the mean size (0.7 % here: 1.1132 x 1.1057 m)
        let top_left = [0.0, g.pixels.metres_per_px * h as f64];
        let [lat, lon] = g.frame.to_latlon(top_left[0], top_left[1]).unwrap();
        assert!((lat - 0.001).abs() < 0.01 * 0.001 && (lon - 30.0).abs() < 1e-9, "{lat} {lon}");
        let [lat, lon] = g.frame.to_latlon(0.0, 0.0).unwrap();
        assert!((lat - (0.001 - 48e-5)).abs() < 1e-9 && (lon - 30.0).abs() < 1e-9, "lower-left corner {lat} {lon}");
        // and image crate reads the pixels of the same file
        assert_eq!(crate::io::image::read_rgb(&path).unwrap().dimensions(), (w, h));
    }
}
