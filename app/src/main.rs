//! `geomvla`: teleop recorder, GeomVLA policy runs and the visual debugger in one binary.

mod demo;
mod images;
mod inspect_cmd;
mod record_cmd;
mod sim_cmd;

use anyhow::Result;
use clap::{Parser, Subcommand};
use geomvla_recorder::sim::Task;
use std::path::PathBuf;

/// The geomvla command line.
#[derive(Parser)]
#[command(name = "geomvla", version, about = "Record ALOHA2 demonstrations, run GeomVLA, see what it saw and predicted.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one scripted episode on the simulated station, headless, and write frames and a
    /// summary to the output folder.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "geomvla-demo")]
        out: PathBuf,
        /// Task to demonstrate (see `geomvla sim tasks`).
        #[arg(long, default_value = "stack_blocks")]
        task: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Station TOML (default: the built-in simulated ALOHA2 station).
        #[arg(long)]
        station: Option<PathBuf>,
    },
    /// Record demonstrations (teleoperated or scripted) into a session directory: one
    /// `episode_NNNNNN.mcap` per episode plus `index.jsonl`.
    Record(record_cmd::RecordArgs),
    /// Channels, rates, health and success of an episode file or a session directory;
    /// `--recover` repairs a truncated file.
    Inspect {
        /// An `.mcap` episode or a session directory.
        path: PathBuf,
        /// Write a repaired copy of a truncated episode here.
        #[arg(long)]
        recover: Option<PathBuf>,
    },
    /// The simulated station.
    Sim {
        #[command(subcommand)]
        command: SimCommand,
    },
}

#[derive(Subcommand)]
enum SimCommand {
    /// Write colour and (colour-mapped) depth PNGs of every camera for a task layout.
    Render {
        #[arg(long)]
        task: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        station: Option<PathBuf>,
    },
    /// List the tasks and their instructions.
    Tasks,
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Demo { out, task, seed, station } => {
            let task = Task::from_name(&task)?;
            let text = demo::run(sim_cmd::load_station(station.as_deref())?, task, seed, &out)?;
            print!("{text}");
        }
        Command::Record(args) => print!("{}", record_cmd::run(args)?),
        Command::Inspect { path, recover } => print!("{}", inspect_cmd::run(&path, recover.as_deref())?),
        Command::Sim { command } => match command {
            SimCommand::Render { task, seed, out, station } => {
                let task = Task::from_name(&task)?;
                for f in sim_cmd::render(sim_cmd::load_station(station.as_deref())?, task, seed, &out)? {
                    println!("{}", f.display());
                }
            }
            SimCommand::Tasks => {
                for t in Task::ALL {
                    println!("{:<18} {}", t.name(), t.instruction());
                }
            }
        },
    }
    Ok(())
}
