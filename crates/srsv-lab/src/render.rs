//! `srsv render`: draws a recorded episode (JSON lines) as SVG or PNG, or animates it as a GIF,
//! with plotters.
//!
//! DubinsCar: obstacles in grey, each car's path in its own colour from its start (small dot)
//! to its final position (dot with a black outline), its goal as a ring of the reach radius
//! (shaded when the car reached it), and a red cross where a collision began. A GIF frame draws
//! the same up to its step, each path cut to its last `trail` steps.
//!
//! SMAC: six snapshots of the battle on one image; a GIF shows every `stride`-th step.

use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;

use srsv_envs::error::quote_short;
use srsv_train::error::{Error, Result};

/// The output format, from the file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    /// Scalable vector graphics.
    Svg,
    /// Portable network graphics.
    Png,
    /// An animated GIF, one frame per `stride` steps.
    Gif,
}

impl ImageFormat {
    /// The format of `path` by extension.
    pub fn of(path: &Path) -> Result<Self> {
        match path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).as_deref() {
            Some("svg") => Ok(ImageFormat::Svg),
            Some("png") => Ok(ImageFormat::Png),
            Some("gif") => Ok(ImageFormat::Gif),
            _ => Err(Error::input(format!(
                "{}: output must end in .svg, .png or .gif (.gif: an animation, srsv render only)",
                path.display()
            ))),
        }
    }
}

/// Registers the embedded font plotters measures and draws text with.
pub(crate) fn ensure_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded DejaVu fonts are valid TrueType files.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

/// A temporary sibling of `out` with the same extension (plotters picks the format from it):
/// the drawing goes there and is renamed onto `out` when whole.
pub fn temp_sibling(out: &Path) -> PathBuf {
    let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("tmp");
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("out");
    out.with_file_name(format!(".{stem}.tmp-{}.{ext}", std::process::id()))
}

/// Something that draws itself on any plotters backend.
pub(crate) trait Drawing {
    /// Draws on `root`; errors are plotters' messages.
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> std::result::Result<(), String>;
}

/// Draws `drawing` into `out` (SVG or PNG by extension) via a temporary file and a rename.
pub(crate) fn draw_to_file(out: &Path, size: (u32, u32), drawing: &impl Drawing) -> Result<()> {
    let format = ImageFormat::of(out)?;
    srsv_train::run_dir::check_output_file(out)?;
    let tmp = temp_sibling(out);
    ensure_font();
    let res = match format {
        ImageFormat::Svg => {
            let root = SVGBackend::new(&tmp, size).into_drawing_area();
            drawing.draw(&root).and_then(|_| root.present().map_err(|e| e.to_string()))
        }
        ImageFormat::Png => {
            let root = BitMapBackend::new(&tmp, size).into_drawing_area();
            drawing.draw(&root).and_then(|_| root.present().map_err(|e| e.to_string()))
        }
        ImageFormat::Gif => {
            return Err(Error::input(format!("{}: a still image is .svg or .png", out.display())));
        }
    };
    finish(out, &tmp, res)
}

/// Renames the finished temporary file over `out`, or removes it and reports the drawing error.
fn finish(out: &Path, tmp: &Path, res: std::result::Result<(), String>) -> Result<()> {
    match res {
        Ok(()) => std::fs::rename(tmp, out).map_err(|e| Error::io(out, e)),
        Err(msg) => {
            let _ = std::fs::remove_file(tmp);
            Err(Error::Internal(format!("drawing {}: {msg}", out.display())))
        }
    }
}

#[derive(Debug, Deserialize)]
struct ObstacleRec {
    center: [f32; 2],
    size: [f32; 2],
    angle: f32,
}

#[derive(Debug, Deserialize)]
struct DubinsHeader {
    n_agents: usize,
    area: f32,
    reach_radius: f32,
    car_radius: f32,
    obstacles: Vec<ObstacleRec>,
    goals: Vec<[f32; 2]>,
}

#[derive(Debug, Deserialize)]
struct DubinsFrame {
    t: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    reached: Vec<bool>,
    collided: Vec<bool>,
}

