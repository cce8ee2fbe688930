//! Least-squares rigid transforms between paired points (Kabsch/Umeyama without scale).

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::error::{RegisterError, at_least, same_len};

fn centroid(p: &[Vector3<f64>]) -> Vector3<f64> {
    p.iter().sum::<Vector3<f64>>() / p.len() as f64
}

fn isometry(r: Rotation3<f64>, t: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// The rotation and translation minimising Σ |R s + t - d|², a proper rotation even when
/// the best orthogonal fit is a reflection.
pub fn rigid_transform(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
) -> Result<Isometry3<f64>, RegisterError> {
    same_len("target", target.len(), source.len(), "source point")?;
    at_least("source", "points", source.len(), 3)?;
    let (cs, ct) = (centroid(source), centroid(target));
    let h: Matrix3<f64> = source
        .iter()
        .zip(target)
        .map(|(s, t)| (s - cs) * (t - ct).transpose())
        .sum();
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u.expect("u requested"), svd.v_t.expect("v_t requested"));
    let v = v_t.transpose();
    // flip the least significant axis when V Uᵀ is a reflection (det -1)
    let d = (v * u.transpose()).determinant().signum();
    let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * u.transpose();
    let r = Rotation3::from_matrix_unchecked(r);
    Ok(isometry(r, ct - r * cs))
}

/// The rotation about z and translation minimising Σ |R s + t - d|², for ground vehicles
/// whose roll and pitch between scans are negligible.
pub fn rigid_transform_yaw(
    source: &[Vector3<f64>],
    target: &[Vector3<f64>],
) -> Result<Isometry3<f64>, RegisterError> {
    same_len("target", target.len(), source.len(), "source point")?;
    at_least("source", "points", source.len(), 2)?;
    let (cs, ct) = (centroid(source), centroid(target));
    // the 2-D Procrustes angle: atan2 of the summed cross and dot products in the xy plane
    let (mut sin, mut cos) = (0.0, 0.0);
    for (s, t) in source.iter().zip(target) {
        let (a, b) = (s - cs, t - ct);
        sin += a.x * b.y - a.y * b.x;
        cos += a.x * b.x + a.y * b.y;
    }
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), sin.atan2(cos));
    Ok(isometry(r, ct - r * cs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::Point3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    fn cloud(n: usize, seed: u64) -> Vec<Vector3<f64>> {
        let mut rng = Pcg64::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-10.0..10.0),
                    rng.random_range(-2.0..2.0),
                )
            })
            .collect()
    }

    fn known() -> Isometry3<f64> {
        Isometry3::new(Vector3::new(1.5, -2.0, 0.3), Vector3::new(0.1, -0.2, 0.7))
    }

    fn moved(t: &Isometry3<f64>, p: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        p.iter()
            .map(|v| t.transform_point(&Point3::from(*v)).coords)
            .collect()
    }

    #[test]
    fn recovers_exact_transform_without_noise() {
        let s = cloud(50, 1);
        let t = known();
        let got = rigid_transform(&s, &moved(&t, &s)).unwrap();
        assert_relative_eq!(got.to_homogeneous(), t.to_homogeneous(), epsilon = 1e-10);
    }

    #[test]
    fn three_points_suffice_and_two_are_refused() {
        let s = cloud(3, 2);
        let t = known();
        let got = rigid_transform(&s, &moved(&t, &s)).unwrap();
        assert_relative_eq!(got.to_homogeneous(), t.to_homogeneous(), epsilon = 1e-9);
        let err = rigid_transform(&s[..2], &s[..2]).unwrap_err();
        assert_eq!(err.to_string(), "source: 2 points, at least 3 needed");
    }

    #[test]
    fn gaussian_noise_stays_within_tolerance() {
        // 1000 points spread over 20 m with σ = 2 cm: rotation error ~ σ/(spread·√n) ≪ 0.01°
        let s = cloud(1000, 3);
        let t = known();
        let mut rng = Pcg64::seed_from_u64(4);
        let mut g = || {
            let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-12), rng.random());
            0.02 * (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
        };
        let d: Vec<_> = moved(&t, &s)
            .iter()
            .map(|p| p + Vector3::new(g(), g(), g()))
            .collect();
        let got = rigid_transform(&s, &d).unwrap();
        let err = got.inverse() * t;
        assert!(
            err.rotation.angle().to_degrees() < 0.01,
            "{}",
            err.rotation.angle()
        );
        assert!(
            err.translation.vector.norm() < 0.005,
            "{}",
            err.translation.vector.norm()
        );
    }

    #[test]
    fn yaw_only_recovers_yaw() {
        let s = cloud(40, 5);
        let t = Isometry3::new(Vector3::new(3.0, 1.0, -0.2), Vector3::new(0.0, 0.0, 0.9));
        let got = rigid_transform_yaw(&s, &moved(&t, &s)).unwrap();
        assert_relative_eq!(got.rotation.angle(), 0.9, epsilon = 1e-10);
        assert_relative_eq!(got.to_homogeneous(), t.to_homogeneous(), epsilon = 1e-10);
        // two points fix yaw and translation
        let got2 = rigid_transform_yaw(&s[..2], &moved(&t, &s[..2])).unwrap();
        assert_relative_eq!(got2.to_homogeneous(), t.to_homogeneous(), epsilon = 1e-9);
    }

    #[test]
    fn mirrored_target_still_gives_a_proper_rotation() {
        // the best orthogonal map onto a mirror image is the reflection itself; Kabsch must
        // flip the weakest axis and return det +1 instead
        // each point with its mirror image, so Σxz = Σyz = 0 and the answer is exactly I
        let mut s = cloud(15, 6);
        s.extend(s.clone().iter().map(|p| Vector3::new(p.x, p.y, -p.z)));
        let d: Vec<_> = s.iter().map(|p| Vector3::new(p.x, p.y, -p.z)).collect();
        let got = rigid_transform(&s, &d).unwrap();
        let r = got.rotation.to_rotation_matrix();
        assert_relative_eq!(r.matrix().determinant(), 1.0, epsilon = 1e-12);
        assert_relative_eq!(
            r.matrix() * r.matrix().transpose(),
            Matrix3::identity(),
            epsilon = 1e-12
        );
        // z spans least, so the best proper fit is the identity
        assert!(got.rotation.angle() < 1e-9, "{}", got.rotation.angle());
    }
}
