//! USIP: unsupervised stable interest point detection for 3D lidar point clouds
//! (Li and Lee, ICCV 2019), with the service that serves it.

pub mod affinity;
pub mod atomic_file;
pub mod bench;
pub mod classical;
pub mod client;
pub mod cloud;
pub mod descriptor;
pub mod detect;
pub mod eval;
pub mod geometry;
pub mod heap;
pub mod inference;
pub mod kernels;
pub mod kitti;
pub mod model;
pub mod paths;
pub mod pipeline;
pub mod plot;
pub mod preprocess;
pub mod register;
pub mod require;
pub mod serve;
pub mod sim;
pub mod train;
