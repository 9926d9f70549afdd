//! Where a frame's time goes. Given `--timeline FILE`, a node writes one JSON line each time a
//! frame passes one of its stages: the frame's stamp, the node, the stage, and the wall-clock
//! time it ended (ns since the Unix epoch). `cartpole bench pipeline` joins the three nodes'
//! lines by stamp into each frame's whole path (render, publish, transport, decode and resize,
//! CNN, GRU, EKF, DQN, command back), so that image-to-action has names.
//!
//! Wall clock, so the nodes must share a host or synchronised clocks; under `use_sim_time` the
//! stamps are not wall time and the lines say nothing about latency, so none are written.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::msgs::Time;

#[derive(clap::Args, Debug, Clone, Default, Serialize, Deserialize)]
pub struct TimelineArgs {
    /// Write each frame's stage times here, one JSON line per stage a frame passes (what
    /// `cartpole bench pipeline` breaks image-to-action down with); not under use_sim_time.
    #[arg(long)]
    #[serde(default)]
    pub timeline: Option<PathBuf>,
}

/// A node's timeline writer; a no-op when `--timeline` is not given.
pub struct Timeline {
    node: &'static str,
    out: Option<BufWriter<File>>,
}

/// Wall-clock nanoseconds since the Unix epoch.
pub fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// A stamp as nanoseconds since the epoch (the key frames are joined by).
pub fn stamp_ns(t: Time) -> i64 {
    i64::from(t.sec) * 1_000_000_000 + i64::from(t.nanosec)
}

impl Timeline {
    pub fn open(node: &'static str, args: &TimelineArgs, use_sim_time: bool) -> Result<Self> {
        let out = match &args.timeline {
            Some(path) if !use_sim_time => {
                let file = File::create(path)
                    .with_context(|| format!("cannot create the timeline {}", path.display()))?;
                Some(BufWriter::new(file))
            }
            Some(_) => {
                tracing::warn!(
                    node,
                    "--timeline under use_sim_time: stamps are not wall time, nothing is written"
                );
                None
            }
            None => None,
        };
        Ok(Self { node, out })
    }

    /// Whether lines are written (`--timeline` given, wall-clock stamps).
    pub fn is_on(&self) -> bool {
        self.out.is_some()
    }

    /// Frame `stamp` just finished `stage` (the clock is read only when lines are written).
    pub fn mark(&mut self, stamp: Time, stage: &'static str) {
        if self.is_on() {
            self.mark_at(stamp, stage, wall_ns());
        }
    }

    /// Frame `stamp` finished `stage` at `at_ns` (wall clock).
    pub fn mark_at(&mut self, stamp: Time, stage: &'static str, at_ns: i64) {
        let Some(out) = &mut self.out else { return };
        let line = writeln!(
            out,
            r#"{{"stamp_ns":{},"node":"{}","stage":"{stage}","at_ns":{at_ns}}}"#,
            stamp_ns(stamp),
            self.node
        );
        if let Err(e) = line {
            tracing::warn!(node = self.node, "timeline not written any more: {e}");
            self.out = None;
        }
    }
}

impl Drop for Timeline {
    fn drop(&mut self) {
        if let Some(out) = &mut self.out
            && let Err(e) = out.flush()
        {
            tracing::warn!(node = self.node, "timeline not flushed: {e}");
        }
    }
}

/// One line of a timeline file.
#[derive(Debug, Clone, Deserialize, PartialEq, Eq)]
pub struct Mark {
    pub stamp_ns: i64,
    pub node: String,
    pub stage: String,
    pub at_ns: i64,
}

/// Reads a timeline file; a truncated last line (a node killed mid-write) is skipped.
pub fn read(path: &std::path::Path) -> Result<Vec<Mark>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read the timeline {}", path.display()))?;
    Ok(text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_are_written_as_json_lines_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.jsonl");
        let args = TimelineArgs {
            timeline: Some(path.clone()),
        };
        let stamp = Time {
            sec: 1_700_000_000,
            nanosec: 5,
        };
        {
            let mut t = Timeline::open("estimator", &args, false).unwrap();
            t.mark_at(stamp, "received", 42);
            t.mark_at(stamp, "cnn", 43);
        }
        std::fs::write(
            &path,
            std::fs::read_to_string(&path).unwrap() + r#"{"stamp_ns":1,"no"#,
        )
        .unwrap();
        let marks = read(&path).unwrap();
        assert_eq!(marks.len(), 2);
        assert_eq!(marks[0].stamp_ns, 1_700_000_000_000_000_005);
        assert_eq!(marks[1].stage, "cnn");
        assert_eq!(marks[1].at_ns, 43);
    }

    #[test]
    fn nothing_is_written_under_sim_time() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.jsonl");
        let args = TimelineArgs {
            timeline: Some(path.clone()),
        };
        let mut t = Timeline::open("camera_sim", &args, true).unwrap();
        t.mark(Time::default(), "rendered");
        drop(t);
        assert!(!path.exists());
    }
}
