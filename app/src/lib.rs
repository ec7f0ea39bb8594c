//! The parts of the `geomvla` command shared by the CLI and the GUI (and reachable from the
//! cross-crate tests): the recorder set-up, training and evaluation, and the eframe app.

pub mod camera_args;
pub mod eval_cmd;
pub mod eval_views;
pub mod gui;
pub mod images;
pub mod policy_source;
pub mod record_cmd;
pub mod sim_cmd;
pub mod train_cmd;
pub mod train_data;
