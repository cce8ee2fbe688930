mod cli;

use clap::Parser;

fn main() -> anyhow::Result<()> {
    // Before any thread allocates: every command detects, and each detection would otherwise
    // fault its scratch pages in again (see usip::heap).
    usip::heap::keep_freed_blocks();
    cli::Cli::parse().command.run()
}
