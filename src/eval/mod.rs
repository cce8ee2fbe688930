//! Repeatability evaluation of keypoint detectors on scan pairs with known relative poses, as
//! in the paper (Eq. 9, Fig. 4-6, Table 4): sweeps over the keypoint count, point noise and
//! downsampling, timing per cloud, and the tables, plots and bird's-eye renderings showing them;
//! repeated over seeds ([`evaluate_seeds`]) with the spread of every figure and the pairs
//! broken down by distance.

mod birdseye;
mod distance;
mod error;
mod multiseed;
mod perturb;
mod plot;
mod protocol;
mod registration;
mod registry;
mod repeatability;
mod report;
mod seeds;
mod spread;
mod timing;

pub use birdseye::{Panel, render_birdseye};
pub use distance::{DEFAULT_EDGES, DistanceBins, pair_distance};
pub use error::EvalError;
pub use multiseed::{DistanceBin, SeedCurve, SeedPoint, SeedsReport, evaluate_seeds};
pub use perturb::{add_gaussian_noise, downsample_by};
pub use plot::{write_plots, write_plots_with, write_seed_plots, write_seed_plots_with};
pub use protocol::{EvalConfig, evaluate, pair_yaw};
pub use registration::{
    Cell, PairOutcome, RegistrationEvalConfig, RegistrationReport, evaluate_registration,
    open3d_peer,
};
pub use registry::{DETECTOR_NAMES, detector_by_name};
pub use repeatability::{PairRepeatability, pair_repeatability, relative_repeatability};
pub use report::{Curve, CurvePoint, EvalReport, PAPER_SECONDS, Timing};
pub use seeds::derive_seed;
pub use spread::Spread;
pub use timing::median;
