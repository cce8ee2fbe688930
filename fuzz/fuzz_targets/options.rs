//! Option validation: the octet-stream endpoint's query string, and options as raw numbers.
#![no_main]

use libfuzzer_sys::fuzz_target;
use usip::detect::DetectOptions;
use usip::serve::request::BinaryParams;
use usip_fuzz::{check_refusal, model};

fuzz_target!(|data: &[u8]| {
    let max = model().max_keypoints;
    if let Ok(query) = std::str::from_utf8(data) {
        match BinaryParams::from_query(query) {
            Ok(params) => {
                if let Err(e) = params.layout() {
                    check_refusal(&e);
                }
                let _ = params.options().validate(max);
            }
            Err(e) => check_refusal(&e),
        }
    }
    if data.len() >= 12 {
        let word = |i: usize| u32::from_le_bytes(data[i..i + 4].try_into().unwrap());
        let options = DetectOptions {
            keypoint_count: word(0) as usize,
            sigma_threshold: Some(f32::from_bits(word(4))),
            nms_radius: f32::from_bits(word(8)),
            seed: 0,
        };
        if options.validate(max).is_ok() {
            let t = options.sigma_threshold.unwrap();
            assert!((1..=max).contains(&options.keypoint_count));
            assert!(t > 0.0 && t.is_finite(), "threshold {t} passed");
            assert!(options.nms_radius >= 0.0 && options.nms_radius.is_finite());
        }
    }
});
