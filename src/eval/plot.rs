//! Plots of benchmark reports and training runs, drawn with `plotters`: labelled axes with
//! nice ticks (integer ticks where x counts drones), a legend, optional error bars, in PNG
//! (anti-aliased text from the embedded DejaVu Sans) or SVG, at any `scale`.

use std::path::Path;
use std::sync::Once;

use image::RgbImage;
use plotters::prelude::*;

use crate::error::{Error, Result};
use crate::render::traj_colour;

use crate::render::FONT;
const FAMILY: &str = "sans-serif";

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // the embedded file is a valid TrueType font; a failure would only lose the text
        let _ = plotters::style::register_font(FAMILY, FontStyle::Normal, FONT);
    });
}

/// Output format of a figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum Format {
    Png,
    Svg,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
        }
    }
}

/// Which files a report's figures are written as.
#[derive(Debug, Clone)]
pub struct Figures {
    pub formats: Vec<Format>,
    pub scale: f64,
}

impl Default for Figures {
    fn default() -> Self {
        Figures { formats: vec![Format::Png, Format::Svg], scale: 1.0 }
    }
}

impl Figures {
    /// Writes `p` as `stem` with each format's extension.
    pub fn save(&self, p: &Plot, stem: &Path) -> Result<()> {
        for &f in &self.formats {
            save(p, stem, f, self.scale)?;
        }
        Ok(())
    }
}

/// One named series: points, and optionally an interval (low, high) of y per point.
#[derive(Debug, Clone)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub intervals: Option<Vec<(f64, f64)>>,
    /// Join the points in order.
    pub line: bool,
}

#[derive(Debug, Clone)]
pub struct Plot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// x takes integer values (team sizes): integer ticks only.
    pub integer_x: bool,
}

/// Base size of a figure at scale 1, px.
const SIZE: (u32, u32) = (720, 480);

fn padded(lo: f64, hi: f64, integer: bool) -> (f64, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (0.0, 1.0);
    }
    if integer {
        return (lo - 0.5, hi + 0.5);
    }
    if hi - lo < 1e-12 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = (hi - lo) * 0.05;
    (lo - pad, hi + pad)
}

fn ranges(p: &Plot) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in &p.series {
        for (i, &(x, y)) in s.points.iter().enumerate() {
            if !(x.is_finite() && y.is_finite()) {
                continue;
            }
            (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            if let Some((lo, hi)) = s.intervals.as_ref().and_then(|v| v.get(i)) {
                if lo.is_finite() && hi.is_finite() {
                    (y0, y1) = (y0.min(*lo), y1.max(*hi));
                }
            }
        }
    }
    (padded(x0, x1, p.integer_x), padded(y0, y1, false))
}

