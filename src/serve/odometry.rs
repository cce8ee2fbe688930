//! A `RegisterStream`'s state: the last good detection, the model that made it and the chain of
//! relative poses, so each cloud is registered onto the one before it and placed in the first
//! cloud's frame.

use nalgebra::Matrix4;

use super::ServeError;
use crate::detect::Keypoints;
use crate::register::Registration;

/// The poses of one stream's clouds, chained.
pub struct Odometry {
    /// The last cloud that was detected and placed: the next cloud registers onto it.
    previous: Option<Keypoints>,
    /// The served model of the chain, fixed by the cloud that started it: keypoints of two
    /// models need not correspond, so one stream registers with one.
    model: Option<String>,
    /// The previous cloud's pose in the first cloud's frame.
    pose: Matrix4<f64>,
    /// The last converged relative motion, standing in for a link that did not converge.
    motion: Matrix4<f64>,
}

/// Where a cloud landed in the chain.
#[derive(Debug, Clone, PartialEq)]
pub struct Placed {
    /// In the first cloud's frame, row-major.
    pub pose: [[f64; 4]; 4],
    /// The link took the last converged motion instead of its own registration.
    pub extrapolated: bool,
}

fn rows(m: &Matrix4<f64>) -> [[f64; 4]; 4] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

impl Default for Odometry {
    fn default() -> Self {
        Self::new()
    }
}

impl Odometry {
    pub fn new() -> Self {
        Self {
            previous: None,
            model: None,
            pose: Matrix4::identity(),
            motion: Matrix4::identity(),
        }
    }

    /// The detection the next cloud registers onto; `None` before the first cloud.
    pub fn take_previous(&mut self) -> Option<Keypoints> {
        self.previous.take()
    }

    /// Puts back the previous detection when the current cloud is skipped (its registration
    /// failed), so the next cloud registers onto the last good one.
    pub fn restore(&mut self, previous: Keypoints) {
        self.previous = Some(previous);
    }

    /// The stream's model once a cloud started the chain.
    pub fn model(&self) -> Option<&str> {
        self.model.as_deref()
    }

    /// The name a cloud asks for: its own `model` field, else the stream's, else "" (the
    /// default model).
    pub fn requested<'a>(&'a self, named: &'a str) -> &'a str {
        if named.is_empty() {
            self.model().unwrap_or("")
        } else {
            named
        }
    }

    /// Refuses a cloud whose (resolved) model is not the stream's, naming the field.
    pub fn check_model(&self, model: &str) -> Result<(), ServeError> {
        match self.model() {
            Some(chain) if chain != model => Err(ServeError::Malformed {
                field: "model".into(),
                detail: format!(
                    "{model:?} differs from this stream's model {chain:?}, set by the cloud that started it; each cloud registers onto the one before it, so a stream keeps one model (open another stream for another model)"
                ),
            }),
            _ => Ok(()),
        }
    }

    /// The first cloud, detected by `model`: the origin of the chain.
    pub fn start(&mut self, first: Keypoints, model: &str) -> Placed {
        self.previous = Some(first);
        self.model = Some(model.to_string());
        self.pose = Matrix4::identity();
        self.motion = Matrix4::identity();
        Placed {
            pose: rows(&self.pose),
            extrapolated: false,
        }
    }

    /// A later cloud registered onto the previous one (source into target): its pose is the
    /// previous pose times the motion, the registration's own when it converged.
    pub fn advance(&mut self, current: Keypoints, link: &Registration) -> Placed {
        let extrapolated = !link.converged;
        if link.converged {
            self.motion = Matrix4::from_fn(|r, c| link.transform[r][c]);
        }
        self.pose *= self.motion;
        self.previous = Some(current);
        Placed {
            pose: rows(&self.pose),
            extrapolated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn link(x: f64, yaw: f64, converged: bool) -> Registration {
        let (s, c) = yaw.sin_cos();
        Registration {
            transform: [
                [c, -s, 0.0, x],
                [s, c, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ],
            inliers: 0,
            inlier_pairs: Vec::new(),
            correspondences: 0,
            inlier_ratio: 0.0,
            iterations: 0,
            fitness: None,
            rmse: None,
            information: [[0.0; 6]; 6],
            converged,
            reason: String::new(),
            timings: Default::default(),
        }
    }

    #[test]
    fn poses_chain_and_a_failed_link_takes_the_last_motion() {
        let mut odo = Odometry::new();
        assert!(odo.take_previous().is_none());
        let p = odo.start(Keypoints::default(), "alpha");
        assert_eq!(p.pose, rows(&Matrix4::identity()));
        // 1 m forward, then a quarter turn left and 1 m forward in the turned frame
        let _ = odo.take_previous().unwrap();
        let p = odo.advance(Keypoints::default(), &link(1.0, 0.0, true));
        assert!((p.pose[0][3] - 1.0).abs() < 1e-12 && !p.extrapolated);
        let _ = odo.take_previous().unwrap();
        let p = odo.advance(
            Keypoints::default(),
            &link(1.0, std::f64::consts::FRAC_PI_2, true),
        );
        assert!((p.pose[0][3] - 2.0).abs() < 1e-12, "{:?}", p.pose);
        assert!(
            (p.pose[1][0] - 1.0).abs() < 1e-12,
            "turned left: {:?}",
            p.pose
        );
        // a link that did not converge repeats the last motion: another quarter turn, and the
        // step now runs along y
        let _ = odo.take_previous().unwrap();
        let p = odo.advance(Keypoints::default(), &link(50.0, 0.3, false));
        assert!(p.extrapolated);
        assert!((p.pose[0][3] - 2.0).abs() < 1e-12, "{:?}", p.pose);
        assert!((p.pose[1][3] - 1.0).abs() < 1e-12, "{:?}", p.pose);
        assert!(
            (p.pose[0][0] + 1.0).abs() < 1e-12,
            "half a turn: {:?}",
            p.pose
        );
    }

    #[test]
    fn the_first_cloud_fixes_the_model_and_another_is_refused_by_name() {
        let mut odo = Odometry::new();
        // before the chain starts any model goes, and an empty name is the default's
        assert_eq!(odo.requested(""), "");
        assert_eq!(odo.requested("beta"), "beta");
        assert!(odo.check_model("beta").is_ok());
        odo.start(Keypoints::default(), "alpha");
        assert_eq!(odo.model(), Some("alpha"));
        // then an empty name continues on the stream's model, and repeating it is fine
        assert_eq!(odo.requested(""), "alpha");
        assert!(odo.check_model("alpha").is_ok());
        let e = odo.check_model("beta").unwrap_err();
        assert_eq!(e.reason(), "malformed");
        assert!(
            e.to_string()
                .starts_with("model: \"beta\" differs from this stream's model \"alpha\""),
            "{e}"
        );
    }
}
