//! Protobuf bytes as gRPC delivers them (DetectRequest, DetectBatchRequest) to checked jobs.
#![no_main]

use libfuzzer_sys::fuzz_target;
use prost::Message;
use usip::serve::proto::{DetectBatchRequest, DetectRequest};
use usip::serve::request::job_from_proto;
use usip_fuzz::{check_refusal, limits, model};

fuzz_target!(|data: &[u8]| {
    let (limits, model) = (limits(), model());
    if let Ok(r) = DetectRequest::decode(data) {
        match job_from_proto(&limits, &model, r.cloud, r.options) {
            Ok(job) => assert!(job.cloud.len() <= limits.max_points),
            Err(e) => check_refusal(&e),
        }
    }
    if let Ok(batch) = DetectBatchRequest::decode(data) {
        for r in batch.requests {
            if let Err(e) = job_from_proto(&limits, &model, r.cloud, r.options) {
                check_refusal(&e);
            }
        }
    }
});
