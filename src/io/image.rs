//! Raster images: any format the `image` crate decodes in, PNG out (atomically).

use std::path::Path;

use image::{DynamicImage, RgbImage};

use super::atomic_write;
use crate::error::{Error, Result};

/// Opens and decodes the image at `path`, whatever its format.
pub fn decode(path: &Path) -> Result<DynamicImage> {
    image::ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?
        .decode()
        .map_err(|e| Error::format(path, format!("cannot decode image: {e}")))
}

/// An RGB image (alpha dropped, gray expanded).
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    Ok(decode(path)?.to_rgb8())
}

/// An RGB image resized (bilinear) to `width` x `height`, e.g. to lie under a belief map.
pub fn read_rgb_resized(path: &Path, width: usize, height: usize) -> Result<RgbImage> {
    let img = read_rgb(path)?;
    if img.width() as usize == width && img.height() as usize == height {
        return Ok(img);
    }
    Ok(image::imageops::resize(&img, width as u32, height as u32, image::imageops::FilterType::Triangle))
}

/// Writes any image as PNG atomically.
pub fn save_png(img: &DynamicImage, path: &Path) -> Result<()> {
    atomic_write(path, |w| {
        let mut buf = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut buf), image::ImageFormat::Png).map_err(std::io::Error::other)?;
        w.write_all(&buf)
    })
}
