//! The parts of the `geomvla` command shared by the CLI and the GUI (and reachable from the
//! cross-crate tests): the recorder set-up and the eframe app.

pub mod gui;
pub mod images;
pub mod record_cmd;
pub mod sim_cmd;
