//! One module per `geomvla` subcommand: its arguments (clap) and what it does. `main.rs` only
//! parses and dispatches; what several commands and the GUI share lives beside this folder
//! ([`crate::station`], [`crate::camera_args`], [`crate::policy_source`], [`crate::train_data`]).

pub mod calib;
pub mod demo;
pub mod eval;
pub mod export;
pub mod inspect;
pub mod model;
pub mod record;
pub mod replay;
pub mod run;
pub mod sim;
pub mod snapshot;
pub mod train;
