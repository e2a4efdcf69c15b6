//! The belief map type: H x W non-negative weights in the grid frame (row 0 at the top), NaN for
//! cells removed by thresholding (they weigh 0). Read from `.npy` (2-D float32/float64) or
//! grayscale PNG (8/16 bit, scaled to [0, 1]); written as `.npy` (float32) or 8-bit PNG.

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::npy::{read_npy, write_npy_f32};

#[derive(Debug, Clone, PartialEq)]
pub struct BeliefMap {
    pub height: usize,
    pub width: usize,
    /// Row-major, `height * width`; NaN marks a removed cell.
    pub data: Vec<f32>,
}

impl BeliefMap {
    /// Checks shape and values; `source` names the file (or flag) in errors.
    pub fn new(height: usize, width: usize, data: Vec<f32>, source: &Path) -> Result<Self> {
        if height == 0 || width == 0 {
            return Err(Error::format(source, format!("belief map is empty ({height} x {width})")));
        }
        if height * width == 1 {
            return Err(Error::format(source, "belief map has a single cell; need at least 2"));
        }
        if data.len() != height * width {
            return Err(Error::format(source, format!("{} values for a {height} x {width} map", data.len())));
        }
        for (k, &v) in data.iter().enumerate() {
            if v.is_infinite() {
                return Err(Error::format(
                    source,
                    format!("infinite value at row {}, column {}", k / width, k % width),
                ));
            }
            if v < 0.0 {
                return Err(Error::format(
                    source,
                    format!("negative value {v} at row {}, column {}", k / width, k % width),
                ));
            }
        }
        Ok(BeliefMap { height, width, data })
    }

    /// Reads `.npy` or `.png` by extension.
    pub fn load(path: &Path) -> Result<Self> {
        match format_of(path)? {
            Format::Npy => Self::load_npy(path),
            Format::Png => Self::load_png(path),
        }
    }

    fn load_npy(path: &Path) -> Result<Self> {
        let (shape, data) = read_npy(path, "belief")?;
        if shape.len() != 2 {
            return Err(Error::format(path, format!("belief must be a 2-D array, found shape {shape:?}")));
        }
        Self::new(shape[0], shape[1], data, path)
    }

    fn load_png(path: &Path) -> Result<Self> {
        let img = crate::io::image::decode(path)?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        let data: Vec<f32> = match img {
            image::DynamicImage::ImageLuma8(b) => b.into_raw().into_iter().map(|v| v as f32 / 255.0).collect(),
            image::DynamicImage::ImageLuma16(b) => b.into_raw().into_iter().map(|v| v as f32 / 65535.0).collect(),
            other => {
                return Err(Error::format(
                    path,
                    format!(
                        "belief PNG must be 8- or 16-bit grayscale, found {:?}; convert it to gray first \
                         (an RGB aerial image goes to `--image`, not `--belief`)",
                        other.color()
                    ),
                ))
            }
        };
        Self::new(h, w, data, path)
    }

    /// Cell weights for the metric: NaN (removed) becomes 0.
    pub fn weights(&self) -> Vec<f32> {
        self.data.iter().map(|&v| if v.is_nan() { 0.0 } else { v }).collect()
    }

    pub fn total(&self) -> f64 {
        self.data.iter().filter(|v| !v.is_nan()).map(|&v| v as f64).sum()
    }

    /// Writes `.npy` or `.png` by extension.
    pub fn save(&self, path: &Path) -> Result<()> {
        match format_of(path)? {
            Format::Npy => self.save_npy(path),
            Format::Png => self.save_png(path),
        }
    }

    pub fn save_npy(&self, path: &Path) -> Result<()> {
        write_npy_f32(path, &[self.height as u64, self.width as u64], &self.data)
    }

    /// 8-bit gray, value * 255 clamped; removed cells are written as 0.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        let px: Vec<u8> =
            self.data.iter().map(|&v| if v.is_nan() { 0 } else { (v.clamp(0.0, 1.0) * 255.0).round() as u8 }).collect();
        let img = image::GrayImage::from_raw(self.width as u32, self.height as u32, px)
            .ok_or_else(|| Error::invalid(path.display().to_string(), "bad image size"))?;
        crate::io::image::save_png(&image::DynamicImage::ImageLuma8(img), path)
    }
}