/// A parsed DubinsCar recording.
#[derive(Debug)]
pub struct DubinsEpisode {
    header: DubinsHeader,
    frames: Vec<DubinsFrame>,
    metrics: Vec<(String, f64)>,
}

#[derive(Debug, Deserialize)]
struct SmacUnitRec {
    #[serde(rename = "type")]
    ty: String,
    ally: bool,
    radius: f32,
    hp: f32,
    shield: f32,
}

#[derive(Debug, Deserialize)]
struct SmacHeader {
    map: String,
    size: [f32; 2],
    walkable: [f32; 4],
    units: Vec<SmacUnitRec>,
}

#[derive(Debug, Deserialize)]
struct SmacFrame {
    t: usize,
    x: Vec<f32>,
    y: Vec<f32>,
    hp: Vec<f32>,
    shield: Vec<f32>,
    attacking: Vec<i64>,
}

/// A parsed SMAC-like recording.
#[derive(Debug)]
pub struct SmacEpisode {
    header: SmacHeader,
    frames: Vec<SmacFrame>,
    metrics: Vec<(String, f64)>,
}

/// A parsed recording of any env.
#[derive(Debug)]
pub enum Recording {
    /// DubinsCar.
    Dubins(DubinsEpisode),
    /// SMAC-like combat.
    Smac(SmacEpisode),
}

/// The closing line's metrics, by name.
type Metrics = Vec<(String, f64)>;

/// The step lines of a recording after its header: each frame parsed and `check`ed (an error
/// message for a bad frame), plus the closing line's metrics. Errors name the line.
fn read_steps<F: serde::de::DeserializeOwned>(
    lines: &[(usize, &str)],
    header_line: usize,
    at: &dyn Fn(usize, String) -> Error,
    check: impl Fn(&F) -> std::result::Result<(), String>,
) -> Result<(Vec<F>, Metrics)> {
    let mut frames = Vec::new();
    let mut metrics = Vec::new();
    for &(k, line) in lines {
        let v: serde_json::Value = serde_json::from_str(line).map_err(|e| at(k + 1, format!("not JSON: {e}")))?;
        match v["type"].as_str() {
            Some("step") => {
                let f: F = serde_json::from_value(v).map_err(|e| at(k + 1, format!("bad step: {e}")))?;
                check(&f).map_err(|msg| at(k + 1, msg))?;
                frames.push(f);
            }
            Some("end") => {
                metrics = v["metrics"]
                    .as_object()
                    .map(|m| m.iter().filter_map(|(k, v)| v.as_f64().map(|x| (k.clone(), x))).collect())
                    .unwrap_or_default();
            }
            Some(other) => {
                return Err(at(
                    k + 1,
                    format!("unknown line type {:?} (expected \"step\" or \"end\")", quote_short(other)),
                ));
            }
            None => return Err(at(k + 1, "a line without a \"type\" (expected \"step\" or \"end\")".into())),
        }
    }
    if frames.is_empty() {
        return Err(at(header_line + 1, "the recording has no steps".into()));
    }
    Ok((frames, metrics))
}

/// An error naming the first per-unit array whose length is not `n`.
fn lengths(lens: &[(&str, usize)], n: usize, header_says: &str) -> std::result::Result<(), String> {
    match lens.iter().find(|&&(_, len)| len != n) {
        Some((name, len)) => Err(format!("`{name}` has {len} values, the header {header_says}")),
        None => Ok(()),
    }
}

/// The largest coordinate, size or radius a recording may hold: far beyond any map, small enough
/// that the drawing's arithmetic stays finite (a radius of 1e30 made the PNG backend spin).
const MAX_COORD: f32 = 1e6;

/// Checks that `values` are finite numbers of magnitude at most [`MAX_COORD`] (`positive`: and
/// above 0).
fn coords(what: &str, values: &[f32], positive: bool) -> std::result::Result<(), String> {
    match values.iter().find(|v| !v.is_finite() || v.abs() > MAX_COORD || (positive && **v <= 0.0)) {
        Some(v) => Err(format!(
            "`{what}` = {v}: expected a finite number{} of magnitude at most {MAX_COORD}",
            if positive { " above 0" } else { "" }
        )),
        None => Ok(()),
    }
}

