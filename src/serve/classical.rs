//! `detector=` on `POST /v1/detect`: a classical baseline (ISS, Harris-3D, SIFT-3D) run on the
//! same checked job as USIP, so a viewer can put both side by side on one scan. The detectors
//! and their settings are those `usip eval` runs (the paper's, on the 0.2 m voxel cloud of
//! 16,384 points), their sigma `1 / (1 + response)`.

use serde::Deserialize;
use tokio::time::Instant;

use super::ServeError;
use super::admission::Permit;
use super::deadline::Deadline;
use super::engine::{Detection, Job};

/// Which detector answers a detection; USIP (the served model) unless the query names another.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectorChoice {
    #[default]
    Usip,
    Iss,
    Harris3d,
    Sift3d,
}

impl DetectorChoice {
    /// The name in the query, the answer and `usip eval`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Usip => "usip",
            Self::Iss => "iss",
            Self::Harris3d => "harris3d",
            Self::Sift3d => "sift3d",
        }
    }
}

/// Runs a classical detector on tokio's blocking pool under the request's permit, which stays
/// held until the computation ends (so `--max-concurrent` counts it even past a deadline).
pub async fn detect(
    choice: DetectorChoice,
    permit: Permit,
    job: Job,
    deadline: Deadline,
) -> Result<Detection, ServeError> {
    if choice == DetectorChoice::Usip {
        return Err(ServeError::Internal(
            "USIP runs in the engine, not as a classical detector".into(),
        ));
    }
    if job.options.descriptor.is_some() {
        return Err(ServeError::Malformed {
            field: "descriptor".into(),
            detail: format!(
                "descriptors are served for USIP keypoints only; drop descriptor or detector={}",
                choice.name()
            ),
        });
    }
    let detector = crate::eval::detector_by_name(choice.name(), None)
        .map_err(|e| ServeError::Internal(e.to_string()))?;
    let submitted = Instant::now();
    let reply_by = deadline.reply_by();
    let task = tokio::task::spawn_blocking(move || {
        let _held = permit;
        let started = Instant::now();
        // A request whose time ran out while it waited for a thread is not computed.
        if started >= reply_by {
            return None;
        }
        let queue_seconds = (started - submitted).as_secs_f64();
        Some(
            detector
                .detect(&job.cloud, &job.options)
                .map(|keypoints| Detection {
                    keypoints,
                    queue_seconds,
                    batch_clouds: 1,
                }),
        )
    });
    let expired = || ServeError::DeadlineExceeded {
        budget_ms: deadline.budget_ms(),
        stage: "running the classical detector",
    };
    match tokio::time::timeout_at(reply_by, task).await {
        Err(_) | Ok(Ok(None)) => Err(expired()),
        Ok(Err(e)) => Err(ServeError::Internal(format!(
            "the {} task failed: {e}",
            choice.name()
        ))),
        Ok(Ok(Some(result))) => result.map_err(|e| ServeError::from_detect(e, "body")),
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::time::Duration;

    use super::super::admission::Admission;
    use super::super::health::Readiness;
    use super::super::pace::Pace;
    use super::*;
    use crate::cloud::PointCloud;
    use crate::detect::DetectOptions;

    #[test]
    fn names_parse_from_the_query_and_match_the_eval_names() {
        for (name, choice) in [
            ("usip", DetectorChoice::Usip),
            ("iss", DetectorChoice::Iss),
            ("harris3d", DetectorChoice::Harris3d),
            ("sift3d", DetectorChoice::Sift3d),
        ] {
            let parsed: std::collections::HashMap<String, DetectorChoice> =
                serde_urlencoded::from_str(&format!("d={name}")).unwrap();
            assert_eq!(parsed["d"], choice);
            assert_eq!(choice.name(), name);
            assert!(crate::eval::DETECTOR_NAMES.contains(&name));
        }
        assert!(
            serde_urlencoded::from_str::<std::collections::HashMap<String, DetectorChoice>>(
                "d=sift"
            )
            .is_err()
        );
    }

    /// A plane with a bump: ISS finds the bump's corners, and the count is exactly k.
    fn job(k: usize) -> Job {
        let mut points = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let (x, y) = (i as f32 * 0.25, j as f32 * 0.25);
                let z = if (4.0..6.0).contains(&x) && (4.0..6.0).contains(&y) {
                    1.0
                } else {
                    0.0
                };
                points.push([x, y, z]);
            }
        }
        Job {
            cloud: PointCloud::new(points),
            options: DetectOptions {
                keypoint_count: k,
                ..Default::default()
            },
        }
    }

    async fn admission() -> Admission {
        let readiness = Arc::new(Readiness::new().await);
        readiness.set_serving().await;
        let gauge = prometheus::IntGauge::new("in_flight", "test").unwrap();
        Admission::new(4, readiness, gauge, Arc::new(Pace::new(1)))
    }

    #[tokio::test]
    async fn runs_off_the_runtime_with_exactly_k_keypoints_and_holds_the_permit() {
        let admission = admission().await;
        let deadline = Deadline::after(Instant::now(), Duration::from_secs(60));
        let permit = admission.try_acquire(1, &deadline).unwrap();
        let d = detect(DetectorChoice::Iss, permit, job(12), deadline)
            .await
            .unwrap();
        assert_eq!(d.keypoints.points.len(), 12);
        assert!(d.keypoints.proposals >= 1, "ISS finds the bump");
        assert!(
            d.keypoints
                .points
                .windows(2)
                .all(|w| w[0].sigma <= w[1].sigma)
        );
        assert!(
            d.keypoints
                .points
                .iter()
                .all(|k| k.sigma > 0.0 && k.sigma <= 1.0)
        );
        assert_eq!(admission.in_flight(), 0, "the permit is back");
    }

    #[tokio::test]
    async fn an_expired_deadline_and_a_descriptor_are_refused() {
        let admission = admission().await;
        let gone = Deadline::after(Instant::now(), Duration::from_millis(1));
        tokio::time::sleep(Duration::from_millis(5)).await;
        let permit = admission
            .try_acquire(1, &Deadline::after(Instant::now(), Duration::from_secs(60)))
            .unwrap();
        let e = detect(DetectorChoice::Sift3d, permit, job(4), gone)
            .await
            .unwrap_err();
        assert_eq!(e.reason(), "deadline_exceeded");
        let deadline = Deadline::after(Instant::now(), Duration::from_secs(60));
        let permit = admission.try_acquire(1, &deadline).unwrap();
        let mut with_descriptor = job(4);
        with_descriptor.options.descriptor = Some(crate::register::DescriptorKind::Fpfh);
        let e = detect(DetectorChoice::Harris3d, permit, with_descriptor, deadline)
            .await
            .unwrap_err();
        assert!(e.to_string().contains("descriptor"), "{e}");
    }
}
