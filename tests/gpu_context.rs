//! GPU errors come back as errors: validation inside a scope, and a lost (destroyed) device.

mod common;

use diffippo_gpu::belief::synthetic;
use diffippo_gpu::kernels::visibility::{run_visibility, VisRequest, VisibilityKernels};
use diffippo_gpu::sensor::Sensor;
use diffippo_gpu::trajectory::{Pose, Trajectory, TrajectorySet};
use diffippo_gpu::Error;

#[test]
fn validation_errors_are_returned_not_panicked() {
    let Some(ctx) = common::gpu() else { return };
    let r = ctx.scoped("an invalid buffer", || {
        ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: 64,
            // MAP_READ may only be combined with COPY_DST
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::STORAGE,
            mapped_at_creation: false,
        })
    });
    match r {
        Err(Error::Gpu(msg)) => assert!(msg.contains("an invalid buffer"), "{msg}"),
        other => panic!("expected a GPU error, got {:?}", other.map(|_| ())),
    }
    // the context stays usable afterwards
    assert!(ctx.wait().is_ok());
}

#[test]
fn work_on_a_lost_device_is_an_error() {
    let Some(ctx) = common::gpu() else { return };
    let kernels = VisibilityKernels::new(&ctx).unwrap();
    let belief = synthetic::gaussians(32, 32, 2, 1);
    let trajs = TrajectorySet::new(vec![Trajectory { id: 0, poses: vec![Pose::new(10.0, 10.0, 0.0)] }]);
    ctx.device.destroy();
    let r = run_visibility(&ctx, &kernels, &belief, &trajs, Sensor::default(), VisRequest::default());
    assert!(matches!(r, Err(Error::Gpu(_))), "{:?}", r.map(|_| ()));
}

#[test]
fn adapter_names_are_matched_case_insensitively() {
    let Some(ctx) = common::gpu() else { return };
    let name = ctx.info.name.to_uppercase();
    let again = diffippo_gpu::gpu::GpuContext::new(Some(&name[..name.len().min(5)])).unwrap();
    assert_eq!(again.info.name, ctx.info.name);
    let e = diffippo_gpu::gpu::GpuContext::new(Some("definitely-not-a-gpu")).err().unwrap();
    assert!(matches!(e, Error::AdapterNotFound { .. }) && e.exit_code() == 3, "{e}");
}
