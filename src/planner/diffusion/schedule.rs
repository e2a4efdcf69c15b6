//! The authors' noise schedule (DDPM, "scaled_linear" betas, epsilon prediction, x0 clipped
//! to [-1, 1]) and the per-step coefficients of the DDPM ancestral and DDIM samplers.

/// Which sampler walks the schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampler {
    /// Ancestral sampling over every training step.
    Ddpm,
    /// DDIM over `steps` evenly spaced ("leading") steps with stochasticity `eta`.
    Ddim { steps: usize, eta: f64 },
}

/// One reverse step: from x_t at training step `t` to x_prev, as
/// x0 = clip((x_t - sqrt(1 - abar_t) eps) / sqrt(abar_t)), eps_hat = (x_t - sqrt(abar_t) x0) /
/// sqrt(1 - abar_t), x_prev = a x0 + c x_t + d eps_hat + sigma z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoefs {
    pub t: usize,
    pub sqrt_abar: f64,
    pub sqrt_one_minus_abar: f64,
    pub a: f64,
    pub c: f64,
    pub d: f64,
    pub sigma: f64,
    /// DDPM posterior variance beta_t (1 - abar_{t-1}) / (1 - abar_t) at t: the weight of the
    /// guidance gradient (Diffuser's `scale_grad_by_std`), whatever the sampler.
    pub var: f64,
}

#[derive(Debug, Clone)]
pub struct Schedule {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
}

impl Schedule {
    /// betas = linspace(sqrt(1e-7), sqrt(0.02), n)^2 (the authors').
    pub fn scaled_linear(n: usize) -> Self {
        Self::scaled_linear_to(n, 0.02)
    }

    /// The schedule a network was trained with (its `n_timesteps` and `beta_end`).
    pub fn of(cfg: &crate::model::unet::UnetConfig) -> Self {
        Self::scaled_linear_to(cfg.n_timesteps, cfg.beta_end)
    }

    /// betas = linspace(sqrt(1e-7), sqrt(beta_end), n)^2.
    pub fn scaled_linear_to(n: usize, beta_end: f64) -> Self {
        let (a, b) = (1e-7f64.sqrt(), beta_end.sqrt());
        let betas: Vec<f64> = (0..n)
            .map(|i| {
                let s = if n == 1 { a } else { a + (b - a) * i as f64 / (n - 1) as f64 };
                s * s
            })
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Schedule { betas, alphas_cumprod }
    }

