use clap::Parser;
use diffippo_gpu::cli::{run, Cli};

fn main() {
    // first, while this is the only thread
    diffippo_gpu::gpu::default_llvmpipe_threads();
    let cli = Cli::parse();
    let default = match cli.verbose {
        0 => "warn,diffippo_gpu=info",
        1 => "info,diffippo_gpu=debug",
        _ => "debug,diffippo_gpu=trace",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default));
    // colour only for a person at a terminal who has not asked for none (no-color.org)
    use std::io::IsTerminal;
    let ansi = std::io::stderr().is_terminal() && std::env::var_os("NO_COLOR").is_none_or(|v| v.is_empty());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_ansi(ansi)
        .init();
    if let Err(e) = run(&cli) {
        let err = anyhow::Error::from(e);
        eprintln!("error: {err:#}");
        let code = err.downcast_ref::<diffippo_gpu::Error>().map(|e| e.exit_code()).unwrap_or(1);
        std::process::exit(code);
    }
}
