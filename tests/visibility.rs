//! GPU visibility kernels against the f64 CPU twin, the twin's gradient against central
//! finite differences, and edge cases.

mod common;

use common::{assert_close, gpu};
use diffippo_gpu::belief::BeliefMap;
use diffippo_gpu::gpu::GpuContext;
use diffippo_gpu::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use diffippo_gpu::reference::visibility as twin;
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn fresh_seed() -> u64 {
    // Fresh inputs every run; the seed is printed so a failure can be replayed.
    let s = std::env::var("DIFFIPPO_TEST_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos() as u64
        });
    eprintln!("DIFFIPPO_TEST_SEED={s}");
    s
}

fn random_belief(rng: &mut ChaCha8Rng, h: usize, w: usize, removed: f64) -> BeliefMap {
    let data = (0..h * w)
        .map(|_| {
            if rng.random_bool(removed) {
                f32::NAN
            } else {
                rng.random_range(0.0f32..1.0)
            }
        })
        .collect();
    BeliefMap {
        height: h,
        width: w,
        data,
    }
}

fn random_trajs(
    rng: &mut ChaCha8Rng,
    h: usize,
    w: usize,
    k: usize,
    t: usize,
    margin: f64,
) -> Vec<Vec<Pose>> {
    (0..k)
        .map(|_| {
            (0..t)
                .map(|_| {
                    Pose::new(
                        rng.random_range(-margin..w as f64 + margin),
                        rng.random_range(-margin..h as f64 + margin),
                        rng.random_range(-4.0..4.0),
                    )
                })
                .collect()
        })
        .collect()
}

struct Gpu {
    ctx: GpuContext,
    kernels: VisibilityKernels,
}

fn setup() -> Option<Gpu> {
    let ctx = gpu()?;
    let kernels = VisibilityKernels::new(&ctx).expect("kernels build");
    Some(Gpu { ctx, kernels })
}

/// Runs the GPU with every output, compares with the twin. Returns the number of bands used.
fn compare(
    g: &Gpu,
    belief: &BeliefMap,
    trajs: &[Vec<Pose>],
    sensor: Sensor,
    limit: Option<u64>,
) -> usize {
    let lengths: Vec<usize> = trajs.iter().map(|t| t.len()).collect();
    let plan =
        VisibilityPlan::new(&g.ctx, &g.kernels, belief, &lengths, sensor, limit).expect("plan");
    let flat: Vec<Pose> = trajs.iter().flatten().copied().collect();
    plan.set_poses(&g.ctx, &flat).unwrap();
    let out = plan
        .execute(
            &g.ctx,
            &g.kernels,
            VisRequest {
                gradient: true,
                union_map: true,
                traj_maps: true,
            },
        )
        .expect("execute");
    let f = twin::forward(belief, trajs, &sensor);
    let grad_ref = twin::gradient(belief, trajs, &sensor, &f);
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    assert_close("V_b maps", &f64s(&out.traj_maps), &f.traj_maps, 1e-4, 1e-4);
    assert_close(
        "V_union map",
        &f64s(&out.union_map),
        &f.union_map(),
        1e-4,
        1e-4,
    );
    let s = out.sums.unwrap();
    let mut got = vec![s.union_bv, s.union_v, s.belief];
    let mut want = vec![f.sums.union_bv, f.sums.union_v, f.sums.belief];
    for (a, b) in s.per_traj.iter().zip(&f.sums.per_traj) {
        got.extend([a.0, a.1]);
        want.extend([b.0, b.1]);
    }
    assert_close("sums", &got, &want, 1e-3, 1e-4);
    assert_close("J", &[s.objective()], &[f.objective()], 1e-5, 1e-4);
    // Gradients: rtol 1e-3, atol 1e-3 of the largest reference component (the raw values
    // scale with 1 / sum B, so an absolute 1e-3 would accept anything).
    let gref: Vec<f64> = grad_ref.iter().flatten().copied().collect();
    let ggot: Vec<f64> = out
        .grad
        .iter()
        .flat_map(|g| g.iter().map(|&v| v as f64))
        .collect();
    let scale = gref.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(ggot.iter().all(|v| v.is_finite()), "non-finite gradient");
    assert_close("gradient", &ggot, &gref, 1e-3 * scale, 1e-3);
    plan.n_bands()
}

#[test]
fn gpu_matches_twin_on_random_inputs() {
    let Some(g) = setup() else { return };
    let mut rng = ChaCha8Rng::seed_from_u64(fresh_seed());
    for &(h, w, k, t) in &[
        (64usize, 80usize, 3usize, 20usize),
        (37, 53, 2, 9),
        (128, 128, 5, 40),
    ] {
        let belief = random_belief(&mut rng, h, w, 0.1);
        let trajs = random_trajs(&mut rng, h, w, k, t, 10.0);
        compare(&g, &belief, &trajs, Sensor::default(), None);
    }
}