impl DubinsHeader {
    fn check(&self) -> std::result::Result<(), String> {
        coords("area", &[self.area], true)?;
        coords("reach_radius", &[self.reach_radius], false)?;
        coords("car_radius", &[self.car_radius], false)?;
        if self.reach_radius < 0.0 || self.car_radius < 0.0 {
            return Err("a radius below 0".into());
        }
        for o in &self.obstacles {
            coords("obstacles.center", &o.center, false)?;
            coords("obstacles.size", &o.size, false)?;
            coords("obstacles.angle", &[o.angle], false)?;
        }
        let goals: Vec<f32> = self.goals.iter().flatten().copied().collect();
        coords("goals", &goals, false)
    }
}

impl SmacHeader {
    fn check(&self) -> std::result::Result<(), String> {
        coords("size", &self.size, true)?;
        coords("walkable", &self.walkable, false)?;
        for u in &self.units {
            coords("units.radius", &[u.radius], false)?;
            coords("units.hp", &[u.hp, u.shield], false)?;
        }
        Ok(())
    }
}

/// The largest recording read (1 GiB: a 1024-car episode of 256 steps is about 15 MB).
const MAX_RECORDING_BYTES: u64 = 1 << 30;

/// Reads and checks a recording; errors name the file and line.
pub fn read_recording(path: &Path) -> Result<Recording> {
    let bytes = srsv_envs::files::read_capped(path, MAX_RECORDING_BYTES)
        .map_err(|e| Error::input(format!("{}: {e}", path.display())))?;
    let text = String::from_utf8(bytes).map_err(|_| Error::input(format!("{}: not UTF-8 text", path.display())))?;
    let at = |line: usize, msg: String| Error::input(format!("{}:{line}: {msg}", path.display()));
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let (hl, first) = lines.next().ok_or_else(|| at(1, "empty recording".into()))?;
    let head: serde_json::Value = serde_json::from_str(first).map_err(|e| at(hl + 1, format!("not JSON: {e}")))?;
    if head["type"] != "header" {
        return Err(at(hl + 1, "the first line must be the header (`\"type\": \"header\"`)".into()));
    }
    let lines: Vec<(usize, &str)> = lines.collect();
    match head["env"].as_str() {
        Some("dubins") => {
            let header: DubinsHeader =
                serde_json::from_value(head).map_err(|e| at(hl + 1, format!("bad dubins header: {e}")))?;
            let n = header.n_agents;
            if header.goals.len() != n {
                return Err(at(hl + 1, format!("{} goals for {n} cars", header.goals.len())));
            }
            header.check().map_err(|msg| at(hl + 1, msg))?;
            let (frames, metrics) = read_steps(&lines, hl, &at, |f: &DubinsFrame| {
                let lens =
                    [("x", f.x.len()), ("y", f.y.len()), ("reached", f.reached.len()), ("collided", f.collided.len())];
                lengths(&lens, n, &format!("says {n} cars"))?;
                coords("x", &f.x, false)?;
                coords("y", &f.y, false)
            })?;
            Ok(Recording::Dubins(DubinsEpisode { header, frames, metrics }))
        }
        Some("smac") => {
            let header: SmacHeader =
                serde_json::from_value(head).map_err(|e| at(hl + 1, format!("bad smac header: {e}")))?;
            let n = header.units.len();
            header.check().map_err(|msg| at(hl + 1, msg))?;
            let (frames, metrics) = read_steps(&lines, hl, &at, |f: &SmacFrame| {
                coords("x", &f.x, false)?;
                coords("y", &f.y, false)?;
                let lens = [
                    ("x", f.x.len()),
                    ("y", f.y.len()),
                    ("hp", f.hp.len()),
                    ("shield", f.shield.len()),
                    ("attacking", f.attacking.len()),
                ];
                lengths(&lens, n, &format!("lists {n} units"))?;
                match f.attacking.iter().find(|&&t| t >= n as i64) {
                    Some(bad) => Err(format!("attack target {bad} is not a unit")),
                    None => Ok(()),
                }
            })?;
            Ok(Recording::Smac(SmacEpisode { header, frames, metrics }))
        }
        other => Err(at(hl + 1, format!("cannot render env {other:?}"))),
    }
}

