//! KITTI .bin, PCD and PLY parsers: any bytes give a cloud or a typed error, never a panic or
//! an allocation a lying header asked for; a parsed cloud survives a write and re-read.
#![no_main]

use libfuzzer_sys::fuzz_target;
use usip::cloud::{self, CloudFormat};

fuzz_target!(|data: &[u8]| {
    let Some((&selector, bytes)) = data.split_first() else {
        return;
    };
    let format = match selector % 3 {
        0 => CloudFormat::KittiBin,
        1 => CloudFormat::Pcd,
        _ => CloudFormat::Ply,
    };
    if let Ok(parsed) = cloud::from_bytes(bytes, format) {
        let again = cloud::from_bytes(&cloud::to_bytes(&parsed, format), format)
            .expect("a cloud this parser read must read back after writing");
        assert_eq!(again.len(), parsed.len());
    }
});
