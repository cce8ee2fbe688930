//! What the PCD and PLY codecs share: scalar types, fixed-size binary records, header lines
//! and the x y z [intensity] data section both writers emit.

use super::{CloudError, PointCloud};

/// A numeric type a PCD field or a PLY property is stored as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    pub(crate) fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    /// A PCD `TYPE` letter with its `SIZE`.
    pub(crate) fn from_pcd(kind: &str, size: usize) -> Option<Self> {
        Some(match (kind, size) {
            ("F", 4) => Self::F32,
            ("F", 8) => Self::F64,
            ("I", 1) => Self::I8,
            ("I", 2) => Self::I16,
            ("I", 4) => Self::I32,
            ("I", 8) => Self::I64,
            ("U", 1) => Self::U8,
            ("U", 2) => Self::U16,
            ("U", 4) => Self::U32,
            ("U", 8) => Self::U64,
            _ => return None,
        })
    }

    /// A PLY type name, classic (`uchar`) or sized (`uint8`).
    pub(crate) fn from_ply(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// Decodes the little-endian value at the start of `b`; callers have checked `b` holds `size()` bytes.
    fn read_le(self, b: &[u8]) -> f32 {
        fn arr<const N: usize>(b: &[u8]) -> [u8; N] {
            b[..N]
                .try_into()
                .expect("record length checked before decoding")
        }
        match self {
            Self::I8 => b[0] as i8 as f32,
            Self::U8 => b[0] as f32,
            Self::I16 => i16::from_le_bytes(arr(b)) as f32,
            Self::U16 => u16::from_le_bytes(arr(b)) as f32,
            Self::I32 => i32::from_le_bytes(arr(b)) as f32,
            Self::U32 => u32::from_le_bytes(arr(b)) as f32,
            Self::I64 => i64::from_le_bytes(arr(b)) as f32,
            Self::U64 => u64::from_le_bytes(arr(b)) as f32,
            // Read f32 directly so values (NaN payloads included) survive bit for bit.
            Self::F32 => f32::from_le_bytes(arr(b)),
            Self::F64 => f64::from_le_bytes(arr(b)) as f32,
        }
    }
}

/// Field names accepted as intensity, in order of preference.
const INTENSITY_ALIASES: [&str; 3] = ["intensity", "reflectance", "i"];

/// Index of the column holding intensity, if any.
pub(crate) fn intensity_column<'a>(names: impl Iterator<Item = &'a str> + Clone) -> Option<usize> {
    INTENSITY_ALIASES
        .iter()
        .find_map(|alias| names.clone().position(|n| n.eq_ignore_ascii_case(alias)))
}

/// The next line from `pos` (without its `\n` or `\r\n`) and where the following one starts.
pub(crate) fn split_line(bytes: &[u8], pos: usize) -> Option<(&[u8], usize)> {
    let rest = bytes.get(pos..).filter(|r| !r.is_empty())?;
    let (line, next) = match rest.iter().position(|&b| b == b'\n') {
        Some(i) => (&rest[..i], pos + i + 1),
        None => (rest, bytes.len()),
    };
    Some((line.strip_suffix(b"\r").unwrap_or(line), next))
}

/// Non-blank lines of an ascii data section.
pub(crate) fn data_lines<'a>(
    format: &'static str,
    data: &'a [u8],
) -> Result<Vec<&'a str>, CloudError> {
    let text = std::str::from_utf8(data).map_err(|e| CloudError::Malformed {
        format,
        detail: format!("ascii data is not text (byte {})", e.valid_up_to()),
    })?;
    Ok(text.lines().filter(|l| !l.trim().is_empty()).collect())
}

/// Checks that `available` bytes hold `declared` records of `record` bytes (exactly, or at least
/// when more data may follow), before anything is allocated for them.
pub(crate) fn check_records(
    format: &'static str,
    available: usize,
    record: usize,
    declared: usize,
    exact: bool,
) -> Result<(), CloudError> {
    let fits = declared
        .checked_mul(record)
        .is_some_and(|need| need == available || (!exact && need < available));
    if fits {
        Ok(())
    } else if !available.is_multiple_of(record) {
        Err(CloudError::RecordLength {
            len: available,
            record,
        })
    } else {
        Err(CloudError::CountMismatch {
            format,
            declared,
            found: available / record,
        })
    }
}

/// Where x, y, z and intensity sit in a fixed-size binary record.
pub(crate) struct Slots {
    pub xyz: [(usize, Scalar); 3],
    pub intensity: Option<(usize, Scalar)>,
}

/// Decodes `n` records from `data`, which `check_records` has shown holds them.
pub(crate) fn decode_records(data: &[u8], record: usize, n: usize, slots: &Slots) -> PointCloud {
    let get = |rec: &[u8], (off, s): (usize, Scalar)| s.read_le(&rec[off..]);
    let records = data.chunks_exact(record).take(n);
    let points = records
        .clone()
        .map(|r| slots.xyz.map(|slot| get(r, slot)))
        .collect();
    let intensity = slots
        .intensity
        .map(|slot| records.map(|r| get(r, slot)).collect());
    PointCloud { points, intensity }
}

/// Parses one ascii value; skipped fields are never parsed.
pub(crate) fn parse_value(
    format: &'static str,
    line: usize,
    token: &str,
) -> Result<f32, CloudError> {
    token.parse().map_err(|_| CloudError::Malformed {
        format,
        detail: format!("data line {line}: {token:?} is not a number"),
    })
}

/// Appends x y z [intensity] per point as f32, one text line or one little-endian record each.
pub(crate) fn encode_points(out: &mut Vec<u8>, cloud: &PointCloud, ascii: bool) {
    use std::io::Write;
    for (i, p) in cloud.points.iter().enumerate() {
        // A cloud whose intensity is shorter than its points gets 0, as kitti_bin writes.
        let r = cloud
            .intensity
            .as_ref()
            .map(|v| v.get(i).copied().unwrap_or(0.0));
        let values = p.iter().copied().chain(r);
        if ascii {
            let line: Vec<String> = values.map(|v| v.to_string()).collect();
            // Writing into a Vec cannot fail.
            let _ = writeln!(out, "{}", line.join(" "));
        } else {
            values.for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
        }
    }
}

/// Size in bytes of one written record.
pub(crate) fn written_record(cloud: &PointCloud) -> usize {
    4 * (3 + usize::from(cloud.intensity.is_some()))
}