/// How `srsv render` draws: the GIF options, and the image width.
#[derive(Clone, Debug)]
pub struct RenderOptions {
    /// Image width in pixels (the height follows the env's layout); `None`: 900 for DubinsCar
    /// (1400 above 128 cars) and 1500 for SMAC stills, 640 and 960 for GIFs.
    pub width: Option<u32>,
    /// A GIF frame every this many recorded steps (the last step is always a frame).
    pub stride: usize,
    /// DubinsCar GIFs: each car's path over its last this many steps (`None`: from the start).
    pub trail: Option<usize>,
    /// GIF frames per second.
    pub fps: u32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions { width: None, stride: 2, trail: Some(24), fps: 12 }
    }
}

impl RenderOptions {
    /// Checks the values' domains.
    pub fn validate(&self) -> Result<()> {
        if let Some(w) = self.width
            && !(64..=4096).contains(&w)
        {
            return Err(Error::input(format!("--width {w}: must be 64 to 4096 pixels")));
        }
        if self.stride == 0 {
            return Err(Error::input("--stride 0: must be at least 1"));
        }
        if !(1..=100).contains(&self.fps) {
            return Err(Error::input(format!("--fps {}: must be 1 to 100", self.fps)));
        }
        Ok(())
    }
}

/// Renders `input` to `out` (`.svg` or `.png`: one image; `.gif`: an animation).
pub fn render(input: &Path, out: &Path, opts: &RenderOptions) -> Result<()> {
    opts.validate()?;
    let format = ImageFormat::of(out)?;
    let gif = format == ImageFormat::Gif;
    match read_recording(input)? {
        Recording::Dubins(ep) => {
            let still = if ep.header.n_agents > 128 { 1400 } else { 900 };
            let w = opts.width.unwrap_or(if gif { 640 } else { still });
            let size = (w, w + 40);
            if gif {
                let frames = frame_steps(ep.frames.len(), opts.stride);
                animate_to_file(out, size, opts.fps, &frames, |root, k| draw_dubins(root, &ep, k, opts.trail))
            } else {
                draw_to_file(out, size, &ep)
            }
        }
        Recording::Smac(ep) => {
            let w = opts.width.unwrap_or(if gif { 960 } else { 1500 });
            let size = (w, w * 2 / 3);
            if gif {
                let frames = frame_steps(ep.frames.len(), opts.stride);
                animate_to_file(out, size, opts.fps, &frames, |root, k| draw_smac_frame(root, &ep, k))
            } else {
                draw_to_file(out, size, &ep)
            }
        }
    }
}

/// The recorded frames a GIF shows: every `stride`-th, and the last.
fn frame_steps(n: usize, stride: usize) -> Vec<usize> {
    let mut v: Vec<usize> = (0..n).step_by(stride).collect();
    if v.last() != Some(&(n - 1)) {
        v.push(n - 1);
    }
    v
}

/// Animates `frames` (indices into the recording) into the GIF `out`, `fps` frames per second,
/// via a temporary file and a rename; the last frame holds for a second.
fn animate_to_file<F>(out: &Path, size: (u32, u32), fps: u32, frames: &[usize], draw: F) -> Result<()>
where
    F: Fn(&DrawingArea<BitMapBackend, Shift>, usize) -> std::result::Result<(), String>,
{
    srsv_train::run_dir::check_output_file(out)?;
    let tmp = temp_sibling(out);
    ensure_font();
    let res = (|| {
        let root = BitMapBackend::gif(&tmp, size, 1000 / fps).map_err(|e| e.to_string())?.into_drawing_area();
        let hold = fps as usize; // one more second of the final frame
        let last = *frames.last().expect("a recording has frames");
        for &k in frames.iter().chain(std::iter::repeat_n(&last, hold)) {
            draw(&root, k)?;
            root.present().map_err(|e| e.to_string())?;
        }
        Ok(())
    })();
    finish(out, &tmp, res)
}

