//! `geomvla`: teleop recorder, GeomVLA policy runs and the visual debugger in one binary.

use geomvla_app::commands::{
    calib, demo, eval, export, inspect, model, record, replay, sim, snapshot, train,
};
use geomvla_app::station::load_station;
use geomvla_app::{commands, gui, runtime_dir};

use anyhow::Result;
use clap::{Parser, Subcommand};
use geomvla_recorder::sim::Task;
use std::path::PathBuf;

/// The geomvla command line.
#[derive(Parser)]
#[command(
    name = "geomvla",
    version,
    about = "Record ALOHA2 demonstrations, run GeomVLA, see what it saw and predicted."
)]
struct Cli {
    /// Without a command: the GUI when a display is available, else this help.
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand)]
enum Command {
    /// Record a scripted episode on an unseen simulated layout, replay it through the built-in
    /// trained GeomVLA into an `.rrd`, run it in closed loop, and write camera PNGs, snapshots
    /// and a summary — headless.
    Demo {
        /// Output folder.
        #[arg(long, default_value = "geomvla-demo")]
        out: PathBuf,
        /// Task to demonstrate (see `geomvla sim tasks`).
        #[arg(long, default_value = "stack_blocks")]
        task: String,
        /// Layout seed (the built-in policy was trained on layout seeds 0–74).
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Use a tiny random-initialised policy instead of the built-in trained one.
        #[arg(long)]
        untrained: bool,
        /// Station TOML (default: the built-in simulated ALOHA2 station).
        #[arg(long)]
        station: Option<PathBuf>,
    },
    /// Record demonstrations (teleoperated or scripted) into a session directory: one
    /// `episode_NNNNNN.mcap` per episode plus `index.jsonl`.
    Record(record::RecordArgs),
    /// Camera calibration against the station's own geometry: `calib check EPISODE.mcap`.
    Calib {
        #[command(subcommand)]
        command: calib::CalibCommand,
    },
    /// Channels, rates, health and success of an episode file or a session directory;
    /// `--recover` repairs a truncated file.
    Inspect {
        /// An `.mcap` episode or a session directory.
        path: PathBuf,
        /// Write a repaired copy of a truncated episode here.
        #[arg(long)]
        recover: Option<PathBuf>,
    },
    /// Play an episode into Rerun, optionally with a policy's predictions beside what the
    /// demonstrator did next.
    Replay(replay::ReplayArgs),
    /// Run a policy in closed loop on the simulated station, streaming to Rerun.
    Run(commands::run::RunArgs),
    /// Train GeomVLA on recorded sessions: `--stage traj`, then `--stage policy --init`.
    Train(train::TrainArgs),
    /// Export recorded sessions for other tools: `export lerobot` writes a LeRobot v3.0 dataset.
    Export {
        #[command(subcommand)]
        command: export::ExportCommand,
    },
    /// Evaluate a checkpoint: closed-loop success, trajectory and action errors (JSON).
    Eval {
        #[command(subcommand)]
        command: eval::EvalCommand,
    },
    /// The eframe GUI: Collect (record demonstrations) and Debug (3D view of episodes).
    Gui {
        /// Station TOML (default: the built-in simulated ALOHA2 station).
        #[arg(long)]
        station: Option<PathBuf>,
        /// Where "Send to Rerun" goes: spawn, connect[=URL], save=FILE.rrd, serve.
        #[arg(long, default_value = "spawn")]
        rerun: geomvla_viewer::rerun_log::SinkSpec,
    },
    /// Render one frame's debug view to PNG, headless (3D views and camera panels).
    Snapshot(snapshot::SnapshotArgs),
    /// The simulated station.
    Sim {
        #[command(subcommand)]
        command: SimCommand,
    },
    /// GeomVLA presets and checkpoints.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Print a preset's (or a checkpoint's) configuration and parameters per module.
    Info {
        /// calvin, libero, robotwin, real_world, sim or tiny.
        #[arg(long)]
        preset: Option<String>,
        /// A checkpoint directory (config.json + model.safetensors).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
    },
    /// Write an untrained checkpoint with seeded random weights.
    Init {
        #[arg(long, default_value = "tiny")]
        preset: String,
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// `model.safetensors` of microsoft/Florence-2-base or -large for the VLM (needs its
        /// `--tokenizer`: real BART weights read nonsense from the byte-level fallback's ids).
        #[arg(long, requires = "tokenizer")]
        florence2: Option<PathBuf>,
        /// Its `tokenizer.json`.
        #[arg(long)]
        tokenizer: Option<PathBuf>,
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

fn main() -> std::process::ExitCode {
    runtime_dir::ensure();
    geomvla_model::allocator::reuse_freed_tensor_memory();
    match run(Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            // The whole cause chain, without anyhow's backtrace: the message names the file or
            // value at fault. Causes an error already quotes in its own message are not repeated.
            let mut message = e.to_string();
            for cause in e.chain().skip(1) {
                let cause = cause.to_string();
                if !message.contains(&cause) {
                    message = format!("{message}: {cause}");
                }
            }
            eprintln!("error: {message}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let Some(command) = cli.command else {
        if gui::display_available() {
            return gui::run(
                load_station(None)?,
                geomvla_viewer::rerun_log::SinkSpec::Spawn,
            );
        }
        <Cli as clap::CommandFactory>::command().print_help()?;
        return Ok(());
    };
    match command {
        Command::Gui { station, rerun } => gui::run(load_station(station.as_deref())?, rerun)?,
        Command::Snapshot(args) => print!("{}", snapshot::run(&args)?),
        Command::Demo {
            out,
            task,
            seed,
            untrained,
            station,
        } => {
            let task = Task::from_name(&task)?;
            print!(
                "{}",
                demo::run(station.as_deref(), task, seed, untrained, &out)?
            );
        }
        Command::Record(args) => print!("{}", record::run(args)?),
        Command::Replay(args) => print!("{}", replay::run(args)?),
        Command::Run(args) => print!("{}", commands::run::run(args)?),
        Command::Train(args) => {
            train::share_cores(&args);
            print!("{}", train::run(args)?)
        }
        Command::Export { command } => print!("{}", export::run(command)?),
        Command::Eval { command } => print!("{}", eval::run(command)?),
        Command::Calib { command } => print!("{}", calib::run(command)?),
        Command::Inspect { path, recover } => {
            print!("{}", inspect::run(&path, recover.as_deref())?)
        }
        Command::Sim { command } => match command {
            SimCommand::Render {
                task,
                seed,
                out,
                station,
            } => {
                let task = Task::from_name(&task)?;
                for f in sim::render(load_station(station.as_deref())?, task, seed, &out)? {
                    println!("{}", f.display());
                }
            }
            SimCommand::Tasks => {
                for t in Task::ALL {
                    println!("{:<18} {}", t.name(), t.instruction());
                }
            }
        },
        Command::Model { command } => match command {
            ModelCommand::Info { preset, checkpoint } => {
                let (cfg, trained) = model::load_config(preset.as_deref(), checkpoint.as_deref())?;
                print!("{}", model::info(&cfg, trained)?);
            }
            ModelCommand::Init {
                preset,
                out,
                seed,
                florence2,
                tokenizer,
            } => {
                print!(
                    "{}",
                    model::init(
                        &preset,
                        seed,
                        &out,
                        florence2.as_deref(),
                        tokenizer.as_deref()
                    )?
                );
            }
        },
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Real Florence-2 weights are never paired silently with the byte-level tokenizer.
    #[test]
    fn florence2_weights_need_their_tokenizer() {
        let base = ["geomvla", "model", "init", "--preset", "tiny", "--out", "x"];
        let with = |extra: &[&'static str]| Cli::try_parse_from(base.iter().chain(extra));
        let err = with(&["--florence2", "m.safetensors"])
            .err()
            .expect("refused");
        assert!(err.to_string().contains("--tokenizer"), "{err}");
        assert!(with(&["--florence2", "m.safetensors", "--tokenizer", "t.json"]).is_ok());
        assert!(with(&[]).is_ok());
    }
}
