//! The `usip` command line: one file per subcommand.

mod eval;
mod render;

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
    Eval(eval::EvalArgs),
    Render(render::RenderArgs),
}

impl Command {
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Command::Eval(args) => args.run(),
            Command::Render(args) => args.run(),
        }
    }
}
