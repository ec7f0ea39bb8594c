//! What the teleop loop drives and reads, real or simulated, behind the traits it uses: the
//! follower [`robot::Robot`] (simulated station or Dynamixel arm), [`leader`]s (a leader arm,
//! gamepad, keyboard, scripted experts), [`cameras`] (simulated, V4L2, RGB-D pairs) and the
//! [`dynamixel`] driver with its emulated bus.

pub mod cameras;
pub mod dynamixel;
pub mod leader;
pub mod robot;
