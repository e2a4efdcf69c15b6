//! `.npy` arrays: float32/float64 in, float32 out (atomically).

use std::path::Path;

use super::atomic_write;
use crate::error::{Error, Result};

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
