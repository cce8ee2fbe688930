//! The README a simulated dataset carries: the command that made it (the trainer quotes its
//! "Made by" line), the layout, the sensor profile and per-sequence figures.

use super::profile::SensorProfile;
use super::pushbroom::Pushbroom;
use super::sensor::SensorModel;
use super::writer::{DatasetSpec, SequenceSummary};

/// The `usip simulate` command line; the default profile is left out, so HDL-64E datasets keep
/// the README they always had.
fn command(spec: &DatasetSpec, profile: SensorProfile) -> String {
    let sensor = if profile == SensorProfile::default() {
        String::new()
    } else {
        format!("--sensor {} ", profile.name())
    };
    format!(
        "usip simulate {sensor}--sequences {} --frames {} --seed {}",
        spec.sequences, spec.frames, spec.seed
    )
}

fn table(s: &mut String, seqs: &[SequenceSummary]) {
    for q in seqs {
        s.push_str(&format!(
            "| {} | {} | {} | {:.0} | {:.1} | {} |\n",
            q.id,
            q.frames,
            q.points,
            q.points as f64 / q.frames.max(1) as f64,
            q.path_length,
            q.primitives
        ));
    }
}

/// The sensor sentence of a spinning profile.
fn spinning_sensor(sensor: &SensorModel) -> String {
    let lasers = sensor.elevations.len();
    if sensor.profile == SensorProfile::Hdl64e {
        return format!(
            "Sensor: HDL-64E model, {lasers} lasers at KITTI's measured elevations, {} firings a \
             revolution, range {}..{} m, range noise {} m, random drop {}, ego bonnet and boot \
             occlusion.",
            sensor.azimuths,
            sensor.min_range,
            sensor.max_range,
            sensor.range_noise,
            sensor.drop_rate,
        );
    }
    let deg = |r: f32| r.to_degrees();
    let (top, bottom) = sensor
        .elevations
        .iter()
        .fold((f32::MIN, f32::MAX), |(a, b), &e| (a.max(e), b.min(e)));
    format!(
        "Sensor: {} model (`--sensor {}`), {lasers} lasers at its datasheet elevations \
         ({:+.2} to {:+.2} degrees), {} firings a revolution, range {}..{} m, range noise {} m, \
         random drop {}, mounted where KITTI's HDL-64E was (1.73 m up, same car), ego bonnet \
         and boot occlusion.",
        sensor.profile.label(),
        sensor.profile.name(),
        deg(top),
        deg(bottom),
        sensor.azimuths,
        sensor.min_range,
        sensor.max_range,
        sensor.range_noise,
        sensor.drop_rate,
    )
}

pub fn spinning_readme(
    spec: &DatasetSpec,
    sensor: &SensorModel,
    seqs: &[SequenceSummary],
) -> String {
    let mut s = format!(
        "# Simulated KITTI-style odometry data\n\n\
         Made by `{}` (usip {}).\n\
         Same seed, same bytes. Layout and conventions as KITTI odometry: \
         `sequences/NN/velodyne/%06d.bin` (float32 x, y, z, reflectance in the Velodyne frame), \
         `sequences/NN/calib.txt` (P0..P3 and Tr from KITTI sequence 00, Tr made orthonormal), \
         `sequences/NN/times.txt`, `poses/NN.txt` (camera-0 poses; Velodyne pose = Tr^-1 P Tr).\n\n\
         {} \
         Scans are not motion-distorted (each is taken from one pose). No moving objects: \
         pedestrians, cyclists and cars are static.\n\n\
         | sequence | frames | points | mean points/scan | path m | primitives |\n|---|---|---|---|---|---|\n",
        command(spec, sensor.profile),
        env!("CARGO_PKG_VERSION"),
        spinning_sensor(sensor),
    );
    table(&mut s, seqs);
    s
}

pub fn pushbroom_readme(spec: &DatasetSpec, pb: &Pushbroom, seqs: &[SequenceSummary]) -> String {
    let sub = &pb.submap;
    let p = &pb.pulse;
    let mut s = format!(
        "# Simulated pushbroom submaps (Oxford RobotCar as processed by 3DFeat-Net)\n\n\
         Made by `{}` (usip {}).\n\
         Same seed, same bytes. KITTI odometry layout, one submap a frame: \
         `sequences/NN/velodyne/%06d.bin` (float32 x, y, z, reflectance in the submap frame), \
         `sequences/NN/times.txt` (time of the submap's middle line scan), `poses/NN.txt` \
         (camera-0 poses through `calib.txt`, KITTI sequence 00's; Tr^-1 P Tr is the submap \
         frame's ground-truth pose).\n\n\
         Sensor: SICK LMS-151 (`--sensor pushbroom`), {} beams over {:.0} degrees in the \
         vertical plane across the vehicle (blind sector up), {} line scans a second, range \
         {}..{} m, range noise {} m, random drop {}, mounted at the front ({:.2} m ahead of and \
         {:.2} m below the trajectory's pose, {:.2} m above the road). Each line is taken from \
         one pose interpolated along the drive.\n\n\
         Submaps: the lines of {} m of travel, one submap every {} m; the points are recentred \
         on their centroid (the frame's origin; axes the vehicle's at the middle line), cropped \
         to {} m around it and averaged on a {} m grid. Normals are not stored: compute them \
         from 9 neighbours oriented towards the origin (the centroid), as the USIP pipeline \
         does at load. The paper then samples 16,384 points.\n\n\
         | sequence | submaps | points | mean points/submap | path m | primitives |\n|---|---|---|---|---|---|\n",
        command(spec, SensorProfile::Pushbroom),
        env!("CARGO_PKG_VERSION"),
        pb.angles.len(),
        pb.angles.last().unwrap_or(&0.0).to_degrees()
            - pb.angles.first().unwrap_or(&0.0).to_degrees(),
        pb.line_rate,
        p.min_range,
        p.max_range,
        p.range_noise,
        p.drop_rate,
        pb.mount.x,
        -pb.mount.z,
        super::trajectory::SENSOR_HEIGHT as f32 + pb.mount.z,
        sub.length,
        sub.spacing,
        sub.crop,
        sub.voxel,
    );
    table(&mut s, seqs);
    s
}
