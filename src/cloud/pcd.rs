//! PCD (Point Cloud Library) files: versions 0.5 to 0.7, DATA ascii and binary.
//!
//! Fields x, y, z are required, intensity (or `reflectance`, `i`) is optional; fields may come in
//! any order with any SIZE/TYPE/COUNT, and fields not needed are skipped.
//!
//! Written here rather than taken from a crate: a server must bound every allocation by the
//! bytes actually received, never by a header's POINTS or WIDTH (a 40-byte body can claim 10^12
//! points), and must refuse malformed input with an error rather than a panic; the fuzz targets (`fuzz/fuzz_targets/cloud_parsers.rs`) hold this
//! parser to both, and a crate would have to pass them too.

use super::layout::{self, Scalar, Slots};
use super::{CloudError, PointCloud};

const FORMAT: &str = "PCD";

/// How `to_bytes` encodes the point data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
}

struct Field {
    name: String,
    scalar: Scalar,
    count: usize,
}

struct Header {
    fields: Vec<Field>,
    points: usize,
    binary: bool,
}

fn malformed(detail: impl Into<String>) -> CloudError {
    CloudError::Malformed {
        format: FORMAT,
        detail: detail.into(),
    }
}

/// Header values as written, before they are checked against each other.
#[derive(Default)]
struct RawHeader {
    names: Option<Vec<String>>,
    sizes: Option<Vec<usize>>,
    types: Option<Vec<String>>,
    counts: Option<Vec<usize>>,
    width: Option<usize>,
    height: Option<usize>,
    points: Option<usize>,
}

/// Parses the header; returns it with the offset where the data starts.
fn parse_header(bytes: &[u8]) -> Result<(Header, usize), CloudError> {
    let mut raw = RawHeader::default();
    let (mut pos, mut line_no) = (0, 0);
    while let Some((line, next)) = layout::split_line(bytes, pos) {
        pos = next;
        line_no += 1;
        let line = std::str::from_utf8(line)
            .map_err(|_| malformed(format!("header line {line_no} is not text")))?
            .trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |what: &str| malformed(format!("header line {line_no} ({line:?}): {what}"));
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        let numbers = || -> Result<Vec<usize>, CloudError> {
            rest.iter()
                .map(|w| w.parse().map_err(|_| bad("expected whole numbers")))
                .collect()
        };
        let number = || match numbers()?.as_slice() {
            [n] => Ok(*n),
            _ => Err(bad("expected one whole number")),
        };
        match key.as_str() {
            "VERSION" => match rest.as_slice() {
                [v] if ["0.5", "0.6", "0.7", ".5", ".6", ".7"].contains(v) => {}
                _ => {
                    return Err(CloudError::Unsupported {
                        format: FORMAT,
                        detail: format!("VERSION {}", rest.join(" ")),
                    });
                }
            },
            // Version 0.5 called the field list COLUMNS.
            "FIELDS" | "COLUMNS" => raw.names = Some(rest.iter().map(|s| s.to_string()).collect()),
            "SIZE" => raw.sizes = Some(numbers()?),
            "TYPE" => raw.types = Some(rest.iter().map(|s| s.to_ascii_uppercase()).collect()),
            "COUNT" => raw.counts = Some(numbers()?),
            "WIDTH" => raw.width = Some(number()?),
            "HEIGHT" => raw.height = Some(number()?),
            "POINTS" => raw.points = Some(number()?),
            // The sensor pose is not part of a PointCloud.
            "VIEWPOINT" => {}
            "DATA" => {
                let binary = match rest.as_slice() {
                    ["ascii"] => false,
                    ["binary"] => true,
                    ["binary_compressed"] => {
                        return Err(CloudError::Unsupported {
                            format: FORMAT,
                            detail: "DATA binary_compressed".into(),
                        });
                    }
                    _ => return Err(bad("expected ascii, binary or binary_compressed")),
                };
                return Ok((build_header(raw, binary)?, pos));
            }
            _ => return Err(bad("unknown keyword")),
        }
    }
    Err(malformed("header has no DATA line"))
}

