//! The arbitrary-frame ablation's frame change: the frame itself and an observation
//! re-expressed in it.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};

use crate::observation::Observation;

/// `T_arb_base` of the arbitrary-frame ablation.
pub fn arbitrary_frame(translation: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(translation[0], translation[1], translation[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// The observation with every camera extrinsic, end-effector pose and object pose
/// re-expressed by `t`.
pub fn transform_observation(obs: &Observation, t: &Isometry3<f64>) -> Observation {
    let mut out = obs.clone();
    for v in &mut out.views {
        v.t_base_cam = t * v.t_base_cam;
    }
    for a in &mut out.proprio {
        a.ee_pose_base = t * a.ee_pose_base;
    }
    for p in &mut out.objects {
        *p = t * *p;
    }
    out
}