/// Colour of car `i` of `n` (hues spread by the golden ratio).
fn car_colour(i: usize) -> RGBColor {
    let h = (i as f64 * 0.618_033_988_75).fract();
    let (s, l) = (0.75, 0.45);
    let c = (1.0 - (2.0 * l - 1.0f64).abs()) * s;
    let hp = h * 6.0;
    let x = c * (1.0 - (hp % 2.0 - 1.0).abs());
    let (r, g, b) = match hp as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = l - c / 2.0;
    let to = |v: f64| ((v + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    RGBColor(to(r), to(g), to(b))
}

impl Drawing for DubinsEpisode {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> std::result::Result<(), String> {
        draw_dubins(root, self, self.frames.len() - 1, None)
    }
}

/// The episode up to recorded frame `upto`, each path over its last `trail` steps (`None`: the
/// whole path). The axes cover the whole episode, so every frame of a GIF has the same ones.
fn draw_dubins<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    ep: &DubinsEpisode,
    upto: usize,
    trail: Option<usize>,
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let h = &ep.header;
    let n = h.n_agents;
    root.fill(&WHITE).map_err(e)?;
    // Bounds: the area plus anything a car drove through.
    let (mut x0, mut y0, mut x1, mut y1) = (0.0f32, 0.0f32, h.area, h.area);
    for f in &ep.frames {
        for (&x, &y) in f.x.iter().zip(&f.y) {
            if x.is_finite() && y.is_finite() {
                (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
            }
        }
    }
    let pad = 0.03 * (x1 - x0).max(y1 - y0);
    let span = (x1 - x0).max(y1 - y0) + 2.0 * pad;
    let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
    let (x0, x1, y0, y1) = (cx - span / 2.0, cx + span / 2.0, cy - span / 2.0, cy + span / 2.0);

    let shown = &ep.frames[..=upto];
    let whole = upto + 1 == ep.frames.len();
    let last = &ep.frames[upto];
    let metric = |k: &str| ep.metrics.iter().find(|(n, _)| n == k).map(|(_, v)| *v);
    let reached = last.reached.iter().filter(|&&r| r).count();
    let mut collided_ever = vec![false; n];
    for f in shown {
        for (c, &now) in collided_ever.iter_mut().zip(&f.collided) {
            *c |= now;
        }
    }
    let safe = collided_ever.iter().filter(|&&c| !c).count();
    let caption = if whole && trail.is_none() {
        format!(
            "DubinsCar: {n} cars, {} steps - reached {reached}/{n}, never collided {safe}/{n}{} (rings: goals, x: collisions)",
            last.t,
            metric("success_ratio").map_or(String::new(), |s| format!(", success {s:.2}"))
        )
    } else {
        let total = ep.frames.last().map_or(0, |f| f.t);
        format!("DubinsCar: {n} cars, step {} of {total} - at goal {reached}/{n}, never collided {safe}/{n}", last.t)
    };
    let font = (root.dim_in_pixel().0 / 50).clamp(11, 18);
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", font))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(e)?;
    chart.configure_mesh().disable_mesh().draw().map_err(e)?;
    let (px, _) = chart.plotting_area().get_pixel_range();
    let px_per_unit = (px.end - px.start) as f32 / span;
    let px = |r: f32| ((r * px_per_unit).round() as i32).max(2);

    // Area boundary and obstacles.
    chart
        .draw_series(std::iter::once(Rectangle::new([(0.0, 0.0), (h.area, h.area)], BLACK.mix(0.4).stroke_width(1))))
        .map_err(e)?;
    chart
        .draw_series(h.obstacles.iter().map(|o| {
            let s = srsv_envs::dubins::scenario::Obstacle::new(o.center, o.size, o.angle);
            Polygon::new(s.corners().iter().map(|c| (c[0], c[1])).collect::<Vec<_>>(), RGBColor(150, 150, 150).filled())
        }))
        .map_err(e)?;

    let width = if n > 64 { 1 } else { 2 };
    let from = trail.map_or(0, |t| upto.saturating_sub(t));
    for i in 0..n {
        let col = car_colour(i);
        let g = h.goals[i];
        let ring = Circle::new((g[0], g[1]), px(h.reach_radius), col.stroke_width(2));
        if last.reached[i] {
            let disc = Circle::new((g[0], g[1]), px(h.reach_radius), col.mix(0.3).filled());
            chart.draw_series([disc, ring]).map_err(e)?;
        } else {
            chart.draw_series(std::iter::once(ring)).map_err(e)?;
        }
        chart
            .draw_series(LineSeries::new(shown[from..].iter().map(|f| (f.x[i], f.y[i])), col.stroke_width(width)))
            .map_err(e)?;
        if from == 0 {
            let f0 = &ep.frames[0];
            chart.draw_series(std::iter::once(Circle::new((f0.x[i], f0.y[i]), 2, col.filled()))).map_err(e)?;
        }
        // Hundreds of cars: smaller dots without outlines, or the swarm is one blot.
        let dense = n > 256;
        let dot = px(h.car_radius).max(if dense { 2 } else { 3 });
        chart.draw_series(std::iter::once(Circle::new((last.x[i], last.y[i]), dot, col.filled()))).map_err(e)?;
        if !dense {
            chart
                .draw_series(std::iter::once(Circle::new((last.x[i], last.y[i]), dot, BLACK.stroke_width(1))))
                .map_err(e)?;
        }
    }
    // Collision onsets.
    let mut was = vec![false; n];
    let mut marks = Vec::new();
    for f in shown {
        for i in 0..n {
            if f.collided[i] && !was[i] {
                marks.push((f.x[i], f.y[i]));
            }
            was[i] = f.collided[i];
        }
    }
    let (size, stroke) = if n > 256 { (3, 1) } else { (5, 2) };
    chart.draw_series(marks.into_iter().map(|p| Cross::new(p, size, RED.stroke_width(stroke)))).map_err(e)?;
    Ok(())
}

impl Drawing for SmacEpisode {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> std::result::Result<(), String> {
        draw_smac(root, self)
    }
}

/// Six snapshots of the battle: walkable ground, units (blue allies, red enemies) shaded by
/// health and shields, attack lines, crosses where units died.
fn draw_smac<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, ep: &SmacEpisode) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let (top, body) = root.split_vertically(40);
    top.titled(&smac_title(ep), ("sans-serif", 22)).map_err(e)?;
    let panels = body.split_evenly((2, 3));
    let nf = ep.frames.len();
    let picks: Vec<usize> = (0..panels.len()).map(|k| (k * (nf - 1)) / (panels.len() - 1).max(1)).collect();
    for (panel, &fi) in panels.iter().zip(&picks) {
        draw_smac_panel(panel, ep, fi, 16)?;
    }
    Ok(())
}

