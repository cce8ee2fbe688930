//! PLY (Stanford polygon) files: format ascii 1.0, binary_little_endian 1.0 and
//! binary_big_endian 1.0.
//!
//! Reads `element vertex` with x, y, z and optional intensity (or `reflectance`, `i`) in any order
//! and of any scalar type; other properties are skipped, and elements after the vertices ignored.
//!
//! Written here rather than taken from a crate: a server must bound every allocation by the
//! bytes actually received, never by a header's `element vertex` count, and must refuse malformed
//! input with an error rather than a panic; the fuzz targets (`fuzz/fuzz_targets/cloud_parsers.rs`)
//! hold this parser to both, and a crate would have to pass them too.

use super::layout::{self, Body, Endian, Scalar, Slots};
use super::{CloudError, PointCloud};

const FORMAT: &str = "PLY";

/// How `to_bytes` encodes the vertices.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

enum Kind {
    Scalar(Scalar),
    /// A length-prefixed list; only its presence matters, since it is never decoded in binary.
    List,
}

struct Property {
    name: String,
    kind: Kind,
}

struct Element {
    name: String,
    count: usize,
    props: Vec<Property>,
}

fn malformed(detail: impl Into<String>) -> CloudError {
    CloudError::Malformed {
        format: FORMAT,
        detail: detail.into(),
    }
}

/// Parses the header; returns how the data is stored, the elements, and where the data starts.
fn parse_header(bytes: &[u8]) -> Result<(Body, Vec<Element>, usize), CloudError> {
    let mut body = None;
    let mut elements: Vec<Element> = Vec::new();
    let (mut pos, mut line_no) = (0, 0);
    while let Some((line, next)) = layout::split_line(bytes, pos) {
        pos = next;
        line_no += 1;
        let line = std::str::from_utf8(line)
            .map_err(|_| malformed(format!("header line {line_no} is not text")))?
            .trim();
        if line_no == 1 {
            if line != "ply" {
                return Err(malformed(format!("first line is {line:?}, not \"ply\"")));
            }
            continue;
        }
        let bad = |what: &str| malformed(format!("header line {line_no} ({line:?}): {what}"));
        let words: Vec<&str> = line.split_whitespace().collect();
        let scalar = |name: &str| Scalar::from_ply(name).ok_or_else(|| bad("unknown type"));
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", kind, version] => {
                if *version != "1.0" {
                    return Err(CloudError::Unsupported {
                        format: FORMAT,
                        detail: format!("format version {version}"),
                    });
                }
                body = Some(match *kind {
                    "ascii" => Body::Ascii,
                    "binary_little_endian" => Body::Binary(Endian::Little),
                    "binary_big_endian" => Body::Binary(Endian::Big),
                    _ => return Err(bad("unknown format")),
                });
            }
            ["element", name, count] => elements.push(Element {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| bad("count is not a whole number"))?,
                props: Vec::new(),
            }),
            ["property", rest @ ..] => {
                let prop = match rest {
                    ["list", count, item, name] => {
                        scalar(count)?;
                        scalar(item)?;
                        Property {
                            name: name.to_string(),
                            kind: Kind::List,
                        }
                    }
                    [kind, name] => Property {
                        name: name.to_string(),
                        kind: Kind::Scalar(scalar(kind)?),
                    },
                    _ => {
                        return Err(bad(
                            "expected `property TYPE NAME` or `property list T T NAME`",
                        ));
                    }
                };
                elements
                    .last_mut()
                    .ok_or_else(|| bad("property before any element"))?
                    .props
                    .push(prop);
            }
            ["end_header"] => {
                let body = body.ok_or_else(|| malformed("header has no format line"))?;
                return Ok((body, elements, pos));
            }
            _ => return Err(bad("not a PLY header line")),
        }
    }
    Err(malformed("header has no end_header line"))
}

