//! Shared helpers for the integration tests.
#![allow(dead_code)]

use diffippo_gpu::gpu::{Engine, GpuContext};

/// The GPU context for tests: lavapipe or better. Without an adapter the test is skipped
/// locally, but fails under CI=true (a missing adapter must never pass CI silently).
pub fn gpu() -> Option<GpuContext> {
    match GpuContext::new(None) {
        Ok(c) => Some(c),
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") {
                panic!("CI=true but no GPU adapter: {e}");
            }
            eprintln!("skipping GPU test: {e}");
            None
        }
    }
}

/// The engine on [`gpu`]'s context.
pub fn engine() -> Option<Engine> {
    gpu().map(Engine::from_context)
}

/// Asserts |got - want| <= atol + rtol |want| everywhere, listing the first mismatches.
pub fn assert_close(what: &str, got: &[f64], want: &[f64], atol: f64, rtol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: lengths differ");
    let mut bad = Vec::new();
    let mut worst = 0.0f64;
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let err = (g - w).abs();
        let tol = atol + rtol * w.abs();
        #[allow(clippy::neg_cmp_op_on_partial_ord)] // NaN must fail too
        if !(err <= tol) {
            bad.push((i, g, w, err));
        }
        if err.is_finite() {
            worst = worst.max(err / tol);
        }
    }
    if !bad.is_empty() {
        let first: Vec<String> =
            bad.iter().take(8).map(|(i, g, w, e)| format!("[{i}] got {g:.7e} want {w:.7e} err {e:.2e}")).collect();
        panic!(
            "{what}: {} of {} values outside atol {atol:e} + rtol {rtol:e}:\n  {}",
            bad.len(),
            got.len(),
            first.join("\n  ")
        );
    }
    eprintln!("{what}: {} values ok, worst err/tol = {worst:.3}", got.len());
}