/// Checks header values against each other; absent SIZE, TYPE, COUNT default to 4, F, 1 as in 0.5.
fn build_header(raw: RawHeader, binary: bool) -> Result<Header, CloudError> {
    let names = raw
        .names
        .ok_or_else(|| malformed("header has no FIELDS line"))?;
    let n = names.len();
    let sizes = raw.sizes.unwrap_or_else(|| vec![4; n]);
    let types = raw.types.unwrap_or_else(|| vec!["F".into(); n]);
    let counts = raw.counts.unwrap_or_else(|| vec![1; n]);
    for (key, len) in [
        ("SIZE", sizes.len()),
        ("TYPE", types.len()),
        ("COUNT", counts.len()),
    ] {
        if len != n {
            return Err(malformed(format!("{key} has {len} entries for {n} fields")));
        }
    }
    let mut fields = Vec::with_capacity(n);
    for (((name, size), kind), count) in names.into_iter().zip(sizes).zip(types).zip(counts) {
        let scalar = Scalar::from_pcd(&kind, size).ok_or_else(|| CloudError::Unsupported {
            format: FORMAT,
            detail: format!("field {name} has TYPE {kind} SIZE {size}"),
        })?;
        if count == 0 {
            return Err(malformed(format!("field {name} has COUNT 0")));
        }
        fields.push(Field {
            name,
            scalar,
            count,
        });
    }
    let points = match (raw.points, raw.width) {
        (Some(points), Some(width)) => {
            let height = raw.height.unwrap_or(1);
            if width.checked_mul(height) != Some(points) {
                return Err(malformed(format!(
                    "WIDTH {width} x HEIGHT {height} is not POINTS {points}"
                )));
            }
            points
        }
        (Some(points), None) => points,
        (None, Some(width)) => width
            .checked_mul(raw.height.unwrap_or(1))
            .ok_or_else(|| malformed("WIDTH x HEIGHT overflows"))?,
        (None, None) => return Err(malformed("header has neither POINTS nor WIDTH")),
    };
    Ok(Header {
        fields,
        points,
        binary,
    })
}

/// Parses a PCD file; coordinates are not checked for finiteness here (see `cloud::from_bytes`).
pub fn from_bytes(bytes: &[u8]) -> Result<PointCloud, CloudError> {
    let (header, start) = parse_header(bytes)?;
    let data = &bytes[start..];
    let fields = &header.fields;
    let single = |i: usize| {
        if fields[i].count == 1 {
            Ok(i)
        } else {
            Err(malformed(format!(
                "field {} has COUNT {}; expected 1",
                fields[i].name, fields[i].count
            )))
        }
    };
    let find = |field: &'static str| {
        let i = fields
            .iter()
            .position(|f| f.name.eq_ignore_ascii_case(field))
            .ok_or(CloudError::MissingField {
                format: FORMAT,
                field,
            })?;
        single(i)
    };
    let xyz = [find("x")?, find("y")?, find("z")?];
    let intensity = layout::intensity_column(fields.iter().map(|f| f.name.as_str()))
        .map(single)
        .transpose()?;
    // Offsets are summed with overflow checks: a hostile COUNT must not wrap around.
    let mut bytes_at = Vec::with_capacity(fields.len() + 1);
    let mut tokens_at = Vec::with_capacity(fields.len() + 1);
    let (mut b, mut t) = (0usize, 0usize);
    for f in fields {
        bytes_at.push(b);
        tokens_at.push(t);
        b = f
            .scalar
            .size()
            .checked_mul(f.count)
            .and_then(|s| s.checked_add(b))
            .ok_or_else(|| malformed("record size overflows"))?;
        t = t
            .checked_add(f.count)
            .ok_or_else(|| malformed("record size overflows"))?;
    }
    if header.binary {
        layout::check_records(FORMAT, data.len(), b, header.points, true)?;
        let slot = |i: usize| (bytes_at[i], fields[i].scalar);
        let slots = Slots {
            xyz: xyz.map(slot),
            intensity: intensity.map(slot),
        };
        Ok(layout::decode_records(data, b, header.points, &slots))
    } else {
        decode_ascii(
            data,
            header.points,
            t,
            xyz.map(|i| tokens_at[i]),
            intensity.map(|i| tokens_at[i]),
        )
    }
}

