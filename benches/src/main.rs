//! `leash-bench`: latency of the filter through a real `filter-daemon` process, next to the
//! in-process call measured on the same inputs in the same run.

mod roundtrip;

use clap::{Parser, Subcommand};

#[derive(Parser, Debug)]
#[command(name = "leash-bench", about = "Leash latency benchmarks")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Round trips through a real filter-daemon, event or spin mode, plus the in-process baseline.
    Roundtrip(roundtrip::Args),
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Roundtrip(args) => roundtrip::run(&args).map(|_| ()),
    }
}
