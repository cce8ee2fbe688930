//! HTTP JSON bodies (`POST /v1/detect` and `/v1/detect/batch`) to checked jobs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use usip::serve::json::{DetectBatchRequest, DetectRequest};
use usip::serve::request::{job_from_json, parse_json};
use usip_fuzz::{check_refusal, limits, model};

fuzz_target!(|data: &[u8]| {
    let (limits, model) = (limits(), model());
    match parse_json::<DetectRequest>(data) {
        Ok(request) => {
            if let Err(e) = job_from_json(&limits, &model, request) {
                check_refusal(&e);
            }
        }
        Err(e) => check_refusal(&e),
    }
    if let Ok(batch) = parse_json::<DetectBatchRequest>(data) {
        for request in batch.requests {
            if let Err(e) = job_from_json(&limits, &model, request) {
                check_refusal(&e);
            }
        }
    }
});
