//! The policy runtime: a checkpoint queried on what the cameras and the robot give
//! ([`runner`], its input built by [`policy_input`]), episodes replayed through it
//! ([`replay`]), and the closed loop in which it drives a robot ([`closed_loop`]). Display
//! types come from [`crate::debug_frame`]; this module is where the policy runs.

pub mod closed_loop;
pub mod policy_input;
pub mod replay;
pub mod runner;
