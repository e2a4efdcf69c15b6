//! The CPU twin and the GPU kernels against a golden made once by an independent numpy
//! transcription of the paper's equations (tests/golden/make_visibility_golden.py): no
//! range cut, product-form soft union, the paper's J, gradient by central differences.

mod common;

use common::assert_close;
use diffippo_gpu::kernels::visibility::{VisRequest, VisibilityKernels, VisibilityPlan};
use diffippo_gpu::map::BeliefMap;
use diffippo_gpu::reference::visibility as twin;
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::Pose;

struct Golden {
    belief: BeliefMap,
    trajs: Vec<Vec<Pose>>,
    sensor: Sensor,
    traj_maps: Vec<f64>,
    union_map: Vec<f64>,
    objective: f64,
    grad: Vec<f64>,
}

fn load() -> Golden {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/visibility_small.json");
    let j: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let f = |v: &serde_json::Value| v.as_f64().unwrap();
    let list = |v: &serde_json::Value| v.as_array().unwrap().iter().map(f).collect::<Vec<f64>>();
    let (h, w) = (j["height"].as_u64().unwrap() as usize, j["width"].as_u64().unwrap() as usize);
    let s = &j["sensor"];
    Golden {
        belief: BeliefMap { height: h, width: w, data: list(&j["belief"]).into_iter().map(|v| v as f32).collect() },
        trajs: j["trajectories"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_array().unwrap().iter().map(|p| Pose::new(f(&p[0]), f(&p[1]), f(&p[2]))).collect())
            .collect(),
        sensor: Sensor {
            r_max: f(&s["r_max"]),
            fov_deg: f(&s["fov_deg"]),
            k_r: f(&s["k_r"]),
            k_theta: f(&s["k_theta"]),
        },
        traj_maps: j["traj_maps"].as_array().unwrap().iter().flat_map(list).collect(),
        union_map: list(&j["union_map"]),
        objective: f(&j["objective"]),
        grad: list(&j["grad"]),
    }
}

#[test]
fn twin_matches_numpy_golden() {
    let g = load();
    // The golden's belief went through f32 here; recompute nothing else.
    let fwd = twin::forward(&g.belief, &g.trajs, &g.sensor);
    assert_close("V_b vs golden", &fwd.traj_maps, &g.traj_maps, 1e-7, 1e-6);
    assert_close("V_union vs golden", &fwd.union_map(), &g.union_map, 1e-7, 1e-6);
    assert_close("J vs golden", &[fwd.objective()], &[g.objective], 1e-6, 1e-6);
    let grad: Vec<f64> = twin::gradient(&g.belief, &g.trajs, &g.sensor, &fwd).into_iter().flatten().collect();
    let scale = g.grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert_close("gradient vs golden finite differences", &grad, &g.grad, 1e-5 * scale, 1e-4);
}

#[test]
fn gpu_matches_numpy_golden() {
    let Some(ctx) = common::gpu() else { return };
    let g = load();
    let kernels = VisibilityKernels::new(&ctx).unwrap();
    let lengths: Vec<usize> = g.trajs.iter().map(|t| t.len()).collect();
    let plan = VisibilityPlan::new(&ctx, &kernels, &g.belief, &lengths, g.sensor, None).unwrap();
    plan.set_poses(&ctx, &g.trajs.iter().flatten().copied().collect::<Vec<_>>()).unwrap();
    let out = plan.execute(&ctx, &kernels, VisRequest { gradient: true, union_map: true, traj_maps: true }).unwrap();
    let f64s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<_>>();
    assert_close("GPU V_b vs golden", &f64s(&out.traj_maps), &g.traj_maps, 1e-4, 1e-4);
    assert_close("GPU V_union vs golden", &f64s(&out.union_map), &g.union_map, 1e-4, 1e-4);
    assert_close("GPU J vs golden", &[out.sums.unwrap().objective()], &[g.objective], 1e-5, 1e-4);
    let scale = g.grad.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let grad: Vec<f64> = out.grad.iter().flat_map(|v| v.iter().map(|&x| x as f64)).collect();
    assert_close("GPU gradient vs golden", &grad, &g.grad, 1e-3 * scale, 1e-3);
}
