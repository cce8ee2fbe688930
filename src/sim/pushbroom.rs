//! The Oxford RobotCar pushbroom: a SICK LMS-151 scanning the vertical plane across the
//! vehicle at its front, its line scans taken along the drive at 50 Hz and accumulated into
//! 3DFeat-Net's submaps (60 m of travel, one every 10 m).

use std::collections::VecDeque;

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use rayon::prelude::*;

use super::primitive::V3;
use super::scene::{Scene, mix64};
use super::sensor::SensorModel;
use super::submap::{Submap, SubmapSpec, build_submap};
use super::{SimSequence, trajectory::Trajectory};
use crate::geometry::Rigid;

/// The LMS-151's field of view (270 degrees) and angular step (0.5 degrees).
pub const LMS151_FOV_DEG: f32 = 270.0;
pub const LMS151_STEP_DEG: f32 = 0.5;
/// Line scans a second.
pub const LMS151_RATE_HZ: f64 = 50.0;

/// The line scanner, where it sits and how its lines become submaps.
#[derive(Debug, Clone, PartialEq)]
pub struct Pushbroom {
    /// Range, noise, detection and intensity of each pulse.
    pub pulse: SensorModel,
    /// Scan angles, radians, in the vehicle's y-z plane: 0 straight down, positive towards
    /// the left; the 90 degrees blind sector points up.
    pub angles: Vec<f32>,
    /// Scanner origin in the vehicle frame (the trajectory's pose frame, 1.73 m above the road).
    pub mount: V3,
    pub line_rate: f64,
    pub submap: SubmapSpec,
}

/// Where and when one line scan was taken.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePose {
    /// Vehicle frame to world.
    pub pose: Rigid,
    pub time: f64,
    /// Distance the vehicle has driven since the first line.
    pub travel: f64,
}

/// One line scan's returns, in world coordinates.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LineScan {
    pub points: Vec<[f64; 3]>,
    pub intensity: Vec<f32>,
}

impl Pushbroom {
    /// Oxford RobotCar's front LMS-151, just ahead of the bonnet, 0.63 m above the road.
    pub fn lms151() -> Self {
        let half = LMS151_FOV_DEG / 2.0;
        let n = (LMS151_FOV_DEG / LMS151_STEP_DEG).round() as usize + 1;
        Self {
            pulse: SensorModel::lms151(),
            angles: (0..n)
                .map(|i| (-half + i as f32 * LMS151_STEP_DEG).to_radians())
                .collect(),
            mount: V3::new(2.5, 0.0, -1.1),
            line_rate: LMS151_RATE_HZ,
            submap: SubmapSpec::three_dfeat_net(),
        }
    }

    /// Beam `i`'s unit direction in the vehicle frame (x forward, y left, z up).
    pub fn direction(&self, i: usize) -> V3 {
        let (s, c) = self.angles[i].sin_cos();
        V3::new(0.0, s, -c)
    }

    /// One line scan from the vehicle at `pose`; `key` seeds its draws.
    pub fn line(&self, scene: &Scene, pose: &Rigid, key: u64) -> LineScan {
        let rot: Matrix3<f32> = pose.rotation.cast();
        let mount = Vector3::new(
            self.mount.x as f64,
            self.mount.y as f64,
            self.mount.z as f64,
        );
        let origin64 = pose.rotation * mount + pose.translation;
        let origin: V3 = origin64.cast();
        let mut out = LineScan::default();
        for i in 0..self.angles.len() {
            let local = self.direction(i);
            let Some(echo) = self
                .pulse
                .pulse(scene, origin, &rot, local, mix64(key ^ i as u64))
            else {
                continue;
            };
            let d: Vector3<f64> = (local * echo.range).cast();
            let w = origin64 + pose.rotation * d;
            out.points.push([w.x, w.y, w.z]);
            out.intensity.push(echo.intensity);
        }
        out
    }
}

