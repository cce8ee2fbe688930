//! The vehicle's drive along the street: a speed profile that slows in turns, and per-frame
//! sensor poses that follow the road's heading, slope and camber.

use nalgebra::{Matrix3, Vector3};
use rand::Rng;

use super::street::World;
use crate::geometry::Rigid;

/// Height of the Velodyne above the road (KITTI: 1.73 m).
pub const SENSOR_HEIGHT: f64 = 1.73;

/// Sensor poses (Velodyne to world) and timestamps, one per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub poses: Vec<Rigid>,
    pub times: Vec<f64>,
    /// Arc length of each frame along the centreline.
    pub s: Vec<f64>,
}

/// The road length a drive of `frames` frames needs (speed stays under 1.3 m a frame).
pub fn drive_length(frames: usize) -> f64 {
    frames as f64 * 1.3 + 20.0
}

/// Heading change per metre around arc length `s` (absolute curvature).
fn curvature(world: &World, s: f64) -> f64 {
    let (_, a) = world.road.at(s - 3.0);
    let (_, b) = world.road.at(s + 3.0);
    let d = (a[0] * b[1] - a[1] * b[0]).atan2(a[0] * b[0] + a[1] * b[1]);
    d.abs() / 6.0
}

/// The sensor pose standing in the ego lane at arc length `s`.
pub fn pose_at(world: &World, s: f64) -> Rigid {
    let sec = world.section;
    let (p, t) = world.road.at(s);
    let n = [-t[1], t[0]];
    let v = sec.lane_offset;
    let q = [p[0] + n[0] * v, p[1] + n[1] * v];
    let z = world.terrain.height(q[0], q[1]) + sec.road_lift(v) + SENSOR_HEIGHT;
    let g = world.terrain.gradient(q[0], q[1]);
    // Slopes along and across the lane (camber tilts the car towards the road edge).
    let along = g[0] * t[0] + g[1] * t[1];
    let dv = 1e-3;
    let camber = (sec.road_lift(v + dv) - sec.road_lift(v - dv)) / (2.0 * dv);
    let across = g[0] * n[0] + g[1] * n[1] + camber;
    let f = Vector3::new(t[0], t[1], along).normalize();
    let l0 = Vector3::new(n[0], n[1], across).normalize();
    let u = f.cross(&l0).normalize();
    let l = u.cross(&f);
    Rigid::new(
        Matrix3::from_columns(&[f, l, u]),
        Vector3::new(q[0], q[1], z),
    )
}

/// Drives `frames` frames from the world's start, about 1 m a frame, slower in turns.
pub fn drive(world: &World, frames: usize, rng: &mut impl Rng) -> Trajectory {
    let base = rng.random_range(0.8..1.15);
    let wobble_period = rng.random_range(40.0..120.0);
    let phase = rng.random_range(0.0..std::f64::consts::TAU);
    let mut s = world.start_s;
    let mut t = 0.0;
    let mut out = Trajectory {
        poses: Vec::with_capacity(frames),
        times: Vec::with_capacity(frames),
        s: Vec::with_capacity(frames),
    };
    for k in 0..frames {
        out.poses.push(pose_at(world, s));
        out.times.push(t);
        out.s.push(s);
        let wobble = 1.0 + 0.1 * (std::f64::consts::TAU * k as f64 / wobble_period + phase).sin();
        let speed = (base * wobble / (1.0 + 12.0 * curvature(world, s))).min(1.25);
        s += speed;
        // KITTI frames come about every 0.1036 s with small jitter.
        t += 0.1036 + rng.random_range(-0.0005..0.0005);
    }
    out
}