fn draw_on<DB: DrawingBackend>(root: DrawingArea<DB, plotters::coord::Shift>, p: &Plot, scale: f64) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| Error::invalid("plot", e.to_string());
    let px = |v: f64| (v * scale).round().max(1.0) as u32;
    let font = |size: f64| (FAMILY, size * scale).into_font();
    root.fill(&WHITE).map_err(err)?;
    let ((x0, x1), (y0, y1)) = ranges(p);
    let mut chart = ChartBuilder::on(&root)
        .caption(&p.title, font(20.0))
        .margin(px(12.0))
        .x_label_area_size(px(48.0))
        .y_label_area_size(px(64.0))
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(err)?;
    let n_int = if p.integer_x { ((x1 - x0).round() as usize).clamp(1, 12) } else { 8 };
    let integer = p.integer_x;
    chart
        .configure_mesh()
        .x_desc(p.x_label.as_str())
        .y_desc(p.y_label.as_str())
        .axis_desc_style(font(15.0))
        .label_style(font(13.0))
        .x_labels(n_int)
        .y_labels(8)
        .x_label_formatter(&|v| if integer { format!("{}", v.round() as i64) } else { tick(*v) })
        .y_label_formatter(&|v| tick(*v))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    for (n, s) in p.series.iter().enumerate() {
        let [r, g, b] = traj_colour(n);
        let c = RGBColor(r, g, b);
        let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(|q| q.0.is_finite() && q.1.is_finite()).collect();
        let stroke = px(2.0);
        let dot = px(3.5) as i32;
        if let Some(iv) = &s.intervals {
            let bars = s
                .points
                .iter()
                .zip(iv)
                .filter(|(q, i)| q.0.is_finite() && q.1.is_finite() && i.0.is_finite() && i.1.is_finite());
            chart
                .draw_series(
                    bars.map(|(q, i)| ErrorBar::new_vertical(q.0, i.0, q.1, i.1, c.stroke_width(stroke), px(8.0))),
                )
                .map_err(err)?;
        }
        let legend =
            move |(x, y): (i32, i32)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(stroke)).into_dyn();
        if s.line {
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), c.stroke_width(stroke)))
                .map_err(err)?
                .label(s.name.as_str())
                .legend(legend);
            chart.draw_series(pts.iter().map(|&q| Circle::new(q, dot, c.filled()))).map_err(err)?;
        } else {
            chart
                .draw_series(pts.iter().map(|&q| Circle::new(q, dot, c.filled())))
                .map_err(err)?
                .label(s.name.as_str())
                .legend(move |(x, y)| Circle::new((x + 10, y), dot, c.filled()).into_dyn());
        }
    }
    if p.series.iter().any(|s| !s.name.is_empty()) {
        chart
            .configure_series_labels()
            .label_font(font(13.0))
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(160, 160, 160))
            .position(legend_corner(p, (x0, x1), (y0, y1)))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// The corner of the plot area with the fewest points near it, for the legend.
fn legend_corner(p: &Plot, (x0, x1): (f64, f64), (y0, y1): (f64, f64)) -> SeriesLabelPosition {
    let mut count = [0usize; 4]; // upper right, upper left, lower right, lower left
    for s in &p.series {
        for &(x, y) in &s.points {
            let (u, v) = ((x - x0) / (x1 - x0), (y - y0) / (y1 - y0));
            let (right, left, up, down) = (u > 0.55, u < 0.45, v > 0.6, v < 0.4);
            count[0] += (right && up) as usize;
            count[1] += (left && up) as usize;
            count[2] += (right && down) as usize;
            count[3] += (left && down) as usize;
        }
    }
    let best = (0..4).min_by_key(|&i| count[i]).unwrap_or(0);
    [
        SeriesLabelPosition::UpperRight,
        SeriesLabelPosition::UpperLeft,
        SeriesLabelPosition::LowerRight,
        SeriesLabelPosition::LowerLeft,
    ][best]
        .clone()
}

/// A tick label: as few digits as the value needs.
fn tick(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if a >= 1000.0 || (a - a.round()).abs() < 1e-9 && a >= 1.0 {
        format!("{v:.0}")
    } else if a >= 10.0 {
        format!("{v:.1}")
    } else if a >= 0.01 {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        format!("{v:.1e}")
    }
}

/// The plot as an RGB image at `scale`.
pub fn image(p: &Plot, scale: f64) -> Result<RgbImage> {
    register_font();
    let (w, h) = ((SIZE.0 as f64 * scale).round() as u32, (SIZE.1 as f64 * scale).round() as u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw_on(root, p, scale)?;
    }
    RgbImage::from_raw(w, h, buf).ok_or_else(|| Error::invalid("plot", "buffer size"))
}

/// The plot as an SVG document at `scale`.
pub fn svg(p: &Plot, scale: f64) -> Result<String> {
    register_font();
    let (w, h) = ((SIZE.0 as f64 * scale).round() as u32, (SIZE.1 as f64 * scale).round() as u32);
    let mut s = String::new();
    {
        let root = SVGBackend::with_string(&mut s, (w, h)).into_drawing_area();
        draw_on(root, p, scale)?;
    }
    Ok(s)
}