enum Format {
    Npy,
    Png,
}

fn format_of(path: &Path) -> Result<Format> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    match ext.as_str() {
        "npy" => Ok(Format::Npy),
        "png" => Ok(Format::Png),
        _ => Err(Error::format(path, "unknown belief format: expected a .npy or .png file")),
    }
}

/// Min-max normalisation to [0, 1] (all equal: zeros); NaN stays NaN.
pub fn normalise(v: &mut [f64]) {
    let (lo, hi) =
        v.iter().filter(|x| x.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
    for x in v.iter_mut().filter(|x| x.is_finite()) {
        *x = if hi > lo { (*x - lo) / (hi - lo) } else { 0.0 };
    }
}

// ---- grid filters, shared by the belief pipeline and the network's inputs ----

/// The size a map of h x w takes when its longer side is brought down to `side` (unchanged
/// when already no longer, or when `side` is 0).
pub fn reduced_dims(h: usize, w: usize, side: usize) -> (usize, usize) {
    let long = h.max(w);
    if side == 0 || side >= long {
        return (h, w);
    }
    ((h * side).div_ceil(long).max(1), (w * side).div_ceil(long).max(1))
}

/// `weights` (row-major h x w) box-filtered to `oh` x `ow` (each output cell the mean of the
/// input cells it covers); unchanged where the sizes agree.
pub fn box_filter(weights: &[f32], h: usize, w: usize, oh: usize, ow: usize) -> Vec<f32> {
    if (oh, ow) == (h, w) {
        return weights.to_vec();
    }
    let mut out = vec![0f32; oh * ow];
    for (i, row) in out.chunks_mut(ow).enumerate() {
        let (y0, y1) = (i * h / oh, ((i + 1) * h / oh).max(i * h / oh + 1));
        for (j, o) in row.iter_mut().enumerate() {
            let (x0, x1) = (j * w / ow, ((j + 1) * w / ow).max(j * w / ow + 1));
            let mut s = 0f64;
            for y in y0..y1 {
                s += weights[y * w + x0..y * w + x1].iter().map(|&v| v as f64).sum::<f64>();
            }
            *o = (s / ((y1 - y0) * (x1 - x0)) as f64) as f32;
        }
    }
    out
}

/// What a blur does with the taps that fall beyond the map's edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge {
    /// They read the nearest edge cell.
    Clamp,
    /// They are left out and the others renormalised, so that borders are not darkened.
    Drop,
}

/// One axis (`along_x`, else along y) of a Gaussian blur of width `sigma` cells, taps to
/// 3 sigma, of a row-major h x w map.
pub fn gaussian_blur_axis(src: &[f64], h: usize, w: usize, sigma: f64, along_x: bool, edge: Edge) -> Vec<f64> {
    let r = (3.0 * sigma).ceil() as isize;
    let taps: Vec<f64> = (-r..=r).map(|d| (-0.5 * (d as f64 / sigma).powi(2)).exp()).collect();
    let mut out = vec![0f64; h * w];
    for y in 0..h {
        for x in 0..w {
            let (mut s, mut n) = (0f64, 0f64);
            for (tap, d) in taps.iter().zip(-r..=r) {
                let (mut yy, mut xx) =
                    if along_x { (y as isize, x as isize + d) } else { (y as isize + d, x as isize) };
                let inside = yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w;
                match edge {
                    Edge::Drop if !inside => continue,
                    _ => (yy, xx) = (yy.clamp(0, h as isize - 1), xx.clamp(0, w as isize - 1)),
                }
                s += tap * src[yy as usize * w + xx as usize];
                n += tap;
            }
            out[y * w + x] = s / n;
        }
    }
    out
}

/// A separable Gaussian blur of width `sigma` cells (taps to 3 sigma) of a row-major h x w
/// map; `sigma` <= 0 leaves it as it is.
pub fn gaussian_blur(src: &[f64], h: usize, w: usize, sigma: f64, edge: Edge) -> Vec<f64> {
    if sigma <= 0.0 {
        return src.to_vec();
    }
    gaussian_blur_axis(&gaussian_blur_axis(src, h, w, sigma, true, edge), h, w, sigma, false, edge)
}
