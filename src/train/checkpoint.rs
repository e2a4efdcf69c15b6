//! Training checkpoints: one safetensors file holding the parameters, their EMA and AdamW's
//! moments (f32, named `param.`, `ema.`, `adam_m.`, `adam_v.` + the module path), with the
//! network config, the training settings, the step, the normalisers and the run's history in
//! the metadata. Written atomically, so a kill leaves the previous checkpoint whole.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Tensor};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde::{de::DeserializeOwned, Serialize};

use super::{Normalisers, TrainOpts, Trainer};
use crate::error::{Error, Result};
use crate::io::atomic_write;
use crate::model::unet::UnetConfig;

const KIND: &str = "diffippo-gpu training checkpoint";

fn host(t: &Tensor) -> Result<(Vec<usize>, Vec<u8>)> {
    let v: Vec<f32> = t
        .flatten_all()
        .and_then(|x| x.to_dtype(DType::F32))
        .and_then(|x| x.to_vec1())
        .map_err(|e| Error::invalid("checkpoint", e.to_string()))?;
    Ok((t.dims().to_vec(), v.iter().flat_map(|x| x.to_le_bytes()).collect()))
}

pub fn json<T: Serialize>(v: &T) -> String {
    serde_json::to_string(v).expect("checkpoint metadata serialises")
}

/// Writes named f32 state tensors and string metadata to `path` as safetensors, atomically
/// (the one checkpoint writer of every trainer).
pub fn write_state(state: Vec<(String, Tensor)>, meta: HashMap<String, String>, path: &Path) -> Result<()> {
    let mut bufs = Vec::new();
    for (n, t) in state {
        bufs.push((n, host(&t)?));
    }
    let views: Vec<(String, TensorView)> = bufs
        .iter()
        .map(|(n, (s, b))| (n.clone(), TensorView::new(Dtype::F32, s.clone(), b).expect("sizes agree")))
        .collect();
    let bytes = safetensors::serialize(views, Some(meta))
        .map_err(|e| Error::invalid("checkpoint", format!("serialising: {e}")))?;
    atomic_write(path, |w| w.write_all(&bytes))
}

/// The metadata of checkpoint bytes of `file`, checked to be of `kind`.
pub fn read_meta(bytes: &[u8], file: &str, kind: &str) -> Result<HashMap<String, String>> {
    let (_, m) =
        SafeTensors::read_metadata(bytes).map_err(|e| Error::format(file, format!("not a safetensors file: {e}")))?;
    let meta = m.metadata().clone().unwrap_or_default();
    if meta.get("kind").map(String::as_str) != Some(kind) {
        return Err(Error::format(
            file,
            format!("not a training checkpoint of this kind ({kind}); weights are not resumable: pass the .ckpt a training run wrote"),
        ));
    }
    Ok(meta)
}

/// A function giving, by name, the tensor of checkpoint bytes `bytes` of `file` shaped as
/// `like`, on `dev` (for [`super::optim::Optimizer::restore`]).
pub fn tensor_source<'a>(
    bytes: &[u8],
    file: &'a str,
    dev: &'a candle_core::Device,
) -> Result<impl Fn(String, &Tensor) -> Result<Tensor> + 'a> {
    let tensors = crate::model::tensors::read_tensors(bytes, file)?;
    Ok(move |name: String, like: &Tensor| -> Result<Tensor> {
        let t = tensors.get(&name).ok_or_else(|| Error::format(file, format!("tensor {name} is missing")))?;
        if t.shape != like.dims() {
            return Err(Error::format(file, format!("tensor {name} has shape {:?}, not {:?}", t.shape, like.dims())));
        }
        Tensor::from_vec(t.data.clone(), t.shape.as_slice(), dev)
            .and_then(|x| x.to_dtype(like.dtype()))
            .map_err(|e| Error::format(file, e.to_string()))
    })
}

/// Writes `tr` and `extra` (a JSON value: the run's history and settings) to `path`.
pub fn save(tr: &Trainer, extra: &serde_json::Value, path: &Path) -> Result<()> {
    let meta: HashMap<String, String> = [
        ("kind".to_string(), KIND.to_string()),
        ("unet_config".into(), json(&tr.config)),
        ("train_opts".into(), json(&tr.opts)),
        ("step".into(), tr.step.to_string()),
        ("norm".into(), json(&tr.norm)),
        ("run".into(), extra.to_string()),
    ]
    .into();
    write_state(tr.opt.state_tensors(), meta, path)
}

/// What a checkpoint holds besides the tensors.
pub struct Header {
    pub config: UnetConfig,
    pub opts: TrainOpts,
    pub step: u64,
    pub norm: Normalisers,
    pub run: serde_json::Value,
}

pub fn field<T: DeserializeOwned>(meta: &HashMap<String, String>, key: &str, file: &str) -> Result<T> {
    let v = meta.get(key).ok_or_else(|| Error::format(file, format!("checkpoint metadata lacks {key:?}")))?;
    serde_json::from_str(v).map_err(|e| Error::format(file, format!("checkpoint metadata {key:?}: {e}")))
}

/// Reads the header of the checkpoint bytes `bytes` of `file`.
pub fn header(bytes: &[u8], file: &str) -> Result<Header> {
    let meta = read_meta(bytes, file, KIND)?;
    Ok(Header {
        config: field(&meta, "unet_config", file)?,
        opts: field(&meta, "train_opts", file)?,
        step: field(&meta, "step", file)?,
        norm: field(&meta, "norm", file)?,
        run: field(&meta, "run", file)?,
    })
}

/// Restores parameters, EMA, moments, step and normalisers from the checkpoint at `path`
/// into `tr` (built for the same config); returns the header.
pub fn load_into(tr: &mut Trainer, path: &Path) -> Result<Header> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let h = header(&bytes, &file)?;
    if h.config != tr.config {
        return Err(Error::format(&file, "the checkpoint is of another network config"));
    }
    let dev = tr.net.device().clone();
    let get = tensor_source(&bytes, &file, &dev)?;
    tr.opt.restore(get)?;
    tr.step = h.step;
    tr.norm = h.norm;
    tr.opts = h.opts.clone();
    Ok(h)
}
