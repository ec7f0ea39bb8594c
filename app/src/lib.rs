//! The `geomvla` command's parts, shared by the CLI, the GUI and the cross-crate tests: the
//! subcommands ([`commands`]), the eframe app ([`gui`]) and what both use.

pub mod camera_args;
pub mod commands;
pub mod frames;
pub mod gui;
pub mod images;
pub mod jobs;
pub mod policy_source;
pub mod recording;
pub mod runtime_dir;
pub mod station;
pub mod train_data;
