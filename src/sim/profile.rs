//! The `usip simulate --sensor` profiles: each lidar's published beam geometry, range and
//! noise, mapped onto the simulator's sensor model. Sources and realism figures are in
//! docs/simulator.md.

use clap::ValueEnum;

use super::primitive::{Aabb, V3};
use super::sensor::SensorModel;

/// A lidar the simulator can imitate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, ValueEnum)]
pub enum SensorProfile {
    /// Velodyne HDL-64E as in KITTI (64 lasers at KITTI's measured elevations, 2,160 firings).
    #[default]
    #[value(name = "hdl64e")]
    Hdl64e,
    /// Velodyne HDL-32E: 32 lasers, +10.67 to -30.67 degrees, 2,170 firings at 10 Hz, 100 m.
    #[value(name = "hdl32e")]
    Hdl32e,
    /// Velodyne VLP-16: 16 lasers, +15 to -15 degrees, 1,808 firings at 10 Hz, 100 m.
    #[value(name = "vlp16")]
    Vlp16,
    /// Ouster OS1-64 (Rev 6, uniform beams): 64 beams over +-22.5 degrees, 1,024 columns, 120 m.
    #[value(name = "os1-64")]
    Os1x64,
    /// Ouster OS1-128 (Rev 6): 128 beams over +-22.5 degrees, 1,024 columns, 120 m.
    #[value(name = "os1-128")]
    Os1x128,
    /// SICK LMS-151 pushbroom as on Oxford RobotCar, accumulated into 3DFeat-Net submaps.
    #[value(name = "pushbroom")]
    Pushbroom,
}

impl SensorProfile {
    pub const ALL: [SensorProfile; 6] = [
        Self::Hdl64e,
        Self::Hdl32e,
        Self::Vlp16,
        Self::Os1x64,
        Self::Os1x128,
        Self::Pushbroom,
    ];

    /// The `--sensor` value.
    pub fn name(self) -> &'static str {
        match self {
            Self::Hdl64e => "hdl64e",
            Self::Hdl32e => "hdl32e",
            Self::Vlp16 => "vlp16",
            Self::Os1x64 => "os1-64",
            Self::Os1x128 => "os1-128",
            Self::Pushbroom => "pushbroom",
        }
    }

    /// The product name.
    pub fn label(self) -> &'static str {
        match self {
            Self::Hdl64e => "HDL-64E",
            Self::Hdl32e => "HDL-32E",
            Self::Vlp16 => "VLP-16",
            Self::Os1x64 => "OS1-64",
            Self::Os1x128 => "OS1-128",
            Self::Pushbroom => "SICK LMS-151 pushbroom",
        }
    }

    /// The spinning sensor of this profile; `None` for the pushbroom (see `pushbroom.rs`).
    pub fn spinning(self) -> Option<SensorModel> {
        match self {
            Self::Hdl64e => Some(SensorModel::hdl64e()),
            Self::Hdl32e => Some(SensorModel::hdl32e()),
            Self::Vlp16 => Some(SensorModel::vlp16()),
            Self::Os1x64 => Some(SensorModel::os1_64()),
            Self::Os1x128 => Some(SensorModel::os1_128()),
            Self::Pushbroom => None,
        }
    }
}

/// HDL-32E laser elevations (degrees, top first): -30.67 to +10.67 in steps of 4/3 degree, as
/// listed (to 0.01 degree) in the HDL-32E user's manual's vertical-angle table.
pub const HDL32E_ELEVATION_DEG: [f32; 32] = [
    10.67, 9.33, 8.00, 6.67, 5.33, 4.00, 2.67, 1.33, 0.00, -1.33, -2.67, -4.00, -5.33, -6.67,
    -8.00, -9.33, -10.67, -12.00, -13.33, -14.67, -16.00, -17.33, -18.67, -20.00, -21.33, -22.67,
    -24.00, -25.33, -26.67, -28.00, -29.33, -30.67,
];

/// VLP-16 laser elevations (degrees, top first): -15 to +15 in 2 degree steps (user manual).
pub const VLP16_ELEVATION_DEG: [f32; 16] = [
    15.0, 13.0, 11.0, 9.0, 7.0, 5.0, 3.0, 1.0, -1.0, -3.0, -5.0, -7.0, -9.0, -11.0, -13.0, -15.0,
];

