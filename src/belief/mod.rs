//! Belief maps: H x W non-negative weights in the grid frame (row 0 at the top), NaN for
//! cells removed by thresholding (they weigh 0). Read from `.npy` (2-D float32/float64) or
//! grayscale PNG (8/16 bit, scaled to [0, 1]); written as `.npy` (float32) or 8-bit PNG.

pub mod clip;
pub mod dataset;
pub mod openvocab;
pub mod synthetic;

use std::path::Path;

use crate::error::{Error, Result};
use crate::export::atomic_write;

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
        let img = image::ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))?
            .decode()
            .map_err(|e| Error::format(path, format!("cannot decode PNG: {e}")))?;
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
        crate::render::save_png(&image::DynamicImage::ImageLuma8(img), path)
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

/// Reads a float32/float64 `.npy` of any shape as f32 in C order (Fortran-order files are
/// transposed). `what` names the array in errors.
pub fn read_npy(path: &Path, what: &str) -> Result<(Vec<usize>, Vec<f32>)> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let npy = npyz::NpyFile::new(&bytes[..]).map_err(|e| Error::format(path, format!("not a .npy file: {e}")))?;
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let fortran = npy.order() == npyz::Order::Fortran;
    let size = match npy.dtype() {
        npyz::DType::Plain(ts) if ts.type_char() == npyz::TypeChar::Float => ts.size_field(),
        other => {
            return Err(Error::format(
                path,
                format!("{what} dtype must be float32 or float64, found {}", other.descr()),
            ))
        }
    };
    let data: Vec<f32> = match size {
        4 => npy.into_vec::<f32>(),
        8 => npy.into_vec::<f64>().map(|v| v.into_iter().map(|x| x as f32).collect()),
        s => return Err(Error::format(path, format!("{what} dtype must be float32 or float64, found float{}", s * 8))),
    }
    .map_err(|e| Error::format(path, format!("reading array data: {e}")))?;
    let n: usize = shape.iter().product();
    if !fortran || shape.len() < 2 || data.len() != n {
        return Ok((shape, data));
    }
    // Fortran order: the first index varies fastest
    let mut c = vec![0.0; n];
    let mut idx = vec![0usize; shape.len()];
    for v in data {
        let mut off = 0;
        for (d, &i) in idx.iter().enumerate() {
            off = off * shape[d] + i;
        }
        c[off] = v;
        for d in 0..shape.len() {
            idx[d] += 1;
            if idx[d] < shape[d] {
                break;
            }
            idx[d] = 0;
        }
    }
    Ok((shape, c))
}

/// Writes a C-order float32 `.npy` atomically.
pub fn write_npy_f32(path: &Path, shape: &[u64], data: &[f32]) -> Result<()> {
    use npyz::WriterBuilder;
    atomic_write(path, |w| {
        let mut wr = npyz::WriteOptions::new().default_dtype().shape(shape).writer(w).begin_nd()?;
        wr.extend(data.iter().copied())?;
        wr.finish()
    })
}