/// Decodes `n` lines of `per_line` values, reading x, y, z and intensity at the given token indices.
fn decode_ascii(
    data: &[u8],
    n: usize,
    per_line: usize,
    xyz: [usize; 3],
    intensity: Option<usize>,
) -> Result<PointCloud, CloudError> {
    let lines = layout::data_lines(FORMAT, data)?;
    if lines.len() != n {
        return Err(CloudError::CountMismatch {
            format: FORMAT,
            declared: n,
            found: lines.len(),
        });
    }
    let mut points = Vec::with_capacity(n);
    let mut values = intensity.map(|_| Vec::with_capacity(n));
    // Not sized by per_line: a hostile COUNT must not reserve memory.
    let mut tokens = Vec::new();
    for (k, line) in lines.iter().enumerate() {
        tokens.clear();
        tokens.extend(line.split_whitespace());
        if tokens.len() != per_line {
            return Err(malformed(format!(
                "data line {} has {} values; expected {per_line}",
                k + 1,
                tokens.len()
            )));
        }
        let value = |t: usize| layout::parse_value(FORMAT, k + 1, tokens[t]);
        points.push([value(xyz[0])?, value(xyz[1])?, value(xyz[2])?]);
        if let (Some(v), Some(t)) = (values.as_mut(), intensity) {
            v.push(value(t)?);
        }
    }
    Ok(PointCloud {
        points,
        intensity: values,
    })
}

