//! geomvla-recorder: robot I/O (simulated ALOHA2 station, Dynamixel servos), the robot model,
//! teleoperation, cameras and MCAP episodes.

pub mod arm;
pub mod calibration;
pub mod camera;
pub mod cameras;
pub mod dynamixel;
pub mod episode;
pub mod frame;
pub mod leader;
pub mod lerobot;
pub mod lifecycle;
pub mod pose;
pub mod record;
pub mod render;
pub mod robot;
pub mod sim;
pub mod station;
pub mod teleop;
