//! PCD (Point Cloud Library) files: versions 0.5 to 0.7, DATA ascii, binary and
//! binary_compressed.
//!
//! Fields x, y, z are required, intensity (or `reflectance`, `i`) is optional; fields may come in
//! any order with any SIZE/TYPE/COUNT, and fields not needed are skipped. The header's
//! `VIEWPOINT tx ty tz qw qx qy qz` is checked, and its translation (the sensor origin) read by
//! [`viewpoint`]; a `PointCloud` does not carry it.
//!
//! binary_compressed is PCL's layout: after the header a u32 LE compressed size and a u32 LE
//! uncompressed size, then LZF data (see `lzf.rs`) that expands to the fields stored column by
//! column (every point's x, then every y, ...; each field SIZE x COUNT bytes a point), PCL's
//! padding fields (named `_`) left out. The uncompressed size must be POINTS x that point size
//! and at most 88 times the compressed size (the most LZF can expand), so a small body cannot
//! make the parser allocate more than 88 times what it received.
//!
//! Written here rather than taken from a crate: a server must bound every allocation by the
//! bytes actually received, never by a header's POINTS or WIDTH (a 40-byte body can claim 10^12
//! points), and must refuse malformed input with an error rather than a panic; the fuzz targets (`fuzz/fuzz_targets/cloud_parsers.rs`) hold this
//! parser to both, and a crate would have to pass them too.

use super::layout::{self, Body, Endian, Scalar, Slots};
use super::{CloudError, PointCloud, lzf};

const FORMAT: &str = "PCD";

/// How `to_bytes` encodes the point data.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    Ascii,
    Binary,
    /// PCL's LZF-compressed columns; the data must fit the format's u32 sizes (4 GiB).
    BinaryCompressed,
}

struct Field {
    name: String,
    scalar: Scalar,
    count: usize,
}

struct Header {
    fields: Vec<Field>,
    points: usize,
    data: PcdEncoding,
    /// tx ty tz qw qx qy qz, when the header has a VIEWPOINT line.
    viewpoint: Option<[f32; 7]>,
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
    viewpoint: Option<[f32; 7]>,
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
            "VIEWPOINT" => {
                let pose = parse_viewpoint(&rest)
                    .ok_or_else(|| bad("expected 7 finite numbers, tx ty tz qw qx qy qz"))?;
                raw.viewpoint = Some(pose);
            }
            "DATA" => {
                let data = match rest.as_slice() {
                    ["ascii"] => PcdEncoding::Ascii,
                    ["binary"] => PcdEncoding::Binary,
                    ["binary_compressed"] => PcdEncoding::BinaryCompressed,
                    _ => return Err(bad("expected ascii, binary or binary_compressed")),
                };
                return Ok((build_header(raw, data)?, pos));
            }
            _ => return Err(bad("unknown keyword")),
        }
    }
    Err(malformed("header has no DATA line"))
}

/// The seven numbers of a VIEWPOINT line, when there are seven and all are finite.
fn parse_viewpoint(words: &[&str]) -> Option<[f32; 7]> {
    let values: Vec<f32> = words
        .iter()
        .map(|w| w.parse().ok().filter(|v: &f32| v.is_finite()))
        .collect::<Option<_>>()?;
    values.try_into().ok()
}

/// Checks header values against each other; absent SIZE, TYPE, COUNT default to 4, F, 1 as in 0.5.
fn build_header(raw: RawHeader, data: PcdEncoding) -> Result<Header, CloudError> {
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
        data,
        viewpoint: raw.viewpoint,
    })
}

/// The sensor origin: the translation (tx, ty, tz) of the header's VIEWPOINT, None when the
/// header has none. Only the header is read (and checked); the data is not.
pub fn viewpoint(bytes: &[u8]) -> Result<Option<[f32; 3]>, CloudError> {
    let (header, _) = parse_header(bytes)?;
    Ok(header.viewpoint.map(|v| [v[0], v[1], v[2]]))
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
    match header.data {
        PcdEncoding::Binary => {
            layout::check_records(FORMAT, data.len(), b, header.points, true)?;
            let slot = |i: usize| (bytes_at[i], fields[i].scalar);
            let slots = Slots {
                xyz: xyz.map(slot),
                intensity: intensity.map(slot),
            };
            let n = header.points;
            Ok(layout::decode_records(data, b, n, &slots, Endian::Little))
        }
        PcdEncoding::BinaryCompressed => {
            decode_compressed(data, fields, header.points, xyz, intensity)
        }
        PcdEncoding::Ascii => decode_ascii(
            data,
            header.points,
            t,
            xyz.map(|i| tokens_at[i]),
            intensity.map(|i| tokens_at[i]),
        ),
    }
}