/// Encodes x y z [intensity] as F4 fields, an unorganised cloud (HEIGHT 1).
pub fn to_bytes(cloud: &PointCloud, encoding: PcdEncoding) -> Vec<u8> {
    let (fields, size, kind, count) = if cloud.intensity.is_some() {
        ("x y z intensity", "4 4 4 4", "F F F F", "1 1 1 1")
    } else {
        ("x y z", "4 4 4", "F F F", "1 1 1")
    };
    let n = cloud.len();
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
    };
    let header = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n\
         TYPE {kind}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    );
    let mut out = Vec::with_capacity(header.len() + n * layout::written_record(cloud));
    out.extend_from_slice(header.as_bytes());
    layout::encode_points(&mut out, cloud, encoding == PcdEncoding::Ascii);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_clouds::{assert_same_bits, clouds};

    #[test]
    fn round_trips_every_encoding_bit_for_bit() {
        for cloud in clouds() {
            for enc in [PcdEncoding::Ascii, PcdEncoding::Binary] {
                let back = from_bytes(&to_bytes(&cloud, enc)).unwrap();
                assert_same_bits(&cloud, &back);
            }
        }
    }

    #[test]
    fn reads_shuffled_fields_with_unknown_ones_and_mixed_types() {
        let ascii = b"# written by hand\nVERSION .7\nFIELDS rgb z normal reflectance x y\n\
            SIZE 4 8 4 2 4 1\nTYPE U F F U I I\nCOUNT 1 1 3 1 1 1\nWIDTH 2\nHEIGHT 1\n\
            VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n\
            4278190080 3.5 0 0 1 7 -2 5\n\n0 -0.25 1 2 3 65535 40 -128\n";
        let cloud = from_bytes(ascii).unwrap();
        assert_eq!(cloud.points, vec![[-2.0, 5.0, 3.5], [40.0, -128.0, -0.25]]);
        assert_eq!(cloud.intensity, Some(vec![7.0, 65535.0]));

        // The same layout in binary: record = 4 + 8 + 12 + 2 + 4 + 1 = 31 bytes.
        let mut bin = b"VERSION 0.6\nFIELDS rgb z normal reflectance x y\nSIZE 4 8 4 2 4 1\n\
            TYPE U F F U I I\nCOUNT 1 1 3 1 1 1\nPOINTS 2\nDATA binary\n"
            .to_vec();
        for (z, r, x, y) in [(3.5f64, 7u16, -2i32, 5i8), (-0.25, 65535, 40, -128)] {
            bin.extend_from_slice(&0xff00_0000u32.to_le_bytes());
            bin.extend_from_slice(&z.to_le_bytes());
            bin.extend_from_slice(&[0u8; 12]);
            bin.extend_from_slice(&r.to_le_bytes());
            bin.extend_from_slice(&x.to_le_bytes());
            bin.extend_from_slice(&y.to_le_bytes());
        }
        assert_eq!(from_bytes(&bin).unwrap(), cloud);
    }

    #[test]
    fn reads_version_0_5_without_type_or_count() {
        let file = b"VERSION .5\nCOLUMNS x y z i\nSIZE 4 4 4 4\nPOINTS 1\nDATA ascii\n1 2 3 0.5\n";
        let cloud = from_bytes(file).unwrap();
        assert_eq!(cloud.points, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(cloud.intensity, Some(vec![0.5]));
    }

    fn binary_cloud() -> Vec<u8> {
        let cloud = PointCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        to_bytes(&cloud, PcdEncoding::Binary)
    }

    #[test]
    fn truncated_binary_is_a_record_length_error() {
        let file = binary_cloud();
        let err = from_bytes(&file[..file.len() - 3]).unwrap_err();
        assert_eq!(
            err,
            CloudError::RecordLength {
                len: 21,
                record: 12
            }
        );
    }

    #[test]
    fn points_disagreeing_with_data_is_a_count_mismatch() {
        let file = binary_cloud();
        let err = from_bytes(&file[..file.len() - 12]).unwrap_err();
        let want = CloudError::CountMismatch {
            format: FORMAT,
            declared: 2,
            found: 1,
        };
        assert_eq!(err, want);
        let ascii = b"FIELDS x y z\nPOINTS 3\nDATA ascii\n1 2 3\n4 5 6\n";
        let err = from_bytes(ascii).unwrap_err();
        assert!(matches!(
            err,
            CloudError::CountMismatch {
                declared: 3,
                found: 2,
                ..
            }
        ));
    }

    #[test]
    fn a_lying_points_count_allocates_nothing() {
        for data in ["binary", "ascii"] {
            let file = format!("FIELDS x y z\nPOINTS 4000000000000\nDATA {data}\n1 2 3\n");
            let err = from_bytes(file.as_bytes()).unwrap_err();
            assert!(
                matches!(
                    err,
                    CloudError::CountMismatch { .. } | CloudError::RecordLength { .. }
                ),
                "{err}"
            );
        }
        // Overflowing the record size is refused too.
        let file = b"FIELDS x y z w\nCOUNT 1 1 1 4611686018427387904\nPOINTS 1\nDATA binary\n";
        assert!(matches!(
            from_bytes(file),
            Err(CloudError::Malformed { .. })
        ));
        let file =
            b"FIELDS x y z w\nCOUNT 1 1 1 2305843009213693952\nPOINTS 1\nDATA ascii\n1 2 3 4\n";
        assert!(matches!(
            from_bytes(file),
            Err(CloudError::Malformed { .. })
        ));
    }

    #[test]
    fn missing_field_is_named() {
        let file = b"FIELDS x z intensity\nPOINTS 1\nDATA ascii\n1 2 3\n";
        let err = from_bytes(file).unwrap_err();
        assert_eq!(
            err,
            CloudError::MissingField {
                format: FORMAT,
                field: "y"
            }
        );
    }

    #[test]
    fn unsupported_variants_are_named() {
        let file = b"FIELDS x y z\nPOINTS 1\nDATA binary_compressed\n\x10\0\0\0";
        match from_bytes(file).unwrap_err() {
            CloudError::Unsupported { format, detail } => {
                assert_eq!(format, "PCD");
                assert!(detail.contains("binary_compressed"), "{detail}");
            }
            other => panic!("expected Unsupported, got {other}"),
        }
        let half = b"FIELDS x y z\nSIZE 2 2 2\nTYPE F F F\nPOINTS 0\nDATA binary\n";
        assert!(matches!(
            from_bytes(half),
            Err(CloudError::Unsupported { .. })
        ));
        let future = b"VERSION 0.8\nFIELDS x y z\nPOINTS 0\nDATA ascii\n";
        assert!(matches!(
            from_bytes(future),
            Err(CloudError::Unsupported { .. })
        ));
    }

    #[test]
    fn bad_header_lines_are_named() {
        let cases: [(&[u8], &str); 6] = [
            (b"FIELDS x y z\nPOINTS many\nDATA ascii\n", "line 2"),
            (b"FIELDS x y z\nBOGUS 1\nPOINTS 0\nDATA ascii\n", "BOGUS"),
            (
                b"FIELDS x y z\nSIZE 4 4\nPOINTS 0\nDATA ascii\n",
                "SIZE has 2 entries",
            ),
            (
                b"FIELDS x y z\nWIDTH 2\nHEIGHT 2\nPOINTS 3\nDATA ascii\n",
                "WIDTH 2 x HEIGHT 2",
            ),
            (b"FIELDS x y z\nPOINTS 0\n", "no DATA"),
            (
                b"FIELDS x y z\nPOINTS 1\nDATA ascii\n1 2 three\n",
                "\"three\"",
            ),
        ];
        for (file, needle) in cases {
            match from_bytes(file) {
                Err(CloudError::Malformed { detail, .. }) => {
                    assert!(detail.contains(needle), "{detail:?} lacks {needle:?}")
                }
                other => panic!("expected Malformed naming {needle:?}, got {other:?}"),
            }
        }
    }
}
