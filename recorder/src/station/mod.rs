//! The robot and station description, the bottom layer: joint constants and limits, poses,
//! the pinhole camera, RGB-D images, the URDF arm model with FK/IK, ALOHA's gripper mapping and
//! the station file (arms, table, camera mounts). Nothing here talks to hardware or time.

pub mod arm;
mod config;
pub mod frame;
pub mod gripper;
pub mod kinematics;
pub mod pinhole;
pub mod pose;

pub use config::{
    ArmConfig, AssetResolver, CameraConfig, CameraMount, DepthSensor, StationConfig, StationError,
    TableConfig, read_asset,
};
pub use gripper::{GripperCalibration, leader_to_follower};