/// Parses a PLY file; coordinates are not checked for finiteness here (see `cloud::from_bytes`).
pub fn from_bytes(bytes: &[u8]) -> Result<PointCloud, CloudError> {
    let (body, elements, start) = parse_header(bytes)?;
    let data = &bytes[start..];
    let v = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or(CloudError::MissingField {
            format: FORMAT,
            field: "element vertex",
        })?;
    let vertex = &elements[v];
    let scalar_at = |i: usize| match vertex.props[i].kind {
        Kind::Scalar(s) => Ok((i, s)),
        Kind::List => Err(malformed(format!(
            "vertex property {} is a list",
            vertex.props[i].name
        ))),
    };
    let find = |field: &'static str| {
        let i = vertex
            .props
            .iter()
            .position(|p| p.name.eq_ignore_ascii_case(field))
            .ok_or(CloudError::MissingField {
                format: FORMAT,
                field,
            })?;
        scalar_at(i)
    };
    let xyz = [find("x")?, find("y")?, find("z")?];
    let intensity = layout::intensity_column(vertex.props.iter().map(|p| p.name.as_str()))
        .map(scalar_at)
        .transpose()?;
    let last = v + 1 == elements.len();
    match body {
        Body::Binary(endian) => {
            let slots = (xyz, intensity);
            decode_binary(data, &elements[..v], vertex, last, slots, endian)
        }
        Body::Ascii => decode_ascii(
            data,
            &elements[..v],
            vertex,
            last,
            xyz.map(|p| p.0),
            intensity.map(|p| p.0),
        ),
    }
}

/// Size of one fixed-size binary record of `e`, or why it has none.
fn record_size(e: &Element) -> Result<usize, CloudError> {
    e.props
        .iter()
        .map(|p| match p.kind {
            Kind::Scalar(s) => Ok(s.size()),
            Kind::List => Err(CloudError::Unsupported {
                format: FORMAT,
                detail: format!(
                    "binary list property {} in element {} before the vertices' end",
                    p.name, e.name
                ),
            }),
        })
        .sum()
}

/// Property indices and types of x, y, z and intensity.
type Columns = ([(usize, Scalar); 3], Option<(usize, Scalar)>);

fn decode_binary(
    mut data: &[u8],
    before: &[Element],
    vertex: &Element,
    last: bool,
    (xyz, intensity): Columns,
    endian: Endian,
) -> Result<PointCloud, CloudError> {
    for e in before {
        let record = record_size(e)?;
        if record > 0 {
            layout::check_records(FORMAT, data.len(), record, e.count, false)?;
            data = &data[e.count * record..];
        }
    }
    let record = record_size(vertex)?;
    let offsets: Vec<usize> = vertex
        .props
        .iter()
        .scan(0, |at, p| {
            let here = *at;
            *at += match p.kind {
                Kind::Scalar(s) => s.size(),
                Kind::List => 0,
            };
            Some(here)
        })
        .collect();
    layout::check_records(FORMAT, data.len(), record, vertex.count, last)?;
    let slot = |(i, s): (usize, Scalar)| (offsets[i], s);
    let slots = Slots {
        xyz: xyz.map(slot),
        intensity: intensity.map(slot),
    };
    Ok(layout::decode_records(
        data,
        record,
        vertex.count,
        &slots,
        endian,
    ))
}

