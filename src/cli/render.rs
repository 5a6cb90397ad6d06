//! `srsv render`.

use std::path::PathBuf;

use clap::Args;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A recording written by `srsv eval --record`.
    input: PathBuf,
    /// Output image, `.svg` or `.png`.
    #[arg(short, long)]
    output: PathBuf,
}

pub fn run(a: RenderArgs) -> anyhow::Result<()> {
    srsv_train::run_dir::check_output_file(&a.output)?;
    srsv_lab::render::render(&a.input, &a.output)?;
    println!("wrote {}", a.output.display());
    Ok(())
}
