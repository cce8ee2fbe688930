use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rand::Rng;

/// A rigid transform p' = R p + t (SE(3)), in f64 so chained poses keep their precision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Default for Rigid {
    fn default() -> Self {
        Self::identity()
    }
}

impl Rigid {
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation: Vector3::zeros(),
        }
    }

    pub fn new(rotation: Matrix3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Rotation by `yaw` radians about +z, then translation.
    pub fn from_yaw(yaw: f64, translation: [f64; 3]) -> Self {
        Self::new(
            *Rotation3::from_axis_angle(&Vector3::z_axis(), yaw).matrix(),
            Vector3::from(translation),
        )
    }

    /// A rotation drawn uniformly from SO(3) (no translation).
    pub fn random_rotation(rng: &mut impl Rng) -> Self {
        // Shoemake's method: a uniform unit quaternion from three uniforms.
        let (u1, u2, u3): (f64, f64, f64) = (rng.random(), rng.random(), rng.random());
        let tau = std::f64::consts::TAU;
        let q = nalgebra::Quaternion::new(
            (1.0 - u1).sqrt() * (tau * u2).sin(),
            (1.0 - u1).sqrt() * (tau * u2).cos(),
            u1.sqrt() * (tau * u3).sin(),
            u1.sqrt() * (tau * u3).cos(),
        );
        Self::new(
            *UnitQuaternion::from_quaternion(q)
                .to_rotation_matrix()
                .matrix(),
            Vector3::zeros(),
        )
    }

    /// From 12 numbers: a 3x4 matrix row by row (KITTI poses and calibration).
    pub fn from_3x4(v: &[f64; 12]) -> Self {
        Self::new(
            Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]),
            Vector3::new(v[3], v[7], v[11]),
        )
    }

    pub fn to_3x4(&self) -> [f64; 12] {
        let (r, t) = (&self.rotation, &self.translation);
        [
            r[(0, 0)],
            r[(0, 1)],
            r[(0, 2)],
            t.x,
            r[(1, 0)],
            r[(1, 1)],
            r[(1, 2)],
            t.y,
            r[(2, 0)],
            r[(2, 1)],
            r[(2, 2)],
            t.z,
        ]
    }

    /// self ∘ other: apply `other` first, then `self`.
    pub fn compose(&self, other: &Rigid) -> Rigid {
        Rigid::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }

    pub fn inverse(&self) -> Rigid {
        let rt = self.rotation.transpose();
        Rigid::new(rt, -(rt * self.translation))
    }

    pub fn apply(&self, p: &[f32; 3]) -> [f32; 3] {
        let v =
            self.rotation * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) + self.translation;
        [v.x as f32, v.y as f32, v.z as f32]
    }

    /// Rotates a direction (a normal): no translation.
    pub fn rotate(&self, d: &[f32; 3]) -> [f32; 3] {
        let v = self.rotation * Vector3::new(d[0] as f64, d[1] as f64, d[2] as f64);
        [v.x as f32, v.y as f32, v.z as f32]
    }

    pub fn apply_all(&self, points: &[[f32; 3]]) -> Vec<[f32; 3]> {
        points.iter().map(|p| self.apply(p)).collect()
    }

    /// Rotation angle in degrees and translation length, for registration errors.
    pub fn magnitude(&self) -> (f64, f64) {
        let c = ((self.rotation.trace() - 1.0) / 2.0).clamp(-1.0, 1.0);
        (c.acos().to_degrees(), self.translation.norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn yaw_quarter_turn() {
        let t = Rigid::from_yaw(std::f64::consts::FRAC_PI_2, [1.0, 0.0, 0.0]);
        let p = t.apply(&[1.0, 0.0, 2.0]);
        assert!((p[0] - 1.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6 && p[2] == 2.0);
    }

    #[test]
    fn inverse_and_compose_round_trip() {
        let mut rng = Pcg64Mcg::seed_from_u64(2);
        let mut a = Rigid::random_rotation(&mut rng);
        a.translation = Vector3::new(1.0, -2.0, 3.0);
        let b = Rigid::from_yaw(0.3, [0.5, 0.5, 0.0]);
        let p = [0.3f32, -4.0, 7.0];
        let q = a.compose(&b).apply(&p);
        let back = b.inverse().apply(&a.inverse().apply(&q));
        for d in 0..3 {
            assert!((back[d] - p[d]).abs() < 1e-5);
        }
        assert!((a.rotation.determinant() - 1.0).abs() < 1e-9);
        assert_eq!(Rigid::from_3x4(&a.to_3x4()), a);
    }
}
