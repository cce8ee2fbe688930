//! The `usip` command line: one file per subcommand.

mod bench;
mod client;
mod detect;
mod eval;
mod loadgen;
mod outcome;
mod overload;
mod probe;
mod proc_stats;
mod quantize;
mod register;
mod render;
mod serve;
mod sim_compare;
mod simulate;
mod soak;
mod train;
mod train_descriptor;
mod wire;

use clap::{Parser, Subcommand};

/// USIP keypoint detector for 3D lidar point clouds.
#[derive(Debug, Parser)]
#[command(name = "usip", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    Detect(detect::DetectArgs),
    Train(train::TrainArgs),
    TrainDescriptor(train_descriptor::TrainDescriptorArgs),
    Bench(bench::BenchArgs),
    /// Stream many scans to `usip serve` replicas: balanced, retried, resumable, shardable.
    Client(client::ClientArgs),
    /// Exit 0 when a local server is ready (for container health checks).
    Probe(probe::ProbeArgs),
    /// Simulate KITTI-style lidar sequences (or time the simulator with --bench).
    Simulate(simulate::SimulateArgs),
    /// Compare simulated scans with real KITTI scans: statistics and a bird's-eye PNG.
    SimCompare(sim_compare::SimCompareArgs),
    Serve(serve::ServeArgs),
    /// Drive a running server with real KITTI scans beside in-process detection; report throughput and latency.
    Loadgen(loadgen::LoadgenArgs),
    /// Hold a server under many streams plus HTTP for minutes; check its memory and descriptors stay flat.
    Soak(soak::SoakArgs),
    /// Burst a server at a multiple of its sustainable rate; check shedding, deadlines and recovery.
    Overload(overload::OverloadArgs),
    Eval(eval::EvalArgs),
    Register(register::RegisterArgs),
    Render(render::RenderArgs),
    Quantize(quantize::QuantizeArgs),
}

impl Command {
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Command::Detect(a) => a.run(),
            Command::Train(a) => a.run(),
            Command::TrainDescriptor(a) => a.run(),
            Command::Bench(a) => a.run(),
            Command::Client(a) => a.run(),
            Command::Probe(a) => a.run(),
            Command::Simulate(a) => a.run(),
            Command::SimCompare(a) => a.run(),
            Command::Serve(a) => a.run(),
            Command::Loadgen(a) => loadgen::run(a),
            Command::Soak(a) => soak::run(a),
            Command::Overload(a) => overload::run(a),
            Command::Eval(args) => args.run(),
            Command::Register(args) => args.run(),
            Command::Render(args) => args.run(),
            Command::Quantize(args) => args.run(),
        }
    }
}
