//! geomvla-recorder: robot I/O (simulated ALOHA2 station, Dynamixel servos), the robot model,
//! teleoperation, cameras and MCAP episodes.
//!
//! Layers, each using only those listed before it (`tests/tests/module_layers.rs` checks
//! that no modules form a cycle):
//! [`clock`] and [`lifecycle`] (pure), [`station`] (the robot and station description),
//! [`episode`] (the MCAP format), [`sim`] (the simulator and its renderer), [`devices`]
//! (robots, leaders, cameras, Dynamixel), [`teleop`] (the control loop), and on top
//! [`record`], [`calibration`] and [`lerobot`].

pub mod calibration;
pub mod clock;
pub mod devices;
pub mod episode;
pub mod lerobot;
pub mod lifecycle;
pub mod record;
pub mod sim;
pub mod station;
pub mod teleop;
