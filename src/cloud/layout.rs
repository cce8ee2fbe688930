//! What the PCD, PLY and PointCloud2 codecs share: scalar types, byte orders, fixed-size binary
//! records, header lines and the x y z [intensity] data section the writers emit.

use super::{CloudError, PointCloud};

/// The byte order of binary data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Endian {
    Little,
    Big,
}

/// How a data section is stored: text lines, or fixed-size binary records.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Body {
    Ascii,
    Binary(Endian),
}

/// A numeric type a PCD field, a PLY property or a PointCloud2 field is stored as.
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

    /// Decodes the value at the start of `b` in byte order `endian`; callers have checked `b`
    /// holds `size()` bytes.
    pub(crate) fn read(self, b: &[u8], endian: Endian) -> f32 {
        // Big-endian bytes are reversed here so one set of decoders serves both orders.
        fn arr<const N: usize>(b: &[u8], endian: Endian) -> [u8; N] {
            let mut a: [u8; N] = b[..N]
                .try_into()
                .expect("record length checked before decoding");
            if endian == Endian::Big {
                a.reverse();
            }
            a
        }
        match self {
            Self::I8 => b[0] as i8 as f32,
            Self::U8 => b[0] as f32,
            Self::I16 => i16::from_le_bytes(arr(b, endian)) as f32,
            Self::U16 => u16::from_le_bytes(arr(b, endian)) as f32,
            Self::I32 => i32::from_le_bytes(arr(b, endian)) as f32,
            Self::U32 => u32::from_le_bytes(arr(b, endian)) as f32,
            Self::I64 => i64::from_le_bytes(arr(b, endian)) as f32,
            Self::U64 => u64::from_le_bytes(arr(b, endian)) as f32,
            // Read f32 directly so values (NaN payloads included) survive bit for bit.
            Self::F32 => f32::from_le_bytes(arr(b, endian)),
            Self::F64 => f64::from_le_bytes(arr(b, endian)) as f32,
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
pub(crate) fn decode_records(
    data: &[u8],
    record: usize,
    n: usize,
    slots: &Slots,
    endian: Endian,
) -> PointCloud {
    let get = |rec: &[u8], (off, s): (usize, Scalar)| s.read(&rec[off..], endian);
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

/// Decodes a column of little-endian values of one type, as many as `column` holds whole.
pub(crate) fn decode_column(column: &[u8], s: Scalar) -> Vec<f32> {
    column
        .chunks_exact(s.size())
        .map(|b| s.read(b, Endian::Little))
        .collect()
}

/// Point `i`'s intensity as written: None without intensity, 0 where the values run short (as
/// kitti_bin writes).
pub(crate) fn intensity_at(cloud: &PointCloud, i: usize) -> Option<f32> {
    cloud
        .intensity
        .as_ref()
        .map(|v| v.get(i).copied().unwrap_or(0.0))
}

/// Appends x y z [intensity] per point as f32, one text line or one binary record each.
pub(crate) fn encode_points(out: &mut Vec<u8>, cloud: &PointCloud, body: Body) {
    use std::io::Write;
    for (i, p) in cloud.points.iter().enumerate() {
        let values = p.iter().copied().chain(intensity_at(cloud, i));
        match body {
            Body::Ascii => {
                let line: Vec<String> = values.map(|v| v.to_string()).collect();
                // Writing into a Vec cannot fail.
                let _ = writeln!(out, "{}", line.join(" "));
            }
            Body::Binary(Endian::Little) => {
                values.for_each(|v| out.extend_from_slice(&v.to_le_bytes()))
            }
            Body::Binary(Endian::Big) => {
                values.for_each(|v| out.extend_from_slice(&v.to_be_bytes()))
            }
        }
    }
}

/// Size in bytes of one written record.
pub(crate) fn written_record(cloud: &PointCloud) -> usize {
    4 * (3 + usize::from(cloud.intensity.is_some()))
}