/// Line poses every `1 / rate` seconds along a trajectory: translation interpolated linearly
/// and rotation spherically between the frames around each line's time.
pub fn line_poses(trajectory: &Trajectory, rate: f64) -> Vec<LinePose> {
    let (poses, times) = (&trajectory.poses, &trajectory.times);
    let Some(&end) = times.last() else {
        return Vec::new();
    };
    let quat = |m: &Matrix3<f64>| {
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*m))
    };
    let mut out: Vec<LinePose> = Vec::new();
    let mut k = 0;
    for l in 0.. {
        let t = times[0] + l as f64 / rate;
        if t > end {
            break;
        }
        while k + 2 < times.len() && times[k + 1] < t {
            k += 1;
        }
        let pose = if times.len() == 1 {
            poses[0]
        } else {
            let a = ((t - times[k]) / (times[k + 1] - times[k])).clamp(0.0, 1.0);
            let r = quat(&poses[k].rotation).slerp(&quat(&poses[k + 1].rotation), a);
            Rigid::new(
                r.to_rotation_matrix().into_inner(),
                poses[k].translation * (1.0 - a) + poses[k + 1].translation * a,
            )
        };
        let travel = out.last().map_or(0.0, |p| {
            p.travel + (pose.translation - p.pose.translation).norm()
        });
        out.push(LinePose {
            pose,
            time: t,
            travel,
        });
    }
    out
}

/// A planned pushbroom drive: its world, trajectory and line poses, long enough for
/// `submaps` submaps.
#[derive(Debug, Clone)]
pub struct PushbroomSequence {
    pub seed: u64,
    pub drive: SimSequence,
    pub lines: Vec<LinePose>,
    pub submaps: usize,
}

impl PushbroomSequence {
    /// Plans a drive of at least the travel `submaps` submaps need (the world is generated
    /// for a frame count that covers it, lengthened until the drive does).
    pub fn plan(seed: u64, submaps: usize, pushbroom: &Pushbroom) -> Self {
        let need = pushbroom.submap.travel_for(submaps);
        let mut frames = (need / 0.9).ceil() as usize + 2;
        loop {
            let drive = SimSequence::plan(seed, frames);
            let lines = line_poses(&drive.trajectory, pushbroom.line_rate);
            if lines.last().is_some_and(|l| l.travel >= need) {
                return Self {
                    seed,
                    drive,
                    lines,
                    submaps,
                };
            }
            frames = frames * 5 / 4 + 1;
        }
    }

    /// The lines of submap `k`: travel in [k spacing, k spacing + length).
    pub fn submap_lines(&self, spec: &SubmapSpec, k: usize) -> std::ops::Range<usize> {
        let a = k as f64 * spec.spacing;
        let b = a + spec.length;
        let lo = self.lines.partition_point(|l| l.travel < a);
        let hi = self.lines.partition_point(|l| l.travel < b);
        lo..hi
    }

    /// Line scan `l` (deterministic in the seed and l).
    pub fn scan_line(&self, pushbroom: &Pushbroom, l: usize) -> LineScan {
        pushbroom.line(
            &self.drive.world.scene,
            &self.lines[l].pose,
            mix64(self.seed ^ mix64(0xB0B0_0000 + l as u64)),
        )
    }

    /// Builds every submap in order and hands each to `each` with the time of its middle
    /// line. Lines are scanned in parallel, once each, and dropped when no later submap
    /// needs them.
    pub fn for_each_submap<E>(
        &self,
        pushbroom: &Pushbroom,
        mut each: impl FnMut(usize, Submap, f64) -> Result<(), E>,
    ) -> Result<(), E> {
        let spec = &pushbroom.submap;
        let mut cache: VecDeque<LineScan> = VecDeque::new();
        let mut first = 0;
        for k in 0..self.submaps {
            let range = self.submap_lines(spec, k);
            // Windows only move forward: drop the lines before this one, scan the new ones.
            while first < range.start && !cache.is_empty() {
                cache.pop_front();
                first += 1;
            }
            if cache.is_empty() {
                first = range.start;
            }
            let fresh: Vec<LineScan> = (first + cache.len()..range.end)
                .into_par_iter()
                .map(|l| self.scan_line(pushbroom, l))
                .collect();
            cache.extend(fresh);
            let mut points = Vec::new();
            let mut intensity = Vec::new();
            for line in cache.iter().take(range.len()) {
                points.extend_from_slice(&line.points);
                intensity.extend_from_slice(&line.intensity);
            }
            let mid = if range.is_empty() {
                range.start.min(self.lines.len() - 1)
            } else {
                (range.start + range.end - 1) / 2
            };
            let mid = &self.lines[mid];
            let submap = build_submap(
                &points,
                &intensity,
                &mid.pose.rotation,
                &mid.pose.translation,
                spec.crop,
                spec.voxel,
            );
            each(k, submap, mid.time)?;
        }
        Ok(())
    }
}