/// Writes the plot to `path` (its extension replaced by the format's) atomically; returns
/// the path written.
pub fn save(p: &Plot, path: &Path, format: Format, scale: f64) -> Result<std::path::PathBuf> {
    if !(scale.is_finite() && (0.25..=8.0).contains(&scale)) {
        return Err(Error::invalid("scale", format!("{scale} is not in [0.25, 8]")));
    }
    let path = path.with_extension(format.extension());
    match format {
        Format::Png => crate::io::image::save_png(&image::DynamicImage::ImageRgb8(image(p, scale)?), &path)?,
        Format::Svg => {
            let s = svg(p, scale)?;
            crate::io::atomic_write(&path, |w| w.write_all(s.as_bytes()))?
        }
    }
    Ok(path)
}

/// Training curves (name, (step, value) points) as a PNG at `path`: one line each.
pub fn save_curves(title: &str, curves: Vec<(String, Vec<(f64, f64)>)>, path: &Path) -> Result<()> {
    let plot = Plot {
        title: title.into(),
        x_label: "optimiser step".into(),
        y_label: "value".into(),
        series: curves.into_iter().map(|(name, points)| Series { name, points, intervals: None, line: true }).collect(),
        integer_x: false,
    };
    save(&plot, path, Format::Png, 1.0).map(|_| ())
}

/// Mean and the normal 95 % confidence interval of the mean of `v` (the interval is the
/// mean itself for fewer than two values).
pub fn mean_ci(v: &[f64]) -> (f64, (f64, f64)) {
    let n = v.len() as f64;
    if v.is_empty() {
        return (f64::NAN, (f64::NAN, f64::NAN));
    }
    let m = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (m, (m, m));
    }
    let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let h = 1.96 * sd / n.sqrt();
    (m, (m - h, m + h))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot() -> Plot {
        Plot {
            title: "detection vs drones".into(),
            x_label: "drones".into(),
            y_label: "P_det".into(),
            series: vec![Series {
                name: "tigris".into(),
                points: vec![(1.0, 0.3), (3.0, 0.6), (5.0, 0.8)],
                intervals: Some(vec![(0.25, 0.35), (0.5, 0.7), (0.75, 0.85)]),
                line: true,
            }],
            integer_x: true,
        }
    }

    #[test]
    fn a_plot_has_its_labels_integer_ticks_and_scales() {
        let s = svg(&plot(), 1.0).unwrap();
        let text = |t: &str| s.contains(&format!("\n{t}\n</text>"));
        for want in ["detection vs drones", "drones", "P_det", "tigris", "1", "3", "5"] {
            assert!(text(want), "the SVG lacks the text {want}");
        }
        assert!(!text("1.5") && !text("2.5"), "a team-size axis has no half ticks");
        let a = image(&plot(), 1.0).unwrap();
        let b = image(&plot(), 2.0).unwrap();
        assert_eq!((a.width() * 2, a.height() * 2), (b.width(), b.height()));
        // anti-aliased text and lines: grey levels between black and white exist
        let greys = a.pixels().filter(|p| p.0[0] == p.0[1] && p.0[1] == p.0[2] && p.0[0] > 40 && p.0[0] < 215).count();
        assert!(greys > 50, "{greys} intermediate grey pixels");
        assert!(save(&plot(), Path::new("/tmp/x.png"), Format::Png, 100.0).is_err());
    }

    #[test]
    fn the_mean_interval_shrinks_with_more_values() {
        let (m, (lo, hi)) = mean_ci(&[1.0, 2.0, 3.0]);
        assert_eq!(m, 2.0);
        assert!((hi - m - 1.96 / 3f64.sqrt()).abs() < 1e-12 && (m - lo - (hi - m)).abs() < 1e-12);
        let (_, (lo2, hi2)) = mean_ci(&[1.0, 2.0, 3.0, 1.0, 2.0, 3.0, 1.0, 2.0, 3.0]);
        assert!(hi2 - lo2 < hi - lo);
    }
}
