//! CLIP's module tree as Hugging Face's CLIPModel names it, built once from the
//! configuration: the weight loader's list of tensors and the GPU towers both read their
//! names here.

use super::ClipConfig;

/// One encoder layer (`{tower}.encoder.layers.{l}`).
pub struct LayerPaths {
    pub path: String,
    pub layer_norm1: String,
    pub q_proj: String,
    pub k_proj: String,
    pub v_proj: String,
    /// q, k and v stacked, as the GPU towers upload them (not in the checkpoint).
    pub qkv_proj: String,
    pub out_proj: String,
    pub layer_norm2: String,
    pub fc1: String,
    pub fc2: String,
}

impl LayerPaths {
    fn new(tower: &str, l: usize) -> Self {
        let path = format!("{tower}.encoder.layers.{l}");
        let at = |m: &str| format!("{path}.{m}");
        LayerPaths {
            layer_norm1: at("layer_norm1"),
            q_proj: at("self_attn.q_proj"),
            k_proj: at("self_attn.k_proj"),
            v_proj: at("self_attn.v_proj"),
            qkv_proj: at("self_attn.qkv_proj"),
            out_proj: at("self_attn.out_proj"),
            layer_norm2: at("layer_norm2"),
            fc1: at("mlp.fc1"),
            fc2: at("mlp.fc2"),
            path,
        }
    }
}

/// One tower (`text_model` or `vision_model`) and its projection.
pub struct TowerPaths {
    pub path: &'static str,
    /// The token embedding table (text) or the class embedding (vision).
    pub table: String,
    pub position_embedding: String,
    pub layers: Vec<LayerPaths>,
    /// `final_layer_norm` (text) or `post_layernorm` (vision).
    pub final_norm: String,
    pub projection: &'static str,
}

impl TowerPaths {
    fn new(path: &'static str, table: &str, layers: usize, final_norm: &str, projection: &'static str) -> Self {
        TowerPaths {
            path,
            table: format!("{path}.embeddings.{table}"),
            position_embedding: format!("{path}.embeddings.position_embedding.weight"),
            layers: (0..layers).map(|l| LayerPaths::new(path, l)).collect(),
            final_norm: format!("{path}.{final_norm}"),
            projection,
        }
    }
}

/// The whole model.
pub struct ClipPaths {
    pub text: TowerPaths,
    pub vision: TowerPaths,
    pub patch_embedding: &'static str,
    pub pre_layrnorm: &'static str,
    pub logit_scale: &'static str,
}

impl ClipPaths {
    pub fn new(cfg: &ClipConfig) -> Self {
        let (t, v) = (&cfg.text_config, &cfg.vision_config);
        ClipPaths {
            text: TowerPaths::new(
                "text_model",
                "token_embedding.weight",
                t.num_hidden_layers,
                "final_layer_norm",
                "text_projection",
            ),
            vision: TowerPaths::new(
                "vision_model",
                "class_embedding",
                v.num_hidden_layers,
                "post_layernorm",
                "visual_projection",
            ),
            patch_embedding: "vision_model.embeddings.patch_embedding.weight",
            pre_layrnorm: "vision_model.pre_layrnorm",
            logit_scale: "logit_scale",
        }
    }

    /// Every tensor of the checkpoint with its shape.
    pub fn tensors(&self, cfg: &ClipConfig) -> Vec<(String, Vec<usize>)> {
        let (t, v) = (&cfg.text_config, &cfg.vision_config);
        let norm = |p: &str, d: usize| [(format!("{p}.weight"), vec![d]), (format!("{p}.bias"), vec![d])];
        let mut out = vec![
            (self.text.table.clone(), vec![t.vocab_size, t.hidden_size]),
            (self.text.position_embedding.clone(), vec![t.max_position_embeddings, t.hidden_size]),
        ];
        out.extend(norm(&self.text.final_norm, t.hidden_size));
        out.push((self.vision.table.clone(), vec![v.hidden_size]));
        out.push((self.patch_embedding.into(), vec![v.hidden_size, v.num_channels, v.patch_size, v.patch_size]));
        out.push((self.vision.position_embedding.clone(), vec![cfg.num_patches() + 1, v.hidden_size]));
        out.extend(norm(self.pre_layrnorm, v.hidden_size));
        out.extend(norm(&self.vision.final_norm, v.hidden_size));
        out.push((format!("{}.weight", self.vision.projection), vec![cfg.projection_dim, v.hidden_size]));
        out.push((format!("{}.weight", self.text.projection), vec![cfg.projection_dim, t.hidden_size]));
        out.push((self.logit_scale.into(), vec![]));
        for (tower, d, f) in
            [(&self.text, t.hidden_size, t.intermediate_size), (&self.vision, v.hidden_size, v.intermediate_size)]
        {
            for l in &tower.layers {
                for proj in [&l.q_proj, &l.k_proj, &l.v_proj, &l.out_proj] {
                    out.push((format!("{proj}.weight"), vec![d, d]));
                    out.push((format!("{proj}.bias"), vec![d]));
                }
                out.extend(norm(&l.layer_norm1, d));
                out.extend(norm(&l.layer_norm2, d));
                out.push((format!("{}.weight", l.fc1), vec![f, d]));
                out.push((format!("{}.bias", l.fc1), vec![f]));
                out.push((format!("{}.weight", l.fc2), vec![d, f]));
                out.push((format!("{}.bias", l.fc2), vec![d]));
            }
        }
        out
    }
}
