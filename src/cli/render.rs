//! `srsv render`.

use std::path::PathBuf;

use clap::Args;
use srsv_lab::render::RenderOptions;

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A recording written by `srsv eval --record`.
    input: PathBuf,
    /// Output: `.svg` or `.png` (one image), or `.gif` (the episode animated).
    #[arg(short, long)]
    output: PathBuf,
    /// Image width in pixels (default: 900 for DubinsCar, 1400 above 128 cars, 1500 for SMAC;
    /// GIFs 640 and 960).
    #[arg(long)]
    width: Option<u32>,
    /// GIF: a frame every this many recorded steps.
    #[arg(long, default_value_t = 2)]
    stride: usize,
    /// GIF, DubinsCar: each car's path over its last this many steps (0: from the start).
    #[arg(long, default_value_t = 24)]
    trail: usize,
    /// GIF: frames per second.
    #[arg(long, default_value_t = 12)]
    fps: u32,
}

pub fn run(a: RenderArgs) -> anyhow::Result<()> {
    srsv_train::run_dir::check_output_file(&a.output)?;
    // A signal mid-drawing leaves no half-drawn temporary file.
    super::signals::remove_on_signal(srsv_lab::render::temp_sibling(&a.output));
    let opts = RenderOptions { width: a.width, stride: a.stride, trail: (a.trail > 0).then_some(a.trail), fps: a.fps };
    srsv_lab::render::render(&a.input, &a.output, &opts)?;
    println!("wrote {}", a.output.display());
    Ok(())
}
