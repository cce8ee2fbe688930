//! The spinning-lidar model: beam pattern, ego-vehicle occlusion, detection, range noise,
//! minimum range and intensity. `hdl64e()` is KITTI's sensor; the other datasheet profiles are
//! in `profile.rs`, and the pushbroom line scanner reuses [`SensorModel::pulse`].

use nalgebra::Matrix3;

use super::material::SurfaceClass;
use super::primitive::{Aabb, Ray, V3};
use super::profile::SensorProfile;
use super::scene::{Scene, mix64, unit};
use crate::cloud::PointCloud;
use crate::geometry::Rigid;

/// Elevation of each laser, top first (degrees), as measured in the Velodyne frame of real
/// KITTI scans: the median elevation of each of the 64 rings in `kitti-real/00000[0-5].bin`
/// (upper block about +2.6 to -7.8, lower block about -8.4 to -23.7).
pub const HDL64E_ELEVATION_DEG: [f32; 64] = [
    2.610, 2.233, 1.986, 1.540, 1.250, 0.838, 0.567, 0.183, -0.163, -0.572, -0.868, -1.210, -1.565,
    -1.865, -2.171, -2.523, -2.839, -3.241, -3.516, -3.913, -4.217, -4.582, -4.889, -5.182, -5.546,
    -5.856, -6.150, -6.415, -6.781, -7.143, -7.381, -7.766, -8.395, -8.913, -9.373, -9.763,
    -10.221, -10.822, -11.318, -11.743, -12.196, -12.620, -13.150, -13.668, -14.240, -14.679,
    -15.177, -15.545, -16.169, -16.694, -17.257, -17.714, -18.209, -18.628, -19.068, -19.626,
    -20.126, -20.785, -21.255, -21.678, -22.113, -22.749, -23.209, -23.741,
];

/// Sensor parameters; `hdl64e()` gives the KITTI configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorModel {
    /// The `--sensor` profile these parameters came from (named in the dataset's README).
    pub profile: SensorProfile,
    /// Laser elevations, radians, top first.
    pub elevations: Vec<f32>,
    /// Firings per revolution per laser.
    pub azimuths: usize,
    pub max_range: f32,
    /// Returns closer than this are removed (KITTI holds almost none under 2.5 m).
    pub min_range: f32,
    /// Standard deviation of the range error, metres.
    pub range_noise: f32,
    /// Fraction of returns lost at random.
    pub drop_rate: f32,
    /// Range at which a white (reflectance 1) surface seen head-on reaches the detection knee.
    pub detection_range: f32,
    /// Range at which the reported intensity has fallen to half (KITTI's falls steeply past
    /// about 30 m: median ground reflectance 0.3 up to 30 m, 0.12 at 30-40 m, 0 beyond 40 m).
    pub intensity_range: f32,
    /// Fraction of returns reported with intensity 0 regardless of surface (KITTI: about 5%
    /// of near returns).
    pub zero_rate: f32,
    /// Ego-vehicle parts (bonnet, boot) in the sensor frame that block low beams.
    pub ego: Vec<Aabb>,
}

/// One simulated revolution: the cloud in the sensor frame plus per-point ring and class.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    pub cloud: PointCloud,
    pub ring: Vec<u8>,
    pub class: Vec<SurfaceClass>,
}

/// What one pulse brought back: the measured range and intensity and the surface's class.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Echo {
    pub range: f32,
    pub intensity: f32,
    pub class: SurfaceClass,
}

impl SensorModel {
    pub fn hdl64e() -> Self {
        Self {
            profile: SensorProfile::Hdl64e,
            elevations: HDL64E_ELEVATION_DEG
                .iter()
                .map(|d| d.to_radians())
                .collect(),
            azimuths: 2160,
            max_range: 120.0,
            min_range: 2.5,
            range_noise: 0.02,
            drop_rate: 0.02,
            detection_range: 70.0,
            intensity_range: 32.0,
            zero_rate: 0.05,
            // Fitted to the azimuth sectors that are empty in every real scan's low rings:
            // bonnet ahead (rings below -20.5 deg, +-20 deg), boot behind (below -18 deg,
            // +-30 deg), and two thin posts of the sensor rig at -70 and -158 deg.
            ego: vec![
                Aabb {
                    min: V3::new(0.5, -0.78, -2.0),
                    max: V3::new(2.4, 0.78, -0.9),
                },
                Aabb {
                    min: V3::new(-2.3, -1.0, -2.0),
                    max: V3::new(-0.5, 1.0, -0.75),
                },
                Aabb {
                    min: V3::new(0.17, -0.85, -2.0),
                    max: V3::new(0.37, -0.65, -0.22),
                },
                Aabb {
                    min: V3::new(-0.87, -0.38, -2.0),
                    max: V3::new(-0.79, -0.30, -0.21),
                },
            ],
        }
    }

