//! Poses as written in config files, and their conversion to `nalgebra` isometries.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A pose in a config file: either `{ xyz, rpy }` (URDF convention, R = Rz(yaw)·Ry(pitch)·Rx(roll))
/// or a camera look-at `{ eye, target, up }` giving an optical frame (x right, y down, z forward).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseSpec {
    pub xyz: Option<[f64; 3]>,
    pub rpy: Option<[f64; 3]>,
    pub eye: Option<[f64; 3]>,
    pub target: Option<[f64; 3]>,
    pub up: Option<[f64; 3]>,
}

impl PoseSpec {
    /// A `{ xyz, rpy }` pose.
    pub fn from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Self {
        Self {
            xyz: Some(xyz),
            rpy: Some(rpy),
            ..Self::default()
        }
    }

    /// The isometry this spec describes, or a message saying what is wrong with it.
    pub fn to_isometry(&self) -> Result<Isometry3<f64>, String> {
        match (self.eye, self.target) {
            (Some(eye), Some(target)) => {
                if self.xyz.is_some() || self.rpy.is_some() {
                    return Err("give either {xyz, rpy} or {eye, target, up}, not both".into());
                }
                look_at_optical(
                    &Vector3::from(eye),
                    &Vector3::from(target),
                    &Vector3::from(self.up.unwrap_or([0.0, 0.0, 1.0])),
                )
            }
            (None, None) => {
                let xyz = self.xyz.ok_or("missing `xyz` (or `eye`/`target`)")?;
                let rpy = self.rpy.unwrap_or([0.0; 3]);
                if xyz.iter().chain(rpy.iter()).any(|v| !v.is_finite()) {
                    return Err("pose values must be finite".into());
                }
                Ok(Isometry3::from_parts(
                    Translation3::from(Vector3::from(xyz)),
                    UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
                ))
            }
            _ => Err("a look-at pose needs both `eye` and `target`".into()),
        }
    }
}

/// The optical camera frame at `eye` looking at `target` with image "up" toward `up`:
/// z forward, x right, y down. Returns T_parent_cam.
pub fn look_at_optical(
    eye: &Vector3<f64>,
    target: &Vector3<f64>,
    up: &Vector3<f64>,
) -> Result<Isometry3<f64>, String> {
    let z = target - eye;
    if z.norm() < 1e-9 {
        return Err("look-at `eye` and `target` coincide".into());
    }
    let z = z.normalize();
    let x = z.cross(up);
    if x.norm() < 1e-9 {
        return Err("look-at `up` is parallel to the viewing direction".into());
    }
    let x = x.normalize();
    let y = z.cross(&x);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Ok(Isometry3::from_parts(
        Translation3::from(*eye),
        UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn look_at_puts_target_on_optical_axis_with_y_down() {
        let t = look_at_optical(
            &Vector3::new(1.0, 0.0, 0.5),
            &Vector3::new(0.0, 0.0, 0.0),
            &Vector3::z(),
        )
        .unwrap();
        let target_cam = t.inverse() * Point3::new(0.0, 0.0, 0.0);
        assert!(target_cam.x.abs() < 1e-12 && target_cam.y.abs() < 1e-12 && target_cam.z > 0.0);
        // A point above the target appears higher in the image: smaller optical y.
        let above = t.inverse() * Point3::new(0.0, 0.0, 0.1);
        assert!(above.y < 0.0);
        // World +y (left of a camera looking along -x... here the camera looks along -x, so +y is right).
        let side = t.inverse() * Point3::new(0.0, 0.1, 0.0);
        assert!(side.x > 0.0);
    }

    #[test]
    fn rpy_matches_urdf_convention_and_errors_are_clear() {
        let p = PoseSpec::from_xyz_rpy([0.1, 0.2, 0.3], [0.0, 0.0, std::f64::consts::FRAC_PI_2])
            .to_isometry()
            .unwrap();
        let x = p * Point3::new(1.0, 0.0, 0.0);
        assert!((x - Point3::new(0.1, 1.2, 0.3)).norm() < 1e-12);
        let bad = PoseSpec {
            eye: Some([0.0; 3]),
            ..Default::default()
        };
        assert!(bad.to_isometry().unwrap_err().contains("target"));
    }
}