/// One GIF frame: the battle at recorded frame `fi`.
fn draw_smac_frame<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    ep: &SmacEpisode,
    fi: usize,
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    root.fill(&WHITE).map_err(e)?;
    let font = (root.dim_in_pixel().0 / 60).clamp(11, 20);
    let (top, body) = root.split_vertically(font * 2);
    top.titled(&smac_title(ep), ("sans-serif", font)).map_err(e)?;
    draw_smac_panel(&body, ep, fi, font)
}

fn smac_title(ep: &SmacEpisode) -> String {
    let won = ep.metrics.iter().find(|(k, _)| k == "win_rate").map(|(_, v)| *v);
    format!(
        "SMAC-like {}: {} steps{} (blue: allies, red: enemies; lines: attacks)",
        ep.header.map,
        ep.frames.last().map_or(0, |f| f.t),
        match won {
            Some(w) if w > 0.5 => ", won",
            Some(_) => ", not won",
            None => "",
        }
    )
}

/// The battle at recorded frame `fi` on `panel`, captioned with its step.
fn draw_smac_panel<DB: DrawingBackend>(
    panel: &DrawingArea<DB, Shift>,
    ep: &SmacEpisode,
    fi: usize,
    font: u32,
) -> std::result::Result<(), String> {
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| x.to_string();
    let h = &ep.header;
    let [x0, y0, x1, y1] = h.walkable;
    let f = &ep.frames[fi];
    let mut chart = ChartBuilder::on(panel)
        .caption(format!("t = {}", f.t), ("sans-serif", font))
        .margin(8)
        .x_label_area_size(20)
        .y_label_area_size(28)
        .build_cartesian_2d(0.0f32..h.size[0], (y0 - 1.0).max(0.0)..(y1 + 1.0).min(h.size[1]))
        .map_err(e)?;
    chart.configure_mesh().disable_mesh().draw().map_err(e)?;
    chart
        .draw_series(std::iter::once(Rectangle::new([(x0, y0), (x1, y1)], RGBColor(235, 240, 225).filled())))
        .map_err(e)?;
    let (px, _) = chart.plotting_area().get_pixel_range();
    let ppu = (px.end - px.start) as f32 / h.size[0];
    // Attack lines first, under the units.
    for (i, &t) in f.attacking.iter().enumerate() {
        if t >= 0 {
            let col = if h.units[i].ally { RGBColor(40, 90, 200) } else { RGBColor(200, 40, 40) };
            let t = t as usize;
            chart
                .draw_series(std::iter::once(PathElement::new(
                    vec![(f.x[i], f.y[i]), (f.x[t], f.y[t])],
                    col.mix(0.6).stroke_width(1),
                )))
                .map_err(e)?;
        }
    }
    for (i, u) in h.units.iter().enumerate() {
        let p = (f.x[i], f.y[i]);
        let r = ((u.radius * ppu).round() as i32).max(3);
        if f.hp[i] <= 0.0 {
            chart
                .draw_series(std::iter::once(Cross::new(p, r.min(5), RGBColor(120, 120, 120).stroke_width(1))))
                .map_err(e)?;
            continue;
        }
        let frac = (f.hp[i] + f.shield[i]) / (u.hp + u.shield).max(1.0);
        let base = if u.ally { RGBColor(40, 90, 200) } else { RGBColor(200, 40, 40) };
        chart
            .draw_series([
                Circle::new(p, r, base.mix(0.25 + 0.75 * f64::from(frac.clamp(0.0, 1.0))).filled()),
                Circle::new(p, r, base.stroke_width(1)),
            ])
            .map_err(e)?;
        if u.ty == "medivac" {
            chart.draw_series(std::iter::once(Cross::new(p, r / 2, WHITE.stroke_width(2)))).map_err(e)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p
    }

    #[test]
    fn malformed_recordings_name_the_line_and_leave_no_image() {
        let dir = std::env::temp_dir().join(format!("srsv-render-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let header = r#"{"type":"header","env":"dubins","n_agents":2,"area":4.0,"reach_radius":0.1,"car_radius":0.05,"obstacles":[],"goals":[[1,1],[2,2]]}"#;
        let bad = write(
            &dir,
            "bad.jsonl",
            &format!(
                "{header}\n{{\"type\":\"step\",\"t\":0,\"x\":[1],\"y\":[1,2],\"reached\":[false,false],\"collided\":[false,false]}}\n"
            ),
        );
        let out = dir.join("bad.svg");
        let o = RenderOptions::default();
        let err = render(&bad, &out, &o).unwrap_err().to_string();
        assert!(err.contains("bad.jsonl:2:") && err.contains("`x` has 1 values"), "{err}");
        assert!(!out.exists());
        let junk = write(&dir, "junk.jsonl", "hello\n");
        assert!(render(&junk, &out, &o).unwrap_err().to_string().contains("junk.jsonl:1: not JSON"));
        let good = write(
            &dir,
            "good.jsonl",
            &format!(
                "{header}\n{{\"type\":\"step\",\"t\":0,\"x\":[1,3],\"y\":[1,2],\"reached\":[false,true],\"collided\":[false,true]}}\n"
            ),
        );
        assert!(render(&good, &dir.join("x.jpg"), &o).unwrap_err().to_string().contains(".svg, .png or .gif"));
        render(&good, &out, &o).unwrap();
        assert!(std::fs::read_to_string(&out).unwrap().starts_with("<svg"));
        let png = dir.join("good.png");
        render(&good, &png, &o).unwrap();
        assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
        let gif = dir.join("good.gif");
        render(&good, &gif, &o).unwrap();
        assert_eq!(&std::fs::read(&gif).unwrap()[..6], b"GIF89a");
        let bad_opts = RenderOptions { stride: 0, ..RenderOptions::default() };
        assert!(render(&good, &gif, &bad_opts).unwrap_err().to_string().contains("--stride 0"));
        let leftovers: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
            .collect();
        assert!(leftovers.is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
