//! The command line: arguments, dispatch and printing. What a command does is in
//! [`crate::app`]; the switches read from the environment are read here, once.

mod args;
mod commands;

pub use args::{DiffusionArgs, PlannerOpts, ScaleArgs, SensorArgs};
pub use commands::*;

use clap::{CommandFactory, Parser, Subcommand};

use crate::error::{Error, Result};
use crate::gpu::{adapter_report, Engine, LazyEngine};
use crate::kernels::nn::{NnKernels, NnOptions, GEMM_ENV, WINOGRAD_ENV};

#[derive(Parser, Debug)]
#[command(name = "diffippo-gpu", version, about = "DIFF-IPPO drone search planning on the GPU (wgpu + WGSL)")]
pub struct Cli {
    /// Adapter to use: a case-insensitive substring of its name, or a backend (vulkan, metal, dx12).
    #[arg(long, global = true, env = "DIFFIPPO_ADAPTER")]
    pub adapter: Option<String>,
    /// More logging on stderr (-v debug, -vv trace); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// List every GPU adapter with backend, type and the limits that matter.
    Info {
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Score trajectories on a belief map: P_det, path length, coverage, efficiency, redundancy.
    Eval(EvalArgs),
    /// Render belief | visibility | belief left, with the trajectories, to a PNG.
    Render(RenderArgs),
    /// Synthetic belief map + lawnmower team, evaluated and rendered (a quick check of an
    /// adapter; `run` is the mission).
    Demo(DemoArgs),
    /// The search mission end to end: belief map of the query over a town or a georeferenced
    /// image, teams planned from one home, flown by simulated quadrotors, first-detection
    /// times, QGroundControl plans, GeoJSON and renders.
    Run(RunArgs),
    /// Plan trajectories: the diffusion planner or a classical one (TIGRIS, lawnmower, greedy).
    Plan(PlanArgs),
    /// One network evaluation (predicted noise) on a given sample, to check a converted
    /// checkpoint against its PyTorch source.
    Denoise(DenoiseArgs),
    /// Fly planned trajectories with simulated quadrotors on the GPU (take-off, waypoint
    /// following under the geometric controller) and log the flown states.
    Simulate(SimulateArgs),
    /// Open-vocabulary belief map of a text query over an RGB image (CLIP, sliding windows).
    Belief(BeliefArgs),
    /// Unit-normalised CLIP embeddings of images and texts, and their cosine similarities.
    ClipEmbed(ClipEmbedArgs),
    /// Every planner on every map of a dataset: per-map CSV, Table I/II report, plots.
    Benchmark(BenchmarkArgs),
    /// Join the per-map results of several `benchmark` runs (e.g. its shards) into one report.
    BenchmarkMerge(BenchmarkMergeArgs),
    /// Synthetic belief datasets (blobs, scattered Gaussians, mixed) with previews and a manifest.
    Dataset(DatasetArgs),
    /// Windows of procedural towns with captions from their ground truth, to train the
    /// project's CLIP (`town_*.png` tiles, `town_*.json` truth and captions, `params.json`).
    ClipDataset(ClipDatasetArgs),
    /// Procedural satellite view of a town with burning buildings, and its ground truth
    /// (class map, building instances, world.json).
    World(WorldArgs),
    /// Train the diffusion planner's network on expert data (`dataset --expert`).
    Train(TrainArgs),
    /// Train the project's CLIP on `clip-dataset` windows (SigLIP loss), writing a Hugging
    /// Face-layout model directory that `belief` and `clip-embed` read.
    TrainClip(TrainClipArgs),
    /// Belief maps of held-out procedural towns scored against their ground truth (AUC of
    /// the target's cells, whether the target is in the top 5 %), per query.
    EvalClip(EvalClipArgs),
    /// Throughput benchmarks.
    #[command(subcommand)]
    Bench(crate::bench::BenchCommand),
    /// Print a shell completion script (e.g. `diffippo-gpu completions bash >
    /// ~/.local/share/bash-completion/completions/diffippo-gpu`).
    Completions {
        /// bash, zsh, fish, powershell or elvish.
        #[arg(value_enum)]
        shell: clap_complete::Shell,
    },
    /// Write the manual pages (diffippo-gpu.1 and one per command) into a directory (e.g.
    /// `diffippo-gpu man --out ~/.local/share/man/man1`).
    Man {
        /// Output path.
        #[arg(long)]
        out: std::path::PathBuf,
    },
}

/// Writes the man pages of the whole command line into `out`, all or none.
fn man_pages(out: &std::path::Path) -> Result<()> {
    let n = crate::io::staged(out, |tmp| {
        clap_mangen::generate_to(Cli::command(), tmp).map_err(|e| Error::io(tmp, e))?;
        Ok(std::fs::read_dir(tmp).map_err(|e| Error::io(tmp, e))?.count())
    })?;
    println!("wrote {n} manual pages to {}", out.display());
    Ok(())
}

pub(crate) fn print_json<T: serde::Serialize>(v: &T) -> Result<()> {
    let s = serde_json::to_string_pretty(v).map_err(|e| Error::invalid("json", e.to_string()))?;
    println!("{s}");
    Ok(())
}

fn info(adapter: Option<&str>, json: bool) -> Result<()> {
    let list = adapter_report(adapter);
    if list.is_empty() {
        return Err(Error::NoAdapter);
    }
    if json {
        return print_json(&list);
    }
    list.iter().for_each(|a| println!("{a}"));
    Ok(())
}

/// The engine of `adapter` (None or empty: the best), opened on first use, with the network
/// kernel choices of `DIFFIPPO_GEMM` / `DIFFIPPO_WINOGRAD`.
fn lazy_engine(adapter: Option<&str>) -> LazyEngine {
    let adapter = adapter.filter(|a| !a.is_empty()).map(str::to_string);
    LazyEngine::new(adapter.is_some(), move || {
        let nn = NnOptions::from_settings(std::env::var_os(GEMM_ENV), std::env::var_os(WINOGRAD_ENV))?;
        Ok(Engine::new(adapter.as_deref())?.with_options::<NnKernels>(nn))
    })
}

impl Command {
    /// The subcommand's name as typed (`ClipEmbed` -> `clip-embed`).
    fn name(&self) -> String {
        let variant: String = format!("{self:?}").chars().take_while(|c| c.is_ascii_alphanumeric()).collect();
        variant.chars().enumerate().fold(String::new(), |mut s, (i, c)| {
            if c.is_ascii_uppercase() && i > 0 {
                s.push('-');
            }
            s.push(c.to_ascii_lowercase());
            s
        })
    }
}

/// The library names the value an error is about (`metres_per_px`); where the command has a
/// flag for that value, the message names the flag (`--metres-per-px`) instead.
fn name_the_flag(e: Error, command: &str) -> Error {
    let Error::Invalid { what, msg } = e else { return e };
    let cmd = Cli::command();
    // the command's own flags first, then its subcommands' (`bench sim --drones`)
    fn find<'a>(c: &'a clap::Command, id: &str) -> Option<&'a clap::Arg> {
        c.get_arguments().find(|a| a.get_id().as_str() == id).or_else(|| c.get_subcommands().find_map(|s| find(s, id)))
    }
    let flag = cmd.find_subcommand(command).and_then(|c| find(c, &what)).and_then(|a| {
        let long = a.get_long()?;
        let aliases: Vec<String> =
            a.get_visible_aliases().unwrap_or_default().iter().map(|x| format!("--{x}")).collect();
        Some(if aliases.is_empty() { format!("--{long}") } else { format!("--{long} (alias {})", aliases.join(", ")) })
    });
    Error::Invalid { what: flag.unwrap_or(what), msg }
}

