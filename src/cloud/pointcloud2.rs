//! ROS `sensor_msgs/PointCloud2` as a plain struct (the message's fields without its header; not
//! ROS serialisation), and its conversion to and from a [`PointCloud`].
//!
//! [`to_cloud`] reads x, y, z (FLOAT32 or FLOAT64) and an optional intensity (a field named
//! `intensity`, `reflectance` or `i`, of any numeric type) at their offsets in each point record,
//! `point_step` bytes apart within rows `row_step` bytes apart (rows may be padded), in the
//! message's byte order. Every field, step and the data length are checked against each other
//! before anything is allocated, so the points allocated are bounded by the bytes of `data`.

use serde::{Deserialize, Serialize};

use super::layout::{self, Body, Endian, Scalar};
use super::{CloudError, PointCloud};

const FORMAT: &str = "PointCloud2";

/// One field of a point record, as `sensor_msgs/PointField`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PointField {
    pub name: String,
    /// Byte offset of the field within a point record.
    pub offset: u32,
    /// A ROS type code: [`PointField::INT8`] to [`PointField::FLOAT64`].
    pub datatype: u8,
    /// How many values of `datatype` the field holds; only the first is read.
    pub count: u32,
}

impl PointField {
    pub const INT8: u8 = 1;
    pub const UINT8: u8 = 2;
    pub const INT16: u8 = 3;
    pub const UINT16: u8 = 4;
    pub const INT32: u8 = 5;
    pub const UINT32: u8 = 6;
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

/// A cloud as `sensor_msgs/PointCloud2`: `height` rows of `width` points (height 1 for an
/// unordered cloud), each point `point_step` bytes laid out by `fields`, each row `row_step` bytes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PointCloud2 {
    pub height: u32,
    pub width: u32,
    pub fields: Vec<PointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    /// True when no point has a NaN or infinite coordinate.
    pub is_dense: bool,
}

fn malformed(detail: impl Into<String>) -> CloudError {
    CloudError::Malformed {
        format: FORMAT,
        detail: detail.into(),
    }
}

/// The scalar a ROS type code stands for.
fn scalar(datatype: u8) -> Option<Scalar> {
    Some(match datatype {
        PointField::INT8 => Scalar::I8,
        PointField::UINT8 => Scalar::U8,
        PointField::INT16 => Scalar::I16,
        PointField::UINT16 => Scalar::U16,
        PointField::INT32 => Scalar::I32,
        PointField::UINT32 => Scalar::U32,
        PointField::FLOAT32 => Scalar::F32,
        PointField::FLOAT64 => Scalar::F64,
        _ => return None,
    })
}

/// Checks that every field has a known type and lies within `point_step`; returns their scalars.
fn check_fields(msg: &PointCloud2) -> Result<Vec<Scalar>, CloudError> {
    let mut scalars = Vec::with_capacity(msg.fields.len());
    for (i, f) in msg.fields.iter().enumerate() {
        let s = scalar(f.datatype).ok_or_else(|| {
            malformed(format!(
                "fields[{i}].datatype {} ({}) is not a ROS type code (1 to 8)",
                f.datatype, f.name
            ))
        })?;
        // u64 holds any u32 offset plus 8 x a u32 count: no overflow.
        let end = u64::from(f.offset) + s.size() as u64 * u64::from(f.count);
        if end > u64::from(msg.point_step) {
            return Err(malformed(format!(
                "fields[{i}].offset {} + {} x {} bytes ({}) exceeds point_step {}",
                f.offset,
                f.count,
                s.size(),
                f.name,
                msg.point_step
            )));
        }
        scalars.push(s);
    }
    Ok(scalars)
}

