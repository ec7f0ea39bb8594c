//! `geomvla`: teleop recorder, GeomVLA policy runs and the visual debugger in one binary.

use clap::Parser;

/// The geomvla command line.
#[derive(Parser)]
#[command(name = "geomvla", version, about)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    let _cli = Cli::parse();
    Ok(())
}
