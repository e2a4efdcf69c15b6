use clap::Parser;
use diffippo_gpu::cli::{run, Cli};

fn main() {
    // first, while this is the only thread
    diffippo_gpu::gpu::default_llvmpipe_threads();
    diffippo_gpu::gpu::default_runtime_dir();
    let cli = Cli::parse();
    // Ctrl-C or a SIGTERM: no temporary file is left behind, exit 130 as shells expect
    let _ = ctrlc::set_handler(|| {
        diffippo_gpu::io::remove_temporaries_for_exit();
        eprintln!("interrupted");
        std::process::exit(130);
    });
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
        // the message already carries its cause (an I/O error's text): printed once
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