/// Checks the steps against each other and against `data`; returns the number of points.
fn check_steps(msg: &PointCloud2, max_points: usize) -> Result<usize, CloudError> {
    // Products of two u32 fit u64: these cannot overflow.
    let (w, h) = (u64::from(msg.width), u64::from(msg.height));
    let row = u64::from(msg.point_step) * w;
    if row > u64::from(msg.row_step) {
        return Err(malformed(format!(
            "point_step {} x width {w} = {row} bytes exceeds row_step {}",
            msg.point_step, msg.row_step
        )));
    }
    let need = u64::from(msg.row_step) * h;
    if (msg.data.len() as u64) < need {
        return Err(malformed(format!(
            "data holds {} bytes, fewer than row_step {} x height {h} = {need}",
            msg.data.len(),
            msg.row_step
        )));
    }
    let n = usize::try_from(w * h).unwrap_or(usize::MAX);
    if n > max_points {
        return Err(CloudError::TooManyPoints {
            got: n,
            max: max_points,
        });
    }
    Ok(n)
}

/// The index of the field named `name` (ASCII case ignored, the first of several).
fn position(msg: &PointCloud2, name: &str) -> Option<usize> {
    msg.fields
        .iter()
        .position(|f| f.name.eq_ignore_ascii_case(name))
}

/// Offset and scalar of field `i`, which must hold at least one value.
fn slot(msg: &PointCloud2, scalars: &[Scalar], i: usize) -> Result<(usize, Scalar), CloudError> {
    let f = &msg.fields[i];
    if f.count == 0 {
        return Err(malformed(format!("fields[{i}].count is 0 ({})", f.name)));
    }
    Ok((f.offset as usize, scalars[i]))
}

/// Offset and scalar of coordinate `axis`, which must be FLOAT32 or FLOAT64.
fn coordinate(
    msg: &PointCloud2,
    scalars: &[Scalar],
    axis: &'static str,
) -> Result<(usize, Scalar), CloudError> {
    let i = position(msg, axis).ok_or(CloudError::MissingField {
        format: FORMAT,
        field: axis,
    })?;
    let (offset, s) = slot(msg, scalars, i)?;
    if !matches!(s, Scalar::F32 | Scalar::F64) {
        return Err(CloudError::Unsupported {
            format: FORMAT,
            detail: format!(
                "fields[{i}].datatype {} ({axis}); coordinates must be FLOAT32 (7) or FLOAT64 (8)",
                msg.fields[i].datatype
            ),
        });
    }
    Ok((offset, s))
}

/// Converts a message to a cloud of at most `max_points` points (before skipping, see below).
///
/// Non-finite points: ROS lets a cloud that is not dense (`is_dense` false, as an organised
/// lidar scan with no returns) hold NaN points, so those are skipped, intensity with them; a
/// dense cloud promises it has none, so one is an error naming `is_dense`.
pub fn to_cloud(msg: &PointCloud2, max_points: usize) -> Result<PointCloud, CloudError> {
    let scalars = check_fields(msg)?;
    let n = check_steps(msg, max_points)?;
    let xyz = [
        coordinate(msg, &scalars, "x")?,
        coordinate(msg, &scalars, "y")?,
        coordinate(msg, &scalars, "z")?,
    ];
    let names = msg.fields.iter().map(|f| f.name.as_str());
    let intensity = layout::intensity_column(names)
        .map(|i| slot(msg, &scalars, i))
        .transpose()?;
    let endian = if msg.is_bigendian {
        Endian::Big
    } else {
        Endian::Little
    };
    let (step, row_step) = (msg.point_step as usize, msg.row_step as usize);
    let width = msg.width as usize;
    let mut points = Vec::with_capacity(n);
    let mut values = intensity.map(|_| Vec::with_capacity(n));
    // Counted by point, not by row: a message of u32::MAX empty rows costs nothing.
    for k in 0..n {
        let (row, col) = (k / width, k % width);
        // Within data, and each field within the record: checked by check_steps and check_fields.
        let at = row * row_step + col * step;
        let record = &msg.data[at..at + step];
        let p = xyz.map(|(off, s)| s.read(&record[off..], endian));
        if !p.iter().all(|c| c.is_finite()) {
            if msg.is_dense {
                return Err(malformed(format!(
                    "is_dense is true but point {k} (row {row}, column {col}) is not finite"
                )));
            }
            continue;
        }
        points.push(p);
        if let (Some(v), Some((off, s))) = (values.as_mut(), intensity) {
            v.push(s.read(&record[off..], endian));
        }
    }
    Ok(PointCloud {
        points,
        intensity: values,
    })
}

