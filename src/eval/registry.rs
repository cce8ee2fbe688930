use std::path::Path;

use super::EvalError;
use crate::classical::{ClassicalConfig, Harris3d, Iss, RandomDetector, RandomSource, Sift3d};
use crate::detect::Detector;

/// Every name [`detector_by_name`] knows, in the order tables list them.
pub const DETECTOR_NAMES: &[&str] = &["usip", "iss", "harris3d", "sift3d", "random", "random-raw"];

/// Builds a detector from its command-line name; `model_path` is the USIP model directory
/// (default: the shipped model).
/// Classical detectors use the paper's parameters on 16,384-point clouds.
pub fn detector_by_name(
    name: &str,
    model_path: Option<&Path>,
) -> Result<Box<dyn Detector>, EvalError> {
    let config = ClassicalConfig::default();
    match name {
        "usip" => {
            let dir = model_path
                .map(Path::to_path_buf)
                .unwrap_or_else(crate::model::default_model_dir);
            crate::detect::UsipDetector::load(&dir)
                .map(|d| Box::new(d) as Box<dyn Detector>)
                .map_err(|e| EvalError::Unavailable {
                    name: name.into(),
                    reason: e.to_string(),
                })
        }
        "iss" => Ok(Box::new(Iss {
            config,
            ..Default::default()
        })),
        "harris3d" => Ok(Box::new(Harris3d {
            config,
            ..Default::default()
        })),
        "sift3d" => Ok(Box::new(Sift3d {
            config,
            ..Default::default()
        })),
        "random" => Ok(Box::new(RandomDetector::new(
            config,
            RandomSource::Prepared,
        ))),
        "random-raw" => Ok(Box::new(RandomDetector::new(config, RandomSource::Raw))),
        other => Err(EvalError::UnknownDetector {
            name: other.into(),
            known: DETECTOR_NAMES.join(", "),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_unknown_is_an_error() {
        for name in DETECTOR_NAMES.iter().filter(|n| **n != "usip") {
            assert_eq!(detector_by_name(name, None).unwrap().name(), *name);
        }
        assert!(matches!(
            detector_by_name("usip", Some(Path::new("/nonexistent/model"))),
            Err(EvalError::Unavailable { .. })
        ));
        assert!(matches!(
            detector_by_name("sift", None),
            Err(EvalError::UnknownDetector { .. })
        ));
    }
}
