use diffippo_gpu::gpu::GpuContext;
use diffippo_gpu::kernels::nn::NnKernels;
use diffippo_gpu::kernels::unet::GpuUnet;
use diffippo_gpu::planner::diffusion::{UnetConfig, Weights};
use std::collections::BTreeMap;
fn main() {
    let ctx = GpuContext::new(None).unwrap();
    let w = Weights::random(&UnetConfig::default(), 0).unwrap();
    let k = NnKernels::new(&ctx).unwrap();
    let b: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(5);
    let net = GpuUnet::new(&ctx, &k, &w, b, 144, 256, 256).unwrap();
    net.set_belief(&ctx, &k, &vec![0.5; 256 * 256]).unwrap();
    let t0 = std::time::Instant::now();
    ctx.wait().unwrap();
    eprintln!("encode {:.1} ms", t0.elapsed().as_secs_f64() * 1e3);
    for _ in 0..2 {
        let t0 = std::time::Instant::now();
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        net.record(&k, &mut enc);
        ctx.queue.submit([enc.finish()]);
        ctx.wait().unwrap();
        eprintln!("step {:.1} ms, {:.2} GFLOP", t0.elapsed().as_secs_f64() * 1e3, net.flops_per_step() / 1e9);
    }
    let p = net.step.profile(&ctx, &k).unwrap();
    let mut by: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for (l, kk, ms) in &p {
        let e = by.entry(format!("{kk:?}")).or_default();
        e.0 += ms;
        e.1 += 1;
        if *ms > 20.0 {
            eprintln!("  {l} {kk:?} {ms:.1}");
        }
    }
    for (kk, (ms, n)) in by {
        eprintln!("{kk}: {ms:.1} ms over {n} ops");
    }
    let p = net.encode.profile(&ctx, &k).unwrap();
    for (l, kk, ms) in &p {
        eprintln!("enc {l} {kk:?} {ms:.1}");
    }
}