pub fn run(cli: &Cli) -> Result<()> {
    let gpu = lazy_engine(cli.adapter.as_deref());
    let res = match &cli.command {
        Command::Info { json } => info(cli.adapter.as_deref(), *json),
        Command::Eval(a) => eval(&gpu, a),
        Command::Render(a) => render(&gpu, a),
        Command::Demo(a) => demo(&gpu, a),
        Command::Dataset(a) => dataset(a),
        Command::World(a) => world(a),
        Command::ClipDataset(a) => clip_dataset(a),
        Command::Plan(a) => plan(&gpu, a),
        Command::Run(a) => run_mission(&gpu, a),
        Command::Denoise(a) => denoise(&gpu, a),
        Command::Belief(a) => belief(&gpu, a),
        Command::Simulate(a) => simulate(&gpu, a),
        Command::ClipEmbed(a) => clip_embed(&gpu, a),
        Command::Benchmark(a) => benchmark(&gpu, a),
        Command::BenchmarkMerge(a) => benchmark_merge(a),
        Command::Train(a) => train(&gpu, a),
        Command::TrainClip(a) => train_clip(&gpu, a),
        Command::EvalClip(a) => eval_clip(&gpu, a),
        Command::Bench(b) => crate::bench::run(&gpu, b),
        Command::Completions { shell } => {
            let mut script = Vec::new();
            clap_complete::generate(*shell, &mut Cli::command(), "diffippo-gpu", &mut script);
            use std::io::Write;
            // a closed pipe (`| head`) is the reader's choice, not an error
            match std::io::stdout().write_all(&script) {
                Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(Error::io("stdout", e)),
                _ => Ok(()),
            }
        }
        Command::Man { out } => man_pages(out),
    };
    res.map_err(|e| name_the_flag(e, &cli.command.name()))
}

#[cfg(test)]
mod help_tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every flag of every command, with the commands' path.
    fn walk(cmd: &clap::Command, path: String, out: &mut Vec<(String, String, bool)>) {
        for a in cmd.get_arguments() {
            let id = a.get_id().as_str().to_string();
            if id == "help" || id == "version" {
                continue;
            }
            out.push((path.clone(), id, a.get_help().is_some() || a.get_long_help().is_some()));
        }
        for s in cmd.get_subcommands() {
            walk(s, format!("{path} {}", s.get_name()), out);
        }
    }

    /// List defaults are shown as they must be typed (`1,3,5`, not `1 3 5`).
    #[test]
    fn list_defaults_are_shown_comma_separated() {
        fn walk(cmd: &clap::Command, bad: &mut Vec<String>) {
            for a in cmd.get_arguments() {
                if a.get_value_delimiter() == Some(',') && a.get_default_values().len() > 1 {
                    bad.push(format!("{} --{}", cmd.get_name(), a.get_id()));
                }
            }
            cmd.get_subcommands().for_each(|s| walk(s, bad));
        }
        let mut bad = Vec::new();
        walk(&Cli::command(), &mut bad);
        assert!(bad.is_empty(), "list defaults shown space-separated: {bad:?}");
        let mut c = Cli::command();
        let help = c.find_subcommand_mut("benchmark").unwrap().render_long_help().to_string();
        assert!(help.contains("[default: tigris,greedy,lawnmower]"), "{help}");
    }

    #[test]
    fn every_flag_of_every_command_has_help_text() {
        let mut all = Vec::new();
        walk(&Cli::command(), "diffippo-gpu".into(), &mut all);
        let missing: Vec<String> = all.iter().filter(|a| !a.2).map(|a| format!("{}: --{}", a.0, a.1)).collect();
        assert!(all.len() > 200, "{} flags", all.len());
        assert!(missing.is_empty(), "{} flags without help:\n{}", missing.len(), missing.join("\n"));
    }
}