/// An unordered message (height 1) of FLOAT32 x, y, z [, intensity] at offsets 0, 4, 8 [, 12],
/// little-endian, rows unpadded; dense unless a coordinate is not finite.
///
/// # Panics
/// When the data exceeds the message's u32 `row_step` (4 GiB: over 268 million points with
/// intensity).
pub fn from_cloud(cloud: &PointCloud) -> PointCloud2 {
    let names: &[&str] = if cloud.intensity.is_some() {
        &["x", "y", "z", "intensity"]
    } else {
        &["x", "y", "z"]
    };
    let fields = (0..)
        .zip(names)
        .map(|(k, name)| PointField {
            name: name.to_string(),
            offset: 4 * k,
            datatype: PointField::FLOAT32,
            count: 1,
        })
        .collect();
    let record = layout::written_record(cloud);
    let mut data = Vec::with_capacity(cloud.len() * record);
    layout::encode_points(&mut data, cloud, Body::Binary(Endian::Little));
    let fits = |n: usize| u32::try_from(n).expect("PointCloud2 data over 4 GiB");
    PointCloud2 {
        height: 1,
        width: fits(cloud.len()),
        fields,
        is_bigendian: false,
        point_step: fits(record),
        row_step: fits(data.len()),
        data,
        is_dense: cloud.check_finite().is_ok(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::test_clouds::{assert_same_bits, clouds};

    const MAX: usize = 1 << 20;

    fn field(name: &str, offset: u32, datatype: u8) -> PointField {
        PointField {
            name: name.into(),
            offset,
            datatype,
            count: 1,
        }
    }

    #[test]
    fn round_trips_every_cloud_bit_for_bit() {
        for cloud in clouds() {
            let msg = from_cloud(&cloud);
            assert!(msg.is_dense);
            assert_eq!(msg.row_step as usize, msg.data.len());
            assert_same_bits(&cloud, &to_cloud(&msg, MAX).unwrap());
        }
    }

    #[test]
    fn from_cloud_lays_out_float32_little_endian() {
        let cloud = PointCloud::with_intensity(vec![[1.0, 2.0, 3.0]], vec![0.5]).unwrap();
        let msg = from_cloud(&cloud);
        let names: Vec<_> = msg.fields.iter().map(|f| (&*f.name, f.offset)).collect();
        assert_eq!(names, [("x", 0), ("y", 4), ("z", 8), ("intensity", 12)]);
        assert_eq!((msg.height, msg.width, msg.point_step), (1, 1, 16));
        assert_eq!(&msg.data[..4], &[0, 0, 0x80, 0x3f]);
        assert_eq!(&msg.data[12..], &[0, 0, 0, 0x3f]);
    }

    /// 2 rows of 2 points: float64 z at 0, uint16 intensity at 8, a padding byte, float64 x at
    /// 11 (unaligned), float64 y at 19; point_step 28 (one byte of padding after y), row_step 60
    /// (4 bytes of padding after each row).
    fn padded(is_bigendian: bool) -> PointCloud2 {
        let points = [
            ([1.5, -2.0, 0.25], 7u16),
            ([3.0, 4.0, -8.5], 65535),
            ([0.0, -0.0, 1e10], 0),
            ([-1.0, 2.5, 6.0], 300),
        ];
        let mut data = Vec::new();
        for (k, ([x, y, z], i)) in points.iter().enumerate() {
            let f = |v: f64| {
                if is_bigendian {
                    v.to_be_bytes()
                } else {
                    v.to_le_bytes()
                }
            };
            data.extend_from_slice(&f(*z));
            data.extend_from_slice(&if is_bigendian {
                i.to_be_bytes()
            } else {
                i.to_le_bytes()
            });
            data.push(0xaa);
            data.extend_from_slice(&f(*x));
            data.extend_from_slice(&f(*y));
            data.push(0xbb);
            if k % 2 == 1 {
                data.extend_from_slice(&[0xcc; 4]);
            }
        }
        assert_eq!(data.len(), 120);
        PointCloud2 {
            height: 2,
            width: 2,
            fields: vec![
                field("z", 0, PointField::FLOAT64),
                field("intensity", 8, PointField::UINT16),
                field("x", 11, PointField::FLOAT64),
                field("y", 19, PointField::FLOAT64),
            ],
            is_bigendian,
            point_step: 28,
            row_step: 60,
            data,
            is_dense: true,
        }
    }

    #[test]
    fn reads_padded_steps_float64_and_both_byte_orders() {
        let want = PointCloud::with_intensity(
            vec![
                [1.5, -2.0, 0.25],
                [3.0, 4.0, -8.5],
                [0.0, -0.0, 1e10],
                [-1.0, 2.5, 6.0],
            ],
            vec![7.0, 65535.0, 0.0, 300.0],
        )
        .unwrap();
        for big in [false, true] {
            let got = to_cloud(&padded(big), MAX).unwrap();
            assert_same_bits(&want, &got);
        }
        // The first x by hand: 1.5 as f64 is 0x3ff8_0000_0000_0000, little-endian at byte 11.
        let le = padded(false);
        assert_eq!(&le.data[11..19], &[0, 0, 0, 0, 0, 0, 0xf8, 0x3f]);
    }

    #[test]
    fn reads_every_type_as_intensity_and_aliases() {
        let cases: [(u8, &[u8], f32); 8] = [
            (PointField::INT8, &[0xfe], -2.0),
            (PointField::UINT8, &[0xfe], 254.0),
            (PointField::INT16, &[0xff, 0xfe], -2.0),
            (PointField::UINT16, &[0x01, 0x02], 258.0),
            (PointField::INT32, &[0xff, 0xff, 0xff, 0xfd], -3.0),
            (PointField::UINT32, &[0, 1, 0, 0], 65536.0),
            (PointField::FLOAT32, &[0x3f, 0x80, 0, 0], 1.0),
            (PointField::FLOAT64, &[0xc0, 0, 0, 0, 0, 0, 0, 0], -2.0),
        ];
        for (name, (datatype, bytes, want)) in
            ["i", "reflectance", "Intensity"].iter().cycle().zip(cases)
        {
            let mut data = vec![0u8; 12];
            data.extend_from_slice(bytes);
            let msg = PointCloud2 {
                height: 1,
                width: 1,
                fields: vec![
                    field("x", 0, PointField::FLOAT32),
                    field("y", 4, PointField::FLOAT32),
                    field("z", 8, PointField::FLOAT32),
                    field(name, 12, datatype),
                ],
                is_bigendian: true,
                point_step: data.len() as u32,
                row_step: data.len() as u32,
                data,
                is_dense: true,
            };
            let cloud = to_cloud(&msg, MAX).unwrap();
            assert_eq!(cloud.intensity, Some(vec![want]), "datatype {datatype}");
        }
    }

    #[test]
    fn nan_points_are_skipped_unless_dense() {
        let mut cloud = PointCloud::with_intensity(
            vec![
                [1.0, 2.0, 3.0],
                [f32::NAN, 0.0, 0.0],
                [4.0, 5.0, f32::INFINITY],
                [6.0; 3],
            ],
            vec![0.1, 0.2, 0.3, 0.4],
        )
        .unwrap();
        let mut msg = from_cloud(&cloud);
        assert!(!msg.is_dense);
        let got = to_cloud(&msg, MAX).unwrap();
        cloud.points = vec![[1.0, 2.0, 3.0], [6.0; 3]];
        cloud.intensity = Some(vec![0.1, 0.4]);
        assert_eq!(got, cloud);
        msg.is_dense = true;
        match to_cloud(&msg, MAX) {
            Err(CloudError::Malformed { detail, .. }) => {
                assert!(
                    detail.contains("is_dense") && detail.contains("point 1"),
                    "{detail}"
                )
            }
            other => panic!("expected Malformed naming is_dense, got {other:?}"),
        }
    }

    #[test]
    fn every_inconsistency_is_refused_naming_its_field() {
        type Edit = fn(&mut PointCloud2);
        let cases: [(Edit, &str); 8] = [
            (|m| m.fields[2].offset = 21, "fields[2].offset 21"),
            (|m| m.fields[3].count = 3, "fields[3].offset 19 + 3 x 8"),
            (|m| m.fields[1].datatype = 9, "fields[1].datatype 9"),
            (|m| m.point_step = 26, "fields[3].offset"),
            (
                |m| m.row_step = 55,
                "point_step 28 x width 2 = 56 bytes exceeds row_step 55",
            ),
            (
                |m| m.data.truncate(119),
                "data holds 119 bytes, fewer than row_step 60 x height 2",
            ),
            (|m| m.fields[0].count = 0, "fields[0].count is 0"),
            (
                |m| {
                    m.height = u32::MAX;
                    m.row_step = u32::MAX;
                },
                "data holds 120 bytes",
            ),
        ];
        for (edit, needle) in cases {
            let mut msg = padded(false);
            edit(&mut msg);
            match to_cloud(&msg, MAX) {
                Err(CloudError::Malformed { detail, .. }) => {
                    assert!(detail.contains(needle), "{detail:?} lacks {needle:?}")
                }
                other => panic!("expected Malformed naming {needle:?}, got {other:?}"),
            }
        }
        assert_eq!(
            to_cloud(&padded(false), 3),
            Err(CloudError::TooManyPoints { got: 4, max: 3 })
        );
        let mut msg = padded(false);
        msg.fields[0].name = "w".into();
        assert_eq!(
            to_cloud(&msg, MAX),
            Err(CloudError::MissingField {
                format: FORMAT,
                field: "z"
            })
        );
        let mut msg = padded(false);
        msg.fields[2].datatype = PointField::INT32;
        match to_cloud(&msg, MAX) {
            Err(CloudError::Unsupported { detail, .. }) => {
                assert!(detail.contains("fields[2].datatype 5 (x)"), "{detail}")
            }
            other => panic!("expected Unsupported, got {other:?}"),
        }
    }

    #[test]
    fn huge_dimensions_allocate_nothing() {
        // u32::MAX x u32::MAX points: refused by the steps and the data, before any allocation.
        let mut msg = padded(false);
        (msg.width, msg.height, msg.point_step, msg.row_step) = (u32::MAX, u32::MAX, 28, u32::MAX);
        assert!(matches!(
            to_cloud(&msg, usize::MAX),
            Err(CloudError::Malformed { .. })
        ));
        // Zero rows or columns are an empty cloud, whatever the steps.
        (msg.width, msg.height) = (0, u32::MAX);
        msg.row_step = 0;
        assert!(to_cloud(&msg, MAX).unwrap().is_empty());
    }

    #[test]
    fn truncated_and_mangled_messages_never_panic() {
        let base = padded(true);
        for len in 0..base.data.len() {
            let mut msg = base.clone();
            msg.data.truncate(len);
            assert!(to_cloud(&msg, MAX).is_err());
        }
        let mut state = 3u32;
        let mut next = move || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        for _ in 0..20_000 {
            let mut msg = base.clone();
            match next() % 6 {
                0 => msg.point_step = next() % 64,
                1 => msg.row_step = next() % 128,
                2 => msg.width = next() % 8,
                3 => msg.height = next() % 8,
                4 => msg.fields[(next() % 4) as usize].offset = next() % 40,
                _ => msg.fields[(next() % 4) as usize].datatype = (next() % 10) as u8,
            }
            let _ = to_cloud(&msg, MAX);
        }
    }

    #[test]
    fn serializes_with_ros_field_names() {
        let msg = from_cloud(&PointCloud::new(vec![[1.0, 2.0, 3.0]]));
        let json = serde_json::to_value(&msg).unwrap();
        for key in [
            "height",
            "width",
            "fields",
            "is_bigendian",
            "point_step",
            "row_step",
            "data",
            "is_dense",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert_eq!(json["fields"][2]["datatype"], 7);
        let back: PointCloud2 = serde_json::from_value(json).unwrap();
        assert_eq!(back, msg);
    }
}