/// Half the OS1's vertical field of view (Rev 6: 45 degrees, +22.5 to -22.5).
pub const OS1_HALF_FOV_DEG: f32 = 22.5;

/// OS1 beam elevations (degrees, top first) of the uniform beam configuration: `beams`
/// evenly spaced from +22.5 to -22.5.
pub fn os1_elevation_deg(beams: usize) -> Vec<f32> {
    let step = 2.0 * OS1_HALF_FOV_DEG / (beams.max(2) - 1) as f32;
    (0..beams)
        .map(|i| OS1_HALF_FOV_DEG - i as f32 * step)
        .collect()
}

/// The HDL-64E's tuned detection knee (70 m) scaled by a datasheet maximum range against the
/// HDL-64E's 120 m: the other profiles have no real scans here to tune against.
pub fn detection_range_for(max_range: f32) -> f32 {
    70.0 * max_range / 120.0
}

/// The car's bonnet and boot (the HDL-64E's first two ego boxes): every spinning profile sits
/// where KITTI's did, 1.73 m above the road on the same car. KITTI's two rig posts are its own.
fn car_body() -> Vec<Aabb> {
    vec![
        Aabb {
            min: V3::new(0.5, -0.78, -2.0),
            max: V3::new(2.4, 0.78, -0.9),
        },
        Aabb {
            min: V3::new(-2.3, -1.0, -2.0),
            max: V3::new(-0.5, 1.0, -0.75),
        },
    ]
}

/// A datasheet spinning lidar on KITTI's car: the HDL-64E's pulse model with the datasheet's
/// range and noise, no zero-intensity quirk (that is KITTI's calibration).
fn spinning(
    profile: SensorProfile,
    elevations_deg: &[f32],
    azimuths: usize,
    max_range: f32,
    min_range: f32,
    range_noise: f32,
) -> SensorModel {
    let detection_range = detection_range_for(max_range);
    SensorModel {
        profile,
        elevations: elevations_deg.iter().map(|d| d.to_radians()).collect(),
        azimuths,
        max_range,
        min_range,
        range_noise,
        drop_rate: 0.02,
        detection_range,
        intensity_range: 32.0 * detection_range / 70.0,
        zero_rate: 0.0,
        ego: car_body(),
    }
}

impl SensorModel {
    /// HDL-32E at 10 Hz: the 32 lasers fire every 46.08 us, 2,170 firings a revolution
    /// (0.166 degrees; about 695,000 points a second as the datasheet gives), 100 m, 2 cm.
    pub fn hdl32e() -> Self {
        spinning(
            SensorProfile::Hdl32e,
            &HDL32E_ELEVATION_DEG,
            2170,
            100.0,
            1.0,
            0.02,
        )
    }

    /// VLP-16 at 10 Hz: a firing cycle every 55.296 us, 1,808 a revolution (0.199 degrees;
    /// about 290,000 points a second), 100 m, 3 cm typical accuracy.
    pub fn vlp16() -> Self {
        spinning(
            SensorProfile::Vlp16,
            &VLP16_ELEVATION_DEG,
            1808,
            100.0,
            1.0,
            0.03,
        )
    }

    /// OS1-64 in the 1024x10 mode: 64 uniform beams, 0.8-120 m (80 % target), 3 cm (the
    /// range repeatability at SNR 100). The 1.6 cm beam-to-origin offset is ignored: the
    /// driver's xyz accounts for it, and it moves where a beam lands by less than the noise.
    pub fn os1_64() -> Self {
        spinning(
            SensorProfile::Os1x64,
            &os1_elevation_deg(64),
            1024,
            120.0,
            0.8,
            0.03,
        )
    }

    /// OS1-128 in the 1024x10 mode: 128 uniform beams, otherwise as [`SensorModel::os1_64`].
    pub fn os1_128() -> Self {
        spinning(
            SensorProfile::Os1x128,
            &os1_elevation_deg(128),
            1024,
            120.0,
            0.8,
            0.03,
        )
    }

    /// The SICK LMS-151's pulse (the pushbroom's beam geometry is in `pushbroom.rs`): 50 m,
    /// 0.5 m minimum, 12 mm statistical error; no laser rings or ego boxes.
    pub fn lms151() -> Self {
        let mut s = spinning(SensorProfile::Pushbroom, &[], 0, 50.0, 0.5, 0.012);
        s.ego.clear();
        s
    }
}
