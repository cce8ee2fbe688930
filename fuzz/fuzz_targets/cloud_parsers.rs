//! KITTI .bin, PCD and PLY parsers and the PointCloud2 conversion: any bytes give a cloud or a
//! typed error, never a panic or an allocation a lying header asked for; a parsed cloud survives
//! a write and re-read.
#![no_main]

use libfuzzer_sys::fuzz_target;
use usip::cloud::pointcloud2::{self, PointCloud2, PointField};
use usip::cloud::{self, CloudFormat};

/// More points than the fuzzer's inputs (at most 1 MB) can hold at 4 bytes a coordinate.
const MAX_POINTS: usize = 1 << 20;

fuzz_target!(|data: &[u8]| {
    let Some((&selector, bytes)) = data.split_first() else {
        return;
    };
    let format = match selector % 4 {
        0 => CloudFormat::KittiBin,
        1 => CloudFormat::Pcd,
        2 => CloudFormat::Ply,
        _ => return pointcloud2_round_trip(bytes),
    };
    if let Ok(parsed) = cloud::from_bytes(bytes, format) {
        let again = cloud::from_bytes(&cloud::to_bytes(&parsed, format), format)
            .expect("a cloud this parser read must read back after writing");
        assert_eq!(again.len(), parsed.len());
    }
});

/// A message from the bytes: height, width, point_step, row_step (u16 LE each), flags, a field
/// count (0 to 6), 4 bytes a field (name, offset, datatype, count), then the data.
fn message(bytes: &[u8]) -> Option<PointCloud2> {
    const NAMES: [&str; 6] = ["x", "y", "z", "intensity", "i", "rgb"];
    let (head, rest) = bytes.split_first_chunk::<10>()?;
    let word = |k: usize| u32::from(u16::from_le_bytes([head[2 * k], head[2 * k + 1]]));
    let (flags, n) = (head[8], usize::from(head[9] % 7));
    let (fields, data) = rest.split_at_checked(4 * n)?;
    let fields = fields
        .chunks_exact(4)
        .map(|f| PointField {
            name: NAMES[usize::from(f[0]) % NAMES.len()].into(),
            offset: f[1].into(),
            datatype: f[2] % 10,
            count: u32::from(f[3] % 4),
        })
        .collect();
    let (width, point_step) = (word(1), word(2));
    // Flag bits 2 and 3 derive row_step and height from the rest, so consistent messages are common.
    let row_step = if flags & 2 != 0 {
        point_step.saturating_mul(width)
    } else {
        word(3)
    };
    let height = match (flags & 4 != 0, row_step) {
        (true, r) if r > 0 => u32::try_from(data.len() / r as usize).unwrap_or(u32::MAX),
        _ => word(0),
    };
    Some(PointCloud2 {
        height,
        width,
        fields,
        is_bigendian: flags & 1 != 0,
        point_step,
        row_step,
        data: data.to_vec(),
        is_dense: flags & 8 != 0,
    })
}

fn pointcloud2_round_trip(bytes: &[u8]) {
    let Some(msg) = message(bytes) else {
        return;
    };
    if let Ok(parsed) = pointcloud2::to_cloud(&msg, MAX_POINTS) {
        let again = pointcloud2::to_cloud(&pointcloud2::from_cloud(&parsed), MAX_POINTS)
            .expect("a cloud read from a PointCloud2 must read back after conversion");
        assert_eq!(again.len(), parsed.len());
    }
}
