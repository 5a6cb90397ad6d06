//! Episode recordings: JSON lines, one header line (the static scene), one line per step, one
//! closing line with the episode's metrics.
//!
//! The file is written under a temporary name and renamed when the episode is complete, so an
//! interrupted recording never leaves a partial file behind.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::env::EpisodeMetrics;

/// Writes one episode to a `.jsonl` file.
pub struct EpisodeRecorder {
    path: PathBuf,
    tmp: PathBuf,
    out: Option<BufWriter<File>>,
}

impl EpisodeRecorder {
    /// Starts a recording to `path` (written to `path.tmp` until [`finish`](Self::finish)).
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        // A leftover `.tmp` (or a planted link) is removed, never followed.
        let out = BufWriter::new(crate::files::create_exclusive(&tmp)?);
        Ok(EpisodeRecorder { path: path.to_path_buf(), tmp, out: Some(out) })
    }

    fn line(&mut self, v: &Value) -> std::io::Result<()> {
        let out = self.out.as_mut().expect("recorder is open");
        serde_json::to_writer(&mut *out, v)?;
        out.write_all(b"\n")
    }

    /// Writes the header: `{"type": "header", ...env header}`.
    pub fn header(&mut self, env_header: &Value) -> std::io::Result<()> {
        let mut v = json!({"type": "header", "format": "srsv-episode/1"});
        merge(&mut v, env_header);
        self.line(&v)
    }

    /// Writes one step: `{"type": "step", ...frame}`.
    pub fn frame(&mut self, frame: &Value) -> std::io::Result<()> {
        let mut v = json!({"type": "step"});
        merge(&mut v, frame);
        self.line(&v)
    }

    /// Writes the closing line with the metrics and moves the file into place.
    pub fn finish(mut self, metrics: &EpisodeMetrics) -> std::io::Result<()> {
        let m: serde_json::Map<String, Value> = metrics.0.iter().map(|(k, v)| (k.clone(), json!(v))).collect();
        self.line(&json!({"type": "end", "metrics": m}))?;
        let mut out = self.out.take().expect("recorder is open");
        out.flush()?;
        out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        std::fs::rename(&self.tmp, &self.path)
    }
}

impl Drop for EpisodeRecorder {
    fn drop(&mut self) {
        if self.out.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

fn merge(into: &mut Value, from: &Value) {
    if let (Some(a), Some(b)) = (into.as_object_mut(), from.as_object()) {
        for (k, v) in b {
            a.insert(k.clone(), v.clone());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unfinished_recording_leaves_nothing() {
        let dir = std::env::temp_dir().join(format!("srsv-rec-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ep.jsonl");
        {
            let mut r = EpisodeRecorder::create(&path).unwrap();
            r.header(&json!({"env": "dubins"})).unwrap();
        }
        assert!(!path.exists());
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        let mut r = EpisodeRecorder::create(&path).unwrap();
        r.header(&json!({"env": "dubins"})).unwrap();
        r.frame(&json!({"t": 0})).unwrap();
        r.finish(&EpisodeMetrics(vec![("reach_ratio".into(), 0.5)])).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<Value> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0]["type"], "header");
        assert_eq!(lines[2]["metrics"]["reach_ratio"], 0.5);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