fn decode_ascii(
    data: &[u8],
    before: &[Element],
    vertex: &Element,
    last: bool,
    xyz: [usize; 3],
    intensity: Option<usize>,
) -> Result<PointCloud, CloudError> {
    let lines = layout::data_lines(FORMAT, data)?;
    // One line per element instance; those before the vertices are skipped unread.
    let skip = before
        .iter()
        .try_fold(0usize, |n, e| n.checked_add(e.count))
        .ok_or_else(|| malformed("element counts overflow"))?;
    if lines.len() < skip {
        return Err(malformed("data ends before the vertex element"));
    }
    let found = lines.len() - skip;
    let n = vertex.count;
    if found < n || (last && found > n) {
        return Err(CloudError::CountMismatch {
            format: FORMAT,
            declared: n,
            found,
        });
    }
    let mut points = Vec::with_capacity(n);
    let mut values = intensity.map(|_| Vec::with_capacity(n));
    let mut row = vec![0.0f32; vertex.props.len()];
    for (k, line) in lines[skip..skip + n].iter().enumerate() {
        let line_no = skip + k + 1;
        let mut tokens = line.split_whitespace();
        let short = || malformed(format!("data line {line_no} has too few values"));
        for (slot, p) in row.iter_mut().zip(&vertex.props) {
            let token = tokens.next().ok_or_else(short)?;
            match p.kind {
                Kind::Scalar(_) => *slot = layout::parse_value(FORMAT, line_no, token)?,
                Kind::List => {
                    let len: usize = token.parse().map_err(|_| {
                        malformed(format!("data line {line_no}: bad list length {token:?}"))
                    })?;
                    for _ in 0..len {
                        tokens.next().ok_or_else(short)?;
                    }
                }
            }
        }
        if tokens.next().is_some() {
            return Err(malformed(format!(
                "data line {line_no} has too many values"
            )));
        }
        points.push(xyz.map(|i| row[i]));
        if let (Some(v), Some(i)) = (values.as_mut(), intensity) {
            v.push(row[i]);
        }
    }
    Ok(PointCloud {
        points,
        intensity: values,
    })
}

