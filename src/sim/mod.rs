//! A KITTI-style lidar simulator: seeded street scenes, spinning-lidar profiles (HDL-64E,
//! HDL-32E, VLP-16, OS1-64/128) and an Oxford-style pushbroom with submaps, drives with poses,
//! and a writer for KITTI's odometry layout.

pub mod birdseye;
pub mod bvh;
pub mod material;
pub mod primitive;
pub mod profile;
pub mod props;
pub mod pushbroom;
pub mod readme;
pub mod road;
pub mod scene;
pub mod sensor;
pub mod stats;
pub mod street;
pub mod submap;
pub mod terrain;
pub mod trajectory;
pub mod writer;

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

use scene::mix64;
use sensor::{Scan, SensorModel};
use street::World;
use trajectory::Trajectory;

/// A planned sequence: its world and the drive through it.
#[derive(Debug, Clone)]
pub struct SimSequence {
    pub seed: u64,
    pub world: World,
    pub trajectory: Trajectory,
}

/// The seed of sequence `index` of a dataset seeded `seed`.
pub fn sequence_seed(seed: u64, index: usize) -> u64 {
    mix64(seed ^ mix64(index as u64 + 1))
}

impl SimSequence {
    /// Generates the world and drive of `frames` frames from a sequence seed.
    pub fn plan(seed: u64, frames: usize) -> Self {
        let world = World::generate(seed, trajectory::drive_length(frames));
        let mut rng = Pcg64Mcg::seed_from_u64(mix64(seed ^ 0x7AA1));
        let trajectory = trajectory::drive(&world, frames, &mut rng);
        Self {
            seed,
            world,
            trajectory,
        }
    }

    pub fn frames(&self) -> usize {
        self.trajectory.poses.len()
    }

    /// Scans frame `k` (deterministic in the seed and k).
    pub fn scan(&self, sensor: &SensorModel, k: usize) -> Scan {
        sensor.scan(
            &self.world.scene,
            &self.trajectory.poses[k],
            mix64(self.seed ^ mix64(0xF00D + k as u64)),
        )
    }
}
