//! `ems-lab`: the research command-line tool. Each subcommand reproduces one
//! part of the paper's experiments from embedded synthetic defaults, or from
//! real data given by path.

mod bench;
mod buckets;
mod demo;
mod plots;
mod predictors;
mod replay;
mod reproduce;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "ems-lab",
    version,
    about = "Cloud-planned EMS for hybrid city buses: research tool"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The whole system in one command: cloud service + virtual fleet over HTTP, then the paper-style comparison and plots.
    Demo(demo::DemoArgs),
    /// Reproduce the paper's EMS results: Table 4 rules, aging and loading effects, §4.5 comparison.
    Reproduce(reproduce::ReproduceArgs),
    /// Time the DP backward pass (default grid and 201 x 201, one thread and all cores).
    Bench(bench::BenchArgs),
    /// Evaluate the four passenger-load-factor predictors (Table 5, Fig. 19-21).
    Predictors(predictors::PredictorsArgs),
    /// Measure the cost a trip loses on a neighbouring condition's shared table (cache bucket widths).
    Buckets(buckets::BucketsArgs),
    /// Replay a period against a running cloud as it would have happened: weather, predictions, then boardings, hour by hour; a retrain each midnight.
    Replay(replay::ReplayArgs),
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => demo::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Predictors(args) => predictors::run(args),
        Command::Buckets(args) => buckets::run(args),
        Command::Replay(args) => replay::run(args),
    };
    if let Err(err) = result {
        eprintln!("error: {err:#}");
        std::process::exit(1);
    }
}