/// Encodes the cloud as one `vertex` element of float x y z [intensity].
pub fn to_bytes(cloud: &PointCloud, encoding: PlyEncoding) -> Vec<u8> {
    let (format, body) = match encoding {
        PlyEncoding::Ascii => ("ascii", Body::Ascii),
        PlyEncoding::BinaryLittleEndian => ("binary_little_endian", Body::Binary(Endian::Little)),
        PlyEncoding::BinaryBigEndian => ("binary_big_endian", Body::Binary(Endian::Big)),
    };
    let intensity = if cloud.intensity.is_some() {
        "property float intensity\n"
    } else {
        ""
    };
    let header = format!(
        "ply\nformat {format} 1.0\ncomment written by usip\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n{intensity}end_header\n",
        cloud.len()
    );
    let mut out = Vec::with_capacity(header.len() + cloud.len() * layout::written_record(cloud));
    out.extend_from_slice(header.as_bytes());
    layout::encode_points(&mut out, cloud, body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_clouds::{assert_same_bits, clouds};

    const ENCODINGS: [PlyEncoding; 3] = [
        PlyEncoding::Ascii,
        PlyEncoding::BinaryLittleEndian,
        PlyEncoding::BinaryBigEndian,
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

    const SHUFFLED: &str = "ply\r\nformat FORMAT 1.0\r\ncomment by hand\r\nelement camera 1\r\n\
        property uint8 id\r\nelement vertex 2\r\nproperty uchar red\r\nproperty double z\r\n\
        property list uchar int tags\r\nproperty ushort reflectance\r\nproperty int x\r\n\
        property char y\r\nelement face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n";

    fn expected() -> PointCloud {
        PointCloud::with_intensity(
            vec![[-2.0, 5.0, 3.5], [40.0, -128.0, -0.25]],
            vec![7.0, 65535.0],
        )
        .unwrap()
    }

    #[test]
    fn reads_shuffled_properties_with_unknown_ones_and_lists_in_ascii() {
        let file = SHUFFLED.replace("FORMAT", "ascii")
            + "9\n255 3.5 2 10 11 7 -2 5\n\n0 -0.25 0 65535 40 -128\n3 0 1 1\n";
        assert_eq!(from_bytes(file.as_bytes()).unwrap(), expected());
    }

    #[test]
    fn reads_shuffled_properties_with_unknown_ones_in_binary() {
        for big in [false, true] {
            let format = if big {
                "binary_big_endian"
            } else {
                "binary_little_endian"
            };
            let header = SHUFFLED.replace("FORMAT", format).replace(
                "property list uchar int tags\r\n",
                "property float32 tag\r\n",
            );
            let mut file = header.into_bytes();
            file.push(9); // the camera
            macro_rules! put {
                ($v:expr) => {
                    file.extend_from_slice(&if big {
                        $v.to_be_bytes()
                    } else {
                        $v.to_le_bytes()
                    })
                };
            }
            for (z, r, x, y) in [(3.5f64, 7u16, -2i32, 5i8), (-0.25, 65535, 40, -128)] {
                file.push(255);
                put!(z);
                put!(1.5f32);
                put!(r);
                put!(x);
                put!(y);
            }
            file.extend_from_slice(&[3, 0, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0]); // the face, not read
            assert_eq!(from_bytes(&file).unwrap(), expected(), "{format}");
        }
    }

    #[test]
    fn reads_a_big_endian_file_written_byte_by_byte() {
        let mut file = b"ply\nformat binary_big_endian 1.0\nelement vertex 2\nproperty float x\n\
            property short y\nproperty double z\nproperty uchar intensity\nend_header\n"
            .to_vec();
        file.extend_from_slice(&[
            0x3f, 0xc0, 0x00, 0x00, // x = 1.5: sign 0, exponent 127, mantissa .5
            0xff, 0xfe, // y = -2
            0x3f, 0xd0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // z = 0.25: exponent 1021
            0xc8, // intensity = 200
            0xc0, 0x40, 0x00, 0x00, // x = -3.0: sign 1, exponent 128, mantissa .5
            0x01, 0x02, // y = 258
            0xbf, 0xf0, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, // z = -1.0: sign 1, exponent 1023
            0x07, // intensity = 7
        ]);
        let cloud = from_bytes(&file).unwrap();
        assert_eq!(cloud.points, vec![[1.5, -2.0, 0.25], [-3.0, 258.0, -1.0]]);
        assert_eq!(cloud.intensity, Some(vec![200.0, 7.0]));
    }

    #[test]
    fn reads_every_scalar_type_in_both_byte_orders() {
        let cases: [(&str, Vec<u8>, f32); 8] = [
            ("char", vec![0xfe], -2.0),
            ("uint8", vec![0xfe], 254.0),
            ("short", vec![0x80, 0x00], -32768.0),
            ("ushort", vec![0x12, 0x34], 4660.0),
            ("int32", vec![0xff, 0xff, 0xff, 0xf6], -10.0),
            ("uint", vec![0x01, 0x00, 0x00, 0x00], 16_777_216.0),
            ("float", vec![0xc1, 0x20, 0x00, 0x00], -10.0),
            (
                "float64",
                vec![0x40, 0x59, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00],
                100.0,
            ),
        ];
        for (kind, be, want) in cases {
            for big in [false, true] {
                let format = if big { "big" } else { "little" };
                let mut file = format!(
                    "ply\nformat binary_{format}_endian 1.0\nelement vertex 1\nproperty {kind} x\n\
                     property {kind} y\nproperty {kind} z\nproperty {kind} i\nend_header\n"
                )
                .into_bytes();
                let mut value = be.clone();
                if !big {
                    value.reverse();
                }
                for _ in 0..4 {
                    file.extend_from_slice(&value);
                }
                let cloud = from_bytes(&file).unwrap();
                assert_eq!(cloud.points, vec![[want; 3]], "{kind} {format}");
                assert_eq!(cloud.intensity, Some(vec![want]), "{kind} {format}");
            }
        }
    }

    #[test]
    fn writes_big_endian_floats() {
        let cloud = PointCloud::new(vec![[1.0, -2.0, 0.5]]);
        let file = to_bytes(&cloud, PlyEncoding::BinaryBigEndian);
        let text = String::from_utf8_lossy(&file);
        assert!(text.contains("format binary_big_endian 1.0\n"), "{text}");
        assert!(file.ends_with(&[0x3f, 0x80, 0, 0, 0xc0, 0, 0, 0, 0x3f, 0, 0, 0]));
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
                    enc == PlyEncoding::Ascii || result.is_err(),
                    "{enc:?} cut at {cut}"
                );
            }
        }
        let header = SHUFFLED.replace("FORMAT", "binary_big_endian").replace(
            "property list uchar int tags\r\n",
            "property float32 tag\r\n",
        );
        let mut file = header.into_bytes();
        file.extend_from_slice(&[7; 64]);
        for cut in 0..file.len() {
            let _ = from_bytes(&file[..cut]);
        }
    }

    fn binary_cloud() -> Vec<u8> {
        let cloud = PointCloud::new(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
        to_bytes(&cloud, PlyEncoding::BinaryLittleEndian)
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
    fn vertex_count_disagreeing_with_data_is_a_count_mismatch() {
        let file = binary_cloud();
        let err = from_bytes(&file[..file.len() - 12]).unwrap_err();
        let want = CloudError::CountMismatch {
            format: FORMAT,
            declared: 2,
            found: 1,
        };
        assert_eq!(err, want);
        let ascii =
            b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nend_header\n1 2 3\n4 5 6\n";
        let err = from_bytes(ascii).unwrap_err();
        assert!(matches!(
            err,
            CloudError::CountMismatch {
                declared: 1,
                found: 2,
                ..
            }
        ));
    }

    #[test]
    fn a_lying_vertex_count_allocates_nothing() {
        for format in ["ascii", "binary_little_endian"] {
            let file = format!(
                "ply\nformat {format} 1.0\nelement vertex 4000000000000\nproperty float x\n\
                 property float y\nproperty float z\nend_header\n1 2 3\n"
            );
            let err = from_bytes(file.as_bytes()).unwrap_err();
            assert!(
                matches!(
                    err,
                    CloudError::CountMismatch { .. } | CloudError::RecordLength { .. }
                ),
                "{err}"
            );
        }
    }

    #[test]
    fn missing_property_or_vertex_element_is_named() {
        let no_z = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float intensity\nend_header\n1 2 3\n";
        let err = from_bytes(no_z).unwrap_err();
        assert_eq!(
            err,
            CloudError::MissingField {
                format: FORMAT,
                field: "z"
            }
        );
        let no_vertex = b"ply\nformat ascii 1.0\nelement face 0\nend_header\n";
        let err = from_bytes(no_vertex).unwrap_err();
        assert!(matches!(
            err,
            CloudError::MissingField {
                field: "element vertex",
                ..
            }
        ));
    }

    #[test]
    fn unsupported_variants_are_named() {
        let v2 = b"ply\nformat ascii 2.0\nelement vertex 0\nend_header\n";
        match from_bytes(v2).unwrap_err() {
            CloudError::Unsupported { format, detail } => {
                assert_eq!(format, "PLY");
                assert!(detail.contains("version 2.0"), "{detail}");
            }
            other => panic!("expected Unsupported, got {other}"),
        }
    }

    #[test]
    fn bad_header_and_data_lines_are_named() {
        let xyz = "element vertex 1\nproperty float x\nproperty float y\nproperty float z\n";
        let cases = [
            (
                "PLY\nformat ascii 1.0\nend_header\n".to_string(),
                "first line",
            ),
            (
                format!("ply\nformat ascii 1.0\n{xyz}property half w\nend_header\n1 2 3 4\n"),
                "line 7",
            ),
            (
                format!("ply\nformat ascii 1.0\nproperty float x\n{xyz}end_header\n"),
                "before any element",
            ),
            (
                format!("ply\nformat ascii 1.0\n{xyz}banana\nend_header\n"),
                "banana",
            ),
            (format!("ply\n{xyz}end_header\n1 2 3\n"), "no format"),
            (format!("ply\nformat ascii 1.0\n{xyz}"), "no end_header"),
            (
                format!("ply\nformat ascii 1.0\n{xyz}end_header\n1 2\n"),
                "too few",
            ),
            (
                format!(
                    "ply\nformat ascii 1.0\nelement camera 3\n{}end_header\n1\n",
                    xyz.replace("vertex 1", "vertex 0")
                ),
                "ends before",
            ),
            (
                format!("ply\nformat ascii 1.0\n{xyz}end_header\n1 2 z\n"),
                "\"z\"",
            ),
        ];
        for (file, needle) in cases {
            match from_bytes(file.as_bytes()) {
                Err(CloudError::Malformed { detail, .. }) => {
                    assert!(detail.contains(needle), "{detail:?} lacks {needle:?}")
                }
                other => panic!("expected Malformed naming {needle:?}, got {other:?}"),
            }
        }
    }
}