    pub fn len(&self) -> usize {
        self.betas.len()
    }

    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// The reverse steps of `sampler`, first (noisiest) first.
    pub fn steps(&self, sampler: Sampler) -> Vec<StepCoefs> {
        let n = self.len();
        let ab = &self.alphas_cumprod;
        match sampler {
            Sampler::Ddpm => (0..n)
                .rev()
                .map(|t| {
                    let abar_prev = if t == 0 { 1.0 } else { ab[t - 1] };
                    let beta = self.betas[t];
                    let var = beta * (1.0 - abar_prev) / (1.0 - ab[t]);
                    StepCoefs {
                        t,
                        sqrt_abar: ab[t].sqrt(),
                        sqrt_one_minus_abar: (1.0 - ab[t]).sqrt(),
                        a: beta * abar_prev.sqrt() / (1.0 - ab[t]),
                        c: (1.0 - abar_prev) * (1.0 - beta).sqrt() / (1.0 - ab[t]),
                        d: 0.0,
                        sigma: if t == 0 { 0.0 } else { var.max(1e-20).sqrt() },
                        var,
                    }
                })
                .collect(),
            Sampler::Ddim { steps, eta } => {
                let steps = steps.clamp(1, n);
                let ratio = n / steps;
                (0..steps)
                    .rev()
                    .map(|i| {
                        let t = i * ratio;
                        let abar_prev = if i == 0 { 1.0 } else { ab[t - ratio] };
                        let var = (1.0 - abar_prev) / (1.0 - ab[t]) * (1.0 - ab[t] / abar_prev);
                        let sigma = eta * var.max(0.0).sqrt();
                        let ab_prev1 = if t == 0 { 1.0 } else { ab[t - 1] };
                        let post_var = self.betas[t] * (1.0 - ab_prev1) / (1.0 - ab[t]);
                        StepCoefs {
                            t,
                            sqrt_abar: ab[t].sqrt(),
                            sqrt_one_minus_abar: (1.0 - ab[t]).sqrt(),
                            a: abar_prev.sqrt(),
                            c: 0.0,
                            d: (1.0 - abar_prev - sigma * sigma).max(0.0).sqrt(),
                            sigma,
                            var: post_var,
                        }
                    })
                    .collect()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_matches_the_scaled_linear_formula() {
        let s = Schedule::scaled_linear(150);
        assert!((s.betas[0] - 1e-7).abs() < 1e-15);
        assert!((s.betas[149] - 0.02).abs() < 1e-12);
        let prod: f64 = s.betas.iter().map(|b| 1.0 - b).product();
        assert!((s.alphas_cumprod[149] - prod).abs() < 1e-12);
    }

    #[test]
    fn a_network_carries_its_schedule() {
        use crate::model::unet::UnetConfig;
        // the authors' 150 steps end at abar 0.36: the noisiest training sample is still
        // 0.60 x0 + 0.80 eps, while sampling starts from pure noise
        let authors = Schedule::of(&UnetConfig::default());
        assert_eq!(authors.betas, Schedule::scaled_linear(150).betas);
        assert!((authors.alphas_cumprod[149] - 0.3636).abs() < 1e-3, "{}", authors.alphas_cumprod[149]);
        let cfg = UnetConfig { beta_end: 0.1, n_timesteps: 150, ..UnetConfig::small() };
        let s = Schedule::of(&cfg);
        assert!((s.betas[149] - 0.1).abs() < 1e-12 && (s.betas[0] - 1e-7).abs() < 1e-15);
        assert!(s.alphas_cumprod[149] < 0.01, "{}", s.alphas_cumprod[149]);
        // the key travels in the weights' metadata; a file without it is the authors'
        let back = UnetConfig::from_metadata(&cfg.to_metadata(), "w").unwrap();
        assert_eq!(back.beta_end, 0.1);
        let mut meta = cfg.to_metadata();
        meta.remove("beta_end");
        assert_eq!(UnetConfig::from_metadata(&meta, "w").unwrap().beta_end, 0.02);
        meta.insert("beta_end".into(), "1.5".into());
        let err = UnetConfig::from_metadata(&meta, "w.safetensors").unwrap_err().to_string();
        assert!(err.contains("beta_end") && err.contains("w.safetensors"), "{err}");
    }

    #[test]
    fn ddpm_posterior_reproduces_x0_when_noise_free() {
        // q(x_{t-1} | x_t, x0) has mean a x0 + c x_t; for x_t = sqrt(abar_t) x0 (no noise)
        // it must be the marginal mean sqrt(abar_{t-1}) x0.
        let s = Schedule::scaled_linear(150);
        for st in s.steps(Sampler::Ddpm) {
            let abar_prev = if st.t == 0 { 1.0 } else { s.alphas_cumprod[st.t - 1] };
            // E[x_prev] for x_t = sqrt(abar) x0 (eps = 0): a x0 + c sqrt(abar) x0 = sqrt(abar_prev) x0
            let lhs = st.a + st.c * st.sqrt_abar;
            assert!((lhs - abar_prev.sqrt()).abs() < 1e-9, "step {}: {lhs} vs {}", st.t, abar_prev.sqrt());
        }
    }

    #[test]
    fn ddim_deterministic_steps_land_on_the_previous_marginal() {
        let s = Schedule::scaled_linear(150);
        let st = s.steps(Sampler::Ddim { steps: 25, eta: 0.0 });
        assert_eq!(st.len(), 25);
        assert_eq!(st[0].t, 144);
        assert_eq!(st[24].t, 0);
        for w in st.windows(2) {
            let abar_prev = s.alphas_cumprod[w[1].t];
            assert!((w[0].a * w[0].a + w[0].d * w[0].d - 1.0).abs() < 1e-9);
            assert!((w[0].a - abar_prev.sqrt()).abs() < 1e-12);
            assert_eq!(w[0].sigma, 0.0);
        }
    }
}
