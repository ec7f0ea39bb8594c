//! Rotation formats of the action chunk: Euler angles (extrinsic x-y-z, i.e. roll-pitch-yaw with
//! `R = Rz(yaw)·Ry(pitch)·Rx(roll)`), axis-angle (rotation vector, radians) and the continuous
//! 6D representation (the first two columns of `R`, Gram–Schmidt back to a rotation).

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// How an end-effector orientation is written in the action vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationFormat {
    /// `[roll, pitch, yaw]`, extrinsic x-y-z.
    Euler,
    /// Rotation vector `θ·axis`.
    AxisAngle,
    /// First two columns of `R`, column-major: `[r00, r10, r20, r01, r11, r21]`.
    SixD,
}

impl RotationFormat {
    /// Number of action channels used by this format.
    pub fn dim(self) -> usize {
        match self {
            RotationFormat::Euler | RotationFormat::AxisAngle => 3,
            RotationFormat::SixD => 6,
        }
    }

    /// Writes `r` in this format.
    pub fn encode(self, r: &Rotation3<f64>) -> Vec<f64> {
        match self {
            RotationFormat::Euler => {
                let (roll, pitch, yaw) = r.euler_angles();
                vec![roll, pitch, yaw]
            }
            RotationFormat::AxisAngle => r.scaled_axis().as_slice().to_vec(),
            RotationFormat::SixD => {
                let m = r.matrix();
                vec![
                    m[(0, 0)],
                    m[(1, 0)],
                    m[(2, 0)],
                    m[(0, 1)],
                    m[(1, 1)],
                    m[(2, 1)],
                ]
            }
        }
    }

    /// Reads a rotation written in this format (`v.len() == self.dim()`). Any 6D vector whose
    /// two halves are not parallel is accepted and orthonormalised; degenerate inputs give the
    /// identity.
    pub fn decode(self, v: &[f64]) -> Rotation3<f64> {
        assert_eq!(v.len(), self.dim(), "rotation vector length");
        match self {
            RotationFormat::Euler => Rotation3::from_euler_angles(v[0], v[1], v[2]),
            RotationFormat::AxisAngle => {
                Rotation3::from_scaled_axis(Vector3::new(v[0], v[1], v[2]))
            }
            RotationFormat::SixD => sixd_to_rotation(v),
        }
    }
}

/// Gram–Schmidt: `b1 = a1/|a1|`, `b2 = normalise(a2 - (b1·a2) b1)`, `b3 = b1 × b2`.
pub fn sixd_to_rotation(v: &[f64]) -> Rotation3<f64> {
    let a1 = Vector3::new(v[0], v[1], v[2]);
    let a2 = Vector3::new(v[3], v[4], v[5]);
    let Some(b1) = a1.try_normalize(1e-12) else {
        return Rotation3::identity();
    };
    let Some(b2) = (a2 - b1 * b1.dot(&a2)).try_normalize(1e-12) else {
        return Rotation3::identity();
    };
    let b3 = b1.cross(&b2);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[b1, b2, b3]))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples() -> Vec<Rotation3<f64>> {
        let mut out = vec![Rotation3::identity()];
        for i in 0..20 {
            let f = i as f64;
            let axis = Vector3::new((f * 0.7).sin(), (f * 1.3).cos(), 0.3 + (f * 0.4).sin());
            let angle = 0.1 + 2.9 * ((f * 0.37).sin().abs());
            out.push(Rotation3::from_scaled_axis(axis.normalize() * angle));
        }
        out
    }

    #[test]
    fn every_format_round_trips() {
        for fmt in [
            RotationFormat::Euler,
            RotationFormat::AxisAngle,
            RotationFormat::SixD,
        ] {
            for r in samples() {
                let v = fmt.encode(&r);
                assert_eq!(v.len(), fmt.dim());
                let back = fmt.decode(&v);
                let err = (r.matrix() - back.matrix()).norm();
                assert!(err < 1e-12, "{fmt:?}: {err}");
            }
        }
    }

    #[test]
    fn euler_is_extrinsic_xyz_and_sixd_orthonormalises() {
        let r = RotationFormat::Euler.decode(&[0.3, -0.2, 1.1]);
        let expected = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.1)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), -0.2)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        assert!(r.angle_to(&expected) < 1e-12);
        // Scaled, skewed columns come back as the nearest-by-Gram–Schmidt rotation.
        let r = RotationFormat::SixD.decode(&[2.0, 0.0, 0.0, 0.5, 3.0, 0.0]);
        assert!(r.angle_to(&Rotation3::identity()) < 1e-12);
        let m = sixd_to_rotation(&[0.3, 0.1, -0.8, 0.9, 0.2, 0.05]).into_inner();
        assert!((m.transpose() * m - Matrix3::identity()).norm() < 1e-12);
        assert!((m.determinant() - 1.0).abs() < 1e-12);
    }
}