    /// Scales the firing count (tests use fewer firings to stay fast).
    pub fn with_azimuths(mut self, azimuths: usize) -> Self {
        self.azimuths = azimuths.max(1);
        self
    }

    /// Total rays per revolution.
    pub fn rays(&self) -> usize {
        self.elevations.len() * self.azimuths
    }

    /// Azimuth step between firings, radians.
    pub fn azimuth_step(&self) -> f32 {
        std::f32::consts::TAU / self.azimuths as f32
    }

    /// The small azimuth phase at which laser `ring` fires (each laser has its own).
    pub fn phase(&self, ring: usize) -> f32 {
        unit(mix64(0x5EED ^ ring as u64)) * self.azimuth_step()
    }

    /// Unit direction (sensor frame) of laser `ring`'s firing `j`: elevation from the beam
    /// table, azimuth `phase + j * step` counter-clockwise from straight ahead.
    pub fn direction(&self, ring: usize, j: usize) -> V3 {
        let (se, ce) = self.elevations[ring].sin_cos();
        let az = self.phase(ring) + j as f32 * self.azimuth_step();
        let (sa, ca) = az.sin_cos();
        V3::new(ce * ca, ce * sa, se)
    }

    /// Fires one pulse along `local` (unit, sensor frame) from a sensor at `origin` turned by
    /// `rot`: detection from reflectance, incidence and range, random drop, range noise, the
    /// range limits and the intensity. `k` seeds every draw of this pulse.
    pub fn pulse(
        &self,
        scene: &Scene,
        origin: V3,
        rot: &Matrix3<f32>,
        local: V3,
        k: u64,
    ) -> Option<Echo> {
        let ray = Ray::new(origin, rot * local);
        let hit = scene.cast(&ray, self.max_range, k)?;
        let m = &scene.materials[hit.material as usize];
        let cos_inc = hit.normal.dot(&-ray.dir).clamp(0.0, 1.0);
        let refl = if hit.interior {
            m.reflectance * 0.6
        } else {
            m.reflectance
        };
        // Received power ~ reflectance * incidence / range^2; detection saturates past a knee.
        let snr = refl * (0.3 + 0.7 * cos_inc) * (self.detection_range / hit.t).powi(2);
        let p_detect = 1.0 - (-4.0 * snr * snr).exp();
        if unit(k ^ 0xA1) >= p_detect || unit(k ^ 0xA2) < self.drop_rate {
            return None;
        }
        let r = hit.t + self.range_noise * gauss(k ^ 0xA3);
        if r < self.min_range || r > self.max_range {
            return None;
        }
        let falloff = 1.0 / (1.0 + (r / self.intensity_range).powi(6));
        let i = if unit(k ^ 0xA6) < self.zero_rate {
            0.0
        } else {
            refl * (0.75 + 0.25 * cos_inc) * falloff * (1.0 + 0.12 * gauss(k ^ 0xA4))
                + 0.02 * gauss(k ^ 0xA5)
        };
        Some(Echo {
            range: r,
            // KITTI stores reflectance in steps of 0.01.
            intensity: (i.clamp(0.0, 1.0) * 100.0).floor() / 100.0,
            class: m.class,
        })
    }

    /// Scans `scene` from `pose` (sensor to world). Points come out ring by ring, top laser
    /// first, each ring counter-clockwise from straight ahead, as in KITTI's files.
    /// `key` seeds every random draw, so a (scene, pose, key) triple always gives the same scan.
    pub fn scan(&self, scene: &Scene, pose: &Rigid, key: u64) -> Scan {
        let rot: Matrix3<f32> = pose.rotation.cast();
        let origin: V3 = pose.translation.cast();
        let mut points = Vec::with_capacity(self.rays());
        let mut intensity = Vec::with_capacity(self.rays());
        let mut ring_of = Vec::with_capacity(self.rays());
        let mut class = Vec::with_capacity(self.rays());
        for ring in 0..self.elevations.len() {
            for j in 0..self.azimuths {
                let local = self.direction(ring, j);
                let local_ray = Ray::new(V3::zeros(), local);
                if self.ego.iter().any(|b| b.hit(&local_ray, 10.0).is_some()) {
                    continue;
                }
                let k = mix64(key ^ ((ring as u64) << 32 | j as u64));
                let Some(echo) = self.pulse(scene, origin, &rot, local, k) else {
                    continue;
                };
                let p = local * echo.range;
                points.push([p.x, p.y, p.z]);
                intensity.push(echo.intensity);
                ring_of.push(ring as u8);
                class.push(echo.class);
            }
        }
        Scan {
            cloud: PointCloud {
                points,
                intensity: Some(intensity),
            },
            ring: ring_of,
            class,
        }
    }
}

/// A standard normal draw from a key (Box–Muller).
fn gauss(key: u64) -> f32 {
    let u1 = unit(key).max(1e-7);
    let u2 = unit(key ^ 0x9E37);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}
