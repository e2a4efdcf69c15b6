//! `cargo bench --bench visibility`: the same measurement as `diffippo-gpu bench visibility`
//! at the default sizes (256 x 256, T = 144, K = 1, 5, 64).

use clap::Parser;
use diffippo_gpu::bench::{print_report, visibility_bench, VisBenchArgs};

#[derive(Parser)]
struct Wrap {
    #[command(flatten)]
    args: VisBenchArgs,
    /// Passed by `cargo bench`; ignored.
    #[arg(long, hide = true)]
    bench: bool,
}

fn main() {
    diffippo_gpu::gpu::default_llvmpipe_threads();
    let w = Wrap::parse();
    let adapter = std::env::var(diffippo_gpu::gpu::ADAPTER_ENV).ok().filter(|a| !a.is_empty());
    let engine = match diffippo_gpu::gpu::Engine::new(adapter.as_deref()) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(e.exit_code());
        }
    };
    match visibility_bench(&engine, &w.args) {
        Ok(r) => print_report(&r),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(e.exit_code());
        }
    }
}
