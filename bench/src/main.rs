//! exobench: the benchmark command (see BENCHMARKS.md for what it measures and how).

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use exobench::sockets::{StageArgs, stage_main};
use exobench::suite::{self, Settings};

#[derive(Debug, Parser)]
#[command(
    name = "exobench",
    about = "Latency, rate, reaction time and cost of the exo stack, side by side with a \
             threaded and a socket design of the same cycle"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Sub>,
    #[command(flatten)]
    opts: Opts,
}

#[derive(Debug, Subcommand)]
enum Sub {
    /// One stage process of the socket variant (started by exobench itself).
    #[command(hide = true)]
    UdsStage(StageArgs),
}

#[derive(Debug, Args)]
struct Opts {
    /// Print one JSON object (the table goes to stderr).
    #[arg(long)]
    json: bool,
    /// The deployment configuration the runs derive from (prefix, root and mode are replaced).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Folder with the release binaries (default: beside exobench).
    #[arg(long)]
    bin_dir: Option<PathBuf>,
    /// Seconds of latency measurement per variant.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Seconds of the per-hop breakdown per variant (runs of their own, the observer tapping
    /// every sample of the chain).
    #[arg(long, default_value_t = 20.0)]
    hops_duration: f64,
    /// Seconds per interleaved chunk (A, B, C, floor, A, B, C, floor, ...).
    #[arg(long, default_value_t = 10.0)]
    chunk: f64,
    /// Cycle rate of the latency runs, Hz.
    #[arg(long, default_value_t = 1000)]
    rate_hz: u64,
    /// Rates tried for the maximum rate, Hz.
    #[arg(long, value_delimiter = ',', default_value = "1000,2000,4000,8000")]
    rates: Vec<u64>,
    /// Seconds at each rate.
    #[arg(long, default_value_t = 30.0)]
    rate_duration: f64,
    /// Deadline-miss rate below which a rate counts as sustained.
    #[arg(long, default_value_t = 1e-4)]
    max_miss_rate: f64,
    /// SIGKILLs per service.
    #[arg(long, default_value_t = 20)]
    reaction_repeats: usize,
    /// Services killed in the reaction phase.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "io,estimator,controller,supervisor"
    )]
    reaction_services: Vec<String>,
    /// Wall-clock seconds of the lockstep run.
    #[arg(long, default_value_t = 20.0)]
    lockstep_duration: f64,
    /// Rates of the recorder runs, Hz.
    #[arg(long, value_delimiter = ',', default_value = "1000,4000")]
    recorder_rates: Vec<u64>,
    /// Seconds of each recorder run.
    #[arg(long, default_value_t = 30.0)]
    recorder_duration: f64,
    /// Seconds a run waits for the operator's enable before it measures anyway.
    #[arg(long, default_value_t = 15.0)]
    enable_timeout: f64,
    /// Phases to leave out: latency, floor, hops, rates, reaction, lockstep, recorder.
    #[arg(long, value_delimiter = ',')]
    skip: Vec<String>,
    /// Latency variants to run.
    #[arg(long, value_delimiter = ',', default_value = "iceoryx2,threads,uds")]
    variants: Vec<String>,
    /// Keep every run's folder (configuration, service logs) under the temporary directory.
    #[arg(long)]
    keep: bool,
    /// A few seconds of everything (the test suite's smoke run).
    #[arg(long)]
    smoke: bool,
}

fn default_config() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../deploy/exo.toml")
}

fn main() {
    let cli = Cli::parse();
    if let Some(Sub::UdsStage(args)) = &cli.command {
        match stage_main(args) {
            Ok(()) => std::process::exit(0),
            Err(e) => {
                eprintln!("exobench uds-stage {}: error: {e:#}", args.role);
                std::process::exit(service_common::exit::RUNTIME_FAILURE);
            }
        }
    }
    let o = cli.opts;
    exobench::deployment::KEEP.store(o.keep, std::sync::atomic::Ordering::Relaxed);
    let bin_dir = match o
        .bin_dir
        .clone()
        .map_or_else(exoctl::stack::default_bin_dir, Ok)
    {
        Ok(d) => d,
        Err(e) => {
            eprintln!("exobench: {e:#}");
            std::process::exit(service_common::exit::RUNTIME_FAILURE);
        }
    };
    let exe = std::env::current_exe().unwrap_or_else(|_| bin_dir.join("exobench"));
    let mut s = Settings {
        config: o.config.clone().unwrap_or_else(default_config),
        bin_dir,
        exe,
        duration_s: o.duration,
        hops_duration_s: o.hops_duration,
        chunk_s: o.chunk,
        rate_hz: o.rate_hz,
        rates: o.rates.clone(),
        rate_duration_s: o.rate_duration,
        max_miss_rate: o.max_miss_rate,
        reaction_repeats: o.reaction_repeats,
        reaction_services: o.reaction_services.clone(),
        lockstep_duration_s: o.lockstep_duration,
        recorder_rates: o.recorder_rates.clone(),
        recorder_duration_s: o.recorder_duration,
        enable_timeout_s: o.enable_timeout,
        skip: o.skip.clone(),
        variants: o.variants.clone(),
        command: std::env::args().collect::<Vec<_>>().join(" "),
    };
    if o.smoke {
        s.duration_s = 2.0;
        s.chunk_s = 2.0;
        s.hops_duration_s = 2.0;
        s.rates = vec![1000];
        s.rate_duration_s = 1.0;
        s.reaction_repeats = 1;
        s.lockstep_duration_s = 1.0;
        s.recorder_rates = vec![1000];
        s.recorder_duration_s = 1.0;
    }
    for (name, value) in [
        ("--duration", s.duration_s),
        ("--chunk", s.chunk_s),
        ("--hops-duration", s.hops_duration_s),
        ("--rate-duration", s.rate_duration_s),
        ("--lockstep-duration", s.lockstep_duration_s),
        ("--recorder-duration", s.recorder_duration_s),
        ("--enable-timeout", s.enable_timeout_s),
    ] {
        if !(value.is_finite() && value > 0.0) {
            eprintln!("exobench: {name} {value}: a number of seconds above 0 is needed");
            std::process::exit(2);
        }
    }
    if !s.config.is_file() {
        eprintln!(
            "exobench: configuration {} not found (pass --config)",
            s.config.display()
        );
        std::process::exit(exo_config_invalid());
    }
    let report = suite::run(&s);
    if o.json {
        // The table goes to stderr beside the progress lines; stdout is the one JSON object.
        eprint!("{}", suite::human(&report));
        println!("{report}");
    } else {
        print!("{}", suite::human(&report));
    }
}

fn exo_config_invalid() -> i32 {
    service_common::exit::CONFIG_INVALID
}
