//! The Velodyne HDL-64E model: beam pattern, ego-vehicle occlusion, detection, range noise,
//! minimum range and intensity.

use nalgebra::Matrix3;

use super::material::SurfaceClass;
use super::primitive::{Aabb, Ray, V3};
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
    /// Range over which the reported intensity falls to half.
    pub intensity_range: f32,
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

impl SensorModel {
    pub fn hdl64e() -> Self {
        Self {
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
            intensity_range: 38.0,
            ego: vec![
                Aabb {
                    min: V3::new(0.6, -0.85, -2.0),
                    max: V3::new(2.6, 0.85, -0.85),
                },
                Aabb {
                    min: V3::new(-2.4, -0.85, -2.0),
                    max: V3::new(-0.8, 0.85, -0.75),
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

    /// Scans `scene` from `pose` (sensor to world). Points come out ring by ring, top laser
    /// first, each ring counter-clockwise from straight ahead, as in KITTI's files.
    /// `key` seeds every random draw, so a (scene, pose, key) triple always gives the same scan.
    pub fn scan(&self, scene: &Scene, pose: &Rigid, key: u64) -> Scan {
        let rot: Matrix3<f32> = pose.rotation.cast();
        let origin: V3 = pose.translation.cast();
        let step = std::f32::consts::TAU / self.azimuths as f32;
        let mut points = Vec::with_capacity(self.rays());
        let mut intensity = Vec::with_capacity(self.rays());
        let mut ring_of = Vec::with_capacity(self.rays());
        let mut class = Vec::with_capacity(self.rays());
        for (ring, &elev) in self.elevations.iter().enumerate() {
            let (se, ce) = elev.sin_cos();
            // Each laser fires at its own small azimuth phase.
            let phase = unit(mix64(0x5EED ^ ring as u64)) * step;
            for j in 0..self.azimuths {
                let az = phase + j as f32 * step;
                let (sa, ca) = az.sin_cos();
                let local = V3::new(ce * ca, ce * sa, se);
                let local_ray = Ray::new(V3::zeros(), local);
                if self.ego.iter().any(|b| b.hit(&local_ray, 10.0).is_some()) {
                    continue;
                }
                let k = mix64(key ^ ((ring as u64) << 32 | j as u64));
                let ray = Ray::new(origin, rot * local);
                let Some(hit) = scene.cast(&ray, self.max_range, k) else {
                    continue;
                };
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
                    continue;
                }
                let r = hit.t + self.range_noise * gauss(k ^ 0xA3);
                if r < self.min_range || r > self.max_range {
                    continue;
                }
                let p = local * r;
                points.push([p.x, p.y, p.z]);
                let falloff = 1.0 / (1.0 + (r / self.intensity_range).powi(3));
                let i = refl * (0.55 + 0.45 * cos_inc) * falloff * (1.0 + 0.15 * gauss(k ^ 0xA4))
                    + 0.025 * gauss(k ^ 0xA5);
                // KITTI stores reflectance in steps of 0.01.
                intensity.push((i.clamp(0.0, 1.0) * 100.0).floor() / 100.0);
                ring_of.push(ring as u8);
                class.push(m.class);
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