/// Splits a binary_compressed body into its compressed and uncompressed sizes and the LZF
/// data, which must be exactly the compressed size.
fn compressed_parts(data: &[u8]) -> Result<(usize, &[u8]), CloudError> {
    let Some((&[c0, c1, c2, c3, u0, u1, u2, u3], packed)) = data.split_first_chunk::<8>() else {
        return Err(malformed(format!(
            "binary_compressed data has {} bytes, fewer than the 8 of its two sizes",
            data.len()
        )));
    };
    let compressed = u32::from_le_bytes([c0, c1, c2, c3]) as usize;
    if compressed != packed.len() {
        return Err(malformed(format!(
            "binary_compressed compressed size {compressed}, but {} bytes follow the sizes",
            packed.len()
        )));
    }
    Ok((u32::from_le_bytes([u0, u1, u2, u3]) as usize, packed))
}

/// Decodes a binary_compressed body of `n` points (layout in the module comment); the
/// uncompressed size is checked against POINTS and the LZF bound before anything is allocated.
fn decode_compressed(
    data: &[u8],
    fields: &[Field],
    n: usize,
    xyz: [usize; 3],
    intensity: Option<usize>,
) -> Result<PointCloud, CloudError> {
    let (uncompressed, packed) = compressed_parts(data)?;
    // Where each field's values start within one point's worth of columns; `_` takes no room.
    let mut offsets = Vec::with_capacity(fields.len());
    let mut point_size = 0usize;
    for f in fields {
        offsets.push(point_size);
        if f.name != "_" {
            point_size = f
                .scalar
                .size()
                .checked_mul(f.count)
                .and_then(|s| s.checked_add(point_size))
                .ok_or_else(|| malformed("record size overflows"))?;
        }
    }
    if point_size.checked_mul(n) != Some(uncompressed) {
        return Err(malformed(format!(
            "binary_compressed uncompressed size {uncompressed} is not POINTS {n} x {point_size} bytes"
        )));
    }
    if uncompressed > packed.len().saturating_mul(lzf::MAX_EXPANSION) {
        return Err(malformed(format!(
            "binary_compressed uncompressed size {uncompressed} is more than {} x the compressed \
             size {}, the most LZF expands",
            lzf::MAX_EXPANSION,
            packed.len()
        )));
    }
    let columns = lzf::decompress(packed, uncompressed)
        .map_err(|e| malformed(format!("binary_compressed data: {e}")))?;
    // Offsets and sizes times n are within `uncompressed`, checked above.
    let column = |i: usize| {
        let (from, s) = (offsets[i] * n, fields[i].scalar);
        layout::decode_column(&columns[from..from + s.size() * n], s)
    };
    let [x, y, z] = xyz.map(column);
    let points = x
        .into_iter()
        .zip(y)
        .zip(z)
        .map(|((x, y), z)| [x, y, z])
        .collect();
    Ok(PointCloud {
        points,
        intensity: intensity.map(column),
    })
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

/// Encodes x y z [intensity] as F4 fields, an unorganised cloud (HEIGHT 1) with the identity
/// VIEWPOINT.
///
/// # Panics
/// With [`PcdEncoding::BinaryCompressed`], when the point data exceeds the format's u32 sizes
/// (4 GiB: over 268 million points with intensity).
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
        PcdEncoding::BinaryCompressed => "binary_compressed",
    };
    let header = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {size}\n\
         TYPE {kind}\nCOUNT {count}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    );
    let mut out = Vec::with_capacity(header.len() + n * layout::written_record(cloud));
    out.extend_from_slice(header.as_bytes());
    match encoding {
        PcdEncoding::Ascii => layout::encode_points(&mut out, cloud, Body::Ascii),
        PcdEncoding::Binary => layout::encode_points(&mut out, cloud, Body::Binary(Endian::Little)),
        PcdEncoding::BinaryCompressed => encode_compressed(&mut out, cloud),
    }
    out
}

