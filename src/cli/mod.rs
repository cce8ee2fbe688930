//! The `usip` command line: one file per subcommand.

use clap::{Parser, Subcommand};

/// USIP keypoint detector for 3D lidar point clouds.
#[derive(Debug, Parser)]
#[command(name = "usip", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {}

impl Command {
    pub fn run(self) -> anyhow::Result<()> {
        match self {}
    }
}