/// Appends a binary_compressed body as PCL writes it: the sizes, then the LZF of every x, every
/// y, every z [and every intensity], f32 little-endian.
fn encode_compressed(out: &mut Vec<u8>, cloud: &PointCloud) {
    let n = cloud.len();
    let mut columns = Vec::with_capacity(n * layout::written_record(cloud));
    for axis in 0..3 {
        for p in &cloud.points {
            columns.extend_from_slice(&p[axis].to_le_bytes());
        }
    }
    if cloud.intensity.is_some() {
        for i in 0..n {
            let v = layout::intensity_at(cloud, i).unwrap_or(0.0);
            columns.extend_from_slice(&v.to_le_bytes());
        }
    }
    let packed = lzf::compress(&columns);
    // The format's sizes are u32: larger data cannot be written (see `to_bytes`).
    let size = |len: usize| {
        u32::try_from(len)
            .expect("binary_compressed data over 4 GiB")
            .to_le_bytes()
    };
    out.extend_from_slice(&size(packed.len()));
    out.extend_from_slice(&size(columns.len()));
    out.extend_from_slice(&packed);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_clouds::{assert_same_bits, clouds};

    const ENCODINGS: [PcdEncoding; 3] = [
        PcdEncoding::Ascii,
        PcdEncoding::Binary,
        PcdEncoding::BinaryCompressed,
    ];

    #[test]
    fn round_trips_every_encoding_bit_for_bit() {
        for cloud in clouds() {
            for enc in ENCODINGS {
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

    /// Two points in PCL's binary_compressed layout, LZF written by hand: fields x, y, z and
    /// PCL's padding `_` (left out of the compressed columns), so 2 x 12 = 24 bytes uncompressed.
    fn hand_compressed() -> Vec<u8> {
        let mut file = b"VERSION 0.7\nFIELDS x y z _\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n\
            WIDTH 2\nHEIGHT 1\nVIEWPOINT 1.5 -2 3 1 0 0 0\nPOINTS 2\nDATA binary_compressed\n"
            .to_vec();
        let lzf: [u8; 20] = [
            // x = 1.0, 1.0: a literal run of 4 (0x03), then 0x40 0x03: 2 + 2 = 4 bytes from 4 back.
            0x03, 0x00, 0x00, 0x80, 0x3f, 0x40, 0x03,
            // y = 2.0, -2.0: a literal run of 4, 0x20 0x03: 1 + 2 = 3 bytes from 4 back, a literal 0xc0.
            0x03, 0x00, 0x00, 0x00, 0x40, 0x20, 0x03, 0x00, 0xc0,
            // z = 0, 0: a literal 0, then 0xa0 0x00: 5 + 2 = 7 bytes from 1 back.
            0x00, 0x00, 0xa0, 0x00,
        ];
        file.extend_from_slice(&20u32.to_le_bytes());
        file.extend_from_slice(&24u32.to_le_bytes());
        file.extend_from_slice(&lzf);
        file
    }

    #[test]
    fn reads_a_hand_compressed_file_and_its_viewpoint() {
        let file = hand_compressed();
        let cloud = from_bytes(&file).unwrap();
        assert_eq!(cloud.points, vec![[1.0, 2.0, 0.0], [1.0, -2.0, 0.0]]);
        assert_eq!(cloud.intensity, None);
        assert_eq!(viewpoint(&file), Ok(Some([1.5, -2.0, 3.0])));
    }

    #[test]
    fn writes_pcl_s_compressed_layout() {
        let cloud =
            PointCloud::with_intensity(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], vec![7.0, 8.0])
                .unwrap();
        let file = to_bytes(&cloud, PcdEncoding::BinaryCompressed);
        let (header, start) = parse_header(&file).unwrap();
        assert_eq!(header.data, PcdEncoding::BinaryCompressed);
        let (uncompressed, packed) = compressed_parts(&file[start..]).unwrap();
        assert_eq!(uncompressed, 32);
        let columns = lzf::decompress(packed, 32).unwrap();
        let values: Vec<f32> = columns
            .chunks(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(values, [1.0, 4.0, 2.0, 5.0, 3.0, 6.0, 7.0, 8.0]);
        // An empty cloud is two zero sizes and no data, as PCL writes it.
        let empty = to_bytes(&PointCloud::new(Vec::new()), PcdEncoding::BinaryCompressed);
        assert!(empty.ends_with(b"DATA binary_compressed\n\0\0\0\0\0\0\0\0"));
        assert!(from_bytes(&empty).unwrap().is_empty());
    }

    #[test]
    fn compressed_refusals_name_the_size_or_the_stream() {
        let good = hand_compressed();
        let header = good.len() - 28;
        let with_body = |body: &[u8]| [&good[..header], body].concat();
        let sizes = |c: u32, u: u32| [c.to_le_bytes(), u.to_le_bytes()].concat();
        let mut bad_offset = good.clone();
        bad_offset[header + 8 + 6] = 0x04; // x's reference now reaches 5 back, before the start
        let huge = b"FIELDS x y z\nPOINTS 1000000\nDATA binary_compressed\n";
        let cases: [(Vec<u8>, &str); 7] = [
            (with_body(&[20, 0, 0, 0, 24]), "5 bytes, fewer than the 8"),
            (
                with_body(&[sizes(21, 24), good[header + 8..].to_vec()].concat()),
                "compressed size 21, but 20 bytes follow",
            ),
            (
                with_body(&[sizes(20, 23), good[header + 8..].to_vec()].concat()),
                "uncompressed size 23 is not POINTS 2 x 12 bytes",
            ),
            (
                [&huge[..], &sizes(4, 12_000_000), &[0x00, 0, 0xe0, 0xff]].concat(),
                "uncompressed size 12000000 is more than 88 x the compressed size 4",
            ),
            (
                [&huge[..], &sizes(0, 0)].concat(),
                "uncompressed size 0 is not POINTS 1000000 x 12 bytes",
            ),
            (
                bad_offset,
                "binary_compressed data: the reference at byte 5 reaches 5 bytes back",
            ),
            (
                with_body(&[sizes(18, 24), good[header + 8..header + 26].to_vec()].concat()),
                "binary_compressed data: the data decodes to 17 bytes, not the declared 24",
            ),
        ];
        for (file, needle) in cases {
            match from_bytes(&file) {
                Err(CloudError::Malformed { detail, .. }) => {
                    assert!(detail.contains(needle), "{detail:?} lacks {needle:?}")
                }
                other => panic!("expected Malformed naming {needle:?}, got {other:?}"),
            }
        }
    }

    #[test]
    fn a_tiny_compressed_body_cannot_claim_gigabytes() {
        // 357913941 points x 12 bytes = 4294967292, the largest a u32 size can hold.
        let mut file = b"FIELDS x y z\nPOINTS 357913941\nDATA binary_compressed\n".to_vec();
        file.extend_from_slice(&16u32.to_le_bytes());
        file.extend_from_slice(&4_294_967_292u32.to_le_bytes());
        file.extend_from_slice(&[
            0x00, 0, 0xe0, 0xff, 0x00, 0xe0, 0xff, 0x00, 0xe0, 0xff, 0, 0, 0, 0, 0, 0,
        ]);
        match from_bytes(&file) {
            Err(CloudError::Malformed { detail, .. }) => {
                assert!(detail.contains("88 x"), "{detail}")
            }
            other => panic!("expected the LZF bound, got {other:?}"),
        }
        // A POINTS whose uncompressed size cannot fit the u32 is refused by the size alone.
        let file = b"FIELDS x y z\nPOINTS 4000000000000\nDATA binary_compressed\n\0\0\0\0\0\0\0\0";
        assert!(matches!(
            from_bytes(file),
            Err(CloudError::Malformed { .. })
        ));
    }

    #[test]
    fn viewpoint_is_optional_and_checked() {
        let file = b"FIELDS x y z\nPOINTS 0\nDATA ascii\n";
        assert_eq!(viewpoint(file), Ok(None));
        let cloud = PointCloud::new(vec![[1.0, 2.0, 3.0]]);
        for enc in ENCODINGS {
            assert_eq!(viewpoint(&to_bytes(&cloud, enc)), Ok(Some([0.0; 3])));
        }
        for line in [
            "VIEWPOINT 0 0 0 1 0 0",
            "VIEWPOINT 0 0 nan 1 0 0 0",
            "VIEWPOINT 0 0 0 1 0 0 0 0",
        ] {
            let file = format!("FIELDS x y z\n{line}\nPOINTS 0\nDATA ascii\n");
            for result in [
                viewpoint(file.as_bytes()).map(|_| ()),
                from_bytes(file.as_bytes()).map(|_| ()),
            ] {
                match result {
                    Err(CloudError::Malformed { detail, .. }) => {
                        assert!(
                            detail.contains("VIEWPOINT") && detail.contains("7 finite"),
                            "{detail}"
                        )
                    }
                    other => panic!("{line}: expected Malformed, got {other:?}"),
                }
            }
        }
        // The header must be valid for its VIEWPOINT to be read.
        assert!(viewpoint(b"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 0\nDATA ascii\n").is_err());
    }

    #[test]
    fn truncated_or_mangled_files_never_panic() {
        let cloud = &clouds()[4];
        let small = PointCloud::with_intensity(
            cloud.points[..20].to_vec(),
            cloud.intensity.as_ref().unwrap()[..20].to_vec(),
        )
        .unwrap();
        for enc in ENCODINGS {
            let file = to_bytes(&small, enc);
            for cut in 0..file.len() {
                let result = from_bytes(&file[..cut]);
                // An ascii file cut inside its last number can still parse.
                assert!(
                    enc == PcdEncoding::Ascii || result.is_err(),
                    "{enc:?} cut at {cut}"
                );
            }
        }
        let mut file = hand_compressed();
        let body = file.len() - 28;
        for at in body..file.len() {
            for flip in [0x01, 0x20, 0x80, 0xff] {
                file[at] ^= flip;
                let _ = from_bytes(&file);
                file[at] ^= flip;
            }
        }
    }

    /// Our binary_compressed file read by Open3D (whose PCD reader follows PCL's layout), and
    /// Open3D's compressed file read by us. Python: `USIP_PYTHON`, else `python3`; skipped (or
    /// failed, where `USIP_REQUIRE` names open3d) when it cannot import open3d.
    #[test]
    fn open3d_reads_our_compressed_pcd_and_we_read_its() {
        use std::process::Command;
        let py = std::env::var("USIP_PYTHON").unwrap_or_else(|_| "python3".into());
        let why = match Command::new(&py)
            .args(["-c", "import open3d, numpy"])
            .output()
        {
            Ok(o) if o.status.success() => None,
            Ok(o) => Some(format!(
                "{py} cannot import open3d: {}",
                String::from_utf8_lossy(&o.stderr)
                    .lines()
                    .last()
                    .unwrap_or("")
            )),
            Err(e) => Some(format!("cannot run {py}: {e}")),
        };
        if let Some(why) = why {
            return crate::require::skip("open3d", &why);
        }
        // A grid: repeated coordinates give the compressor back-references to write.
        let points: Vec<[f32; 3]> = (0..2000)
            .map(|k| {
                [
                    (k % 10) as f32 * 0.5,
                    (k / 10 % 20) as f32 - 3.25,
                    (k / 200) as f32 * 1e-3,
                ]
            })
            .collect();
        let intensity = (0..2000).map(|k| k as f32).collect();
        let cloud = PointCloud::with_intensity(points.clone(), intensity).unwrap();
        let ours = to_bytes(&cloud, PcdEncoding::BinaryCompressed);
        assert!(
            ours.len() < 2000 * 16 / 2,
            "compressed to {} bytes",
            ours.len()
        );
        let dir = tempfile::tempdir().unwrap();
        let path = |name: &str| dir.path().join(name).display().to_string();
        std::fs::write(path("ours.pcd"), &ours).unwrap();
        let script = "import sys, numpy as np, open3d as o3d\n\
            ours, xyz, theirs = sys.argv[1:4]\n\
            pcd = o3d.io.read_point_cloud(ours)\n\
            np.asarray(pcd.points).astype('<f4').tofile(xyz)\n\
            o3d.io.write_point_cloud(theirs, pcd, write_ascii=False, compressed=True)\n";
        let o = Command::new(&py)
            .args([
                "-c",
                script,
                &path("ours.pcd"),
                &path("xyz.bin"),
                &path("theirs.pcd"),
            ])
            .output()
            .expect("run python");
        assert!(
            o.status.success(),
            "open3d failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let xyz: Vec<f32> = std::fs::read(path("xyz.bin"))
            .unwrap()
            .chunks(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(xyz, points.concat(), "Open3D read our file differently");
        let theirs = std::fs::read(path("theirs.pcd")).unwrap();
        let (header, _) = parse_header(&theirs).unwrap();
        assert_eq!(header.data, PcdEncoding::BinaryCompressed);
        assert_eq!(from_bytes(&theirs).unwrap(), PointCloud::new(points));
    }
}
