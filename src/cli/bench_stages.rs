//! `bench pipeline`'s per-stage breakdown: the three nodes' timelines (`--timeline`) joined by
//! frame stamp into each frame's path from its stamp to the sim receiving its command, one
//! stage per step of that path, so the latency has names. Each stage runs from the mark before
//! it to its own; a stage may come out slightly negative where two processes overlap (the
//! estimator can receive a frame before the sim's publish call has returned).

use std::collections::HashMap;

use serde::Serialize;

use crate::metrics::percentile;
use crate::ros::timeline::Mark;

/// A frame's path: (stage, node, the mark that ends it). The first entry is the start.
const PATH: [(&str, &str, &str); 13] = [
    ("stamp", "camera_sim", "stamped"),
    ("render", "camera_sim", "rendered"),
    ("publish image", "camera_sim", "image_published"),
    ("image transport", "estimator", "received"),
    ("decode and resize", "estimator", "decoded"),
    ("CNN", "estimator", "cnn"),
    ("GRU and head", "estimator", "gru"),
    ("EKF", "estimator", "ekf"),
    ("publish state", "estimator", "state_published"),
    ("state transport", "controller", "received"),
    ("DQN", "controller", "dqn"),
    ("publish command", "controller", "command_published"),
    ("command transport", "camera_sim", "command_received"),
];

/// The share of frames whose stage means show where the tail goes.
const SLOWEST_SHARE: f64 = 0.01;

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StageFigures {
    pub stage: String,
    pub node: String,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// The stage's mean over the slowest 1 % of frames (by the whole path).
    pub slowest_mean_ms: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Breakdown {
    /// Frames with every mark of the path (after the warm-up).
    pub frames: usize,
    /// How many frames the slowest-share means are over.
    pub slowest_frames: usize,
    pub stages: Vec<StageFigures>,
    /// The whole path, stamp to command received.
    pub total: StageFigures,
    /// Image to action: from the render's end (where a camera's frame would be taken) to the
    /// command received, as the sim's own `image_to_action` measures it, after the warm-up.
    pub image_to_action: StageFigures,
}

/// Joins `marks` by stamp; frames stamped before `from_ns` (the warm-up) are left out.
pub fn breakdown(marks: &[Mark], from_ns: i64) -> Breakdown {
    let mut frames: HashMap<i64, [Option<i64>; PATH.len()]> = HashMap::new();
    for m in marks.iter().filter(|m| m.stamp_ns >= from_ns) {
        let Some(i) = PATH
            .iter()
            .position(|(_, node, stage)| *node == m.node && *stage == m.stage)
        else {
            continue;
        };
        let slot = &mut frames.entry(m.stamp_ns).or_insert([None; PATH.len()])[i];
        // A frame passes each mark once; a repeat (an estimate published twice) keeps the first.
        slot.get_or_insert(m.at_ns);
    }
    let ms = |ns: i64| ns as f64 * 1e-6;
    // Per complete frame: each stage's duration, and the whole path last.
    let mut rows: Vec<Vec<f64>> = frames
        .values()
        .filter_map(|marks| {
            let at: Vec<i64> = marks.iter().copied().collect::<Option<_>>()?;
            let mut row: Vec<f64> = at.windows(2).map(|w| ms(w[1] - w[0])).collect();
            row.push(ms(at[PATH.len() - 1] - at[1]));
            row.push(ms(at[PATH.len() - 1] - at[0]));
            Some(row)
        })
        .collect();
    // Stages, then image to action, then the whole path (the slowest are the slowest paths).
    let columns = PATH.len() + 1;
    rows.sort_by(|a, b| a[columns - 1].total_cmp(&b[columns - 1]));
    let slowest = ((rows.len() as f64 * SLOWEST_SHARE).ceil() as usize).min(rows.len());
    let figures = |col: usize, stage: &str, node: &str| {
        let mut v: Vec<f64> = rows.iter().map(|r| r[col]).collect();
        let tail: Vec<f64> = rows[rows.len() - slowest..]
            .iter()
            .map(|r| r[col])
            .collect();
        v.sort_by(f64::total_cmp);
        StageFigures {
            stage: stage.into(),
            node: node.into(),
            p50_ms: percentile(&v, 0.50),
            p99_ms: percentile(&v, 0.99),
            max_ms: v.last().copied().unwrap_or(0.0),
            slowest_mean_ms: tail.iter().sum::<f64>() / tail.len().max(1) as f64,
        }
    };
    Breakdown {
        frames: rows.len(),
        slowest_frames: slowest,
        stages: PATH[1..]
            .iter()
            .enumerate()
            .map(|(col, (stage, node, _))| figures(col, stage, node))
            .collect(),
        total: figures(columns - 1, "stamp to command", "all"),
        image_to_action: figures(columns - 2, "image to action", "all"),
    }
}

/// The breakdown as a table.
pub fn print(size: &str, b: &Breakdown) {
    println!(
        "\n{size}: where a frame's time goes ({} frames; the tail column is each stage's mean \
         over the slowest {})",
        b.frames, b.slowest_frames
    );
    println!(
        "  {:<20} {:<11} {:>8} {:>8} {:>8} {:>10}",
        "stage", "node", "p50 ms", "p99 ms", "max ms", "tail ms"
    );
    for s in b.stages.iter().chain([&b.total, &b.image_to_action]) {
        println!(
            "  {:<20} {:<11} {:>8.3} {:>8.3} {:>8.3} {:>10.3}",
            s.stage, s.node, s.p50_ms, s.p99_ms, s.max_ms, s.slowest_mean_ms
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(stamp: i64, gaps_us: [i64; 12]) -> Vec<Mark> {
        let mut at = stamp;
        let mut marks = vec![];
        for (i, (_, node, stage)) in PATH.iter().enumerate() {
            if i > 0 {
                at += gaps_us[i - 1] * 1000;
            }
            marks.push(Mark {
                stamp_ns: stamp,
                node: node.to_string(),
                stage: stage.to_string(),
                at_ns: at,
            });
        }
        marks
    }

    #[test]
    fn frames_are_joined_by_stamp_into_their_stages() {
        let mut marks = vec![];
        for k in 0..99 {
            marks.extend(frame(1_000_000_000 + k * 33_000_000, [100; 12]));
        }
        // One slow frame: its CNN took 5 ms.
        let mut slow = [100; 12];
        slow[4] = 5000;
        marks.extend(frame(5_000_000_000, slow));
        // A frame before the warm-up and an incomplete one are left out.
        marks.extend(frame(10, [100; 12]));
        marks.extend(frame(6_000_000_000, [100; 12]).into_iter().take(5));
        let b = breakdown(&marks, 1_000_000_000);
        assert_eq!(b.frames, 100);
        assert_eq!(b.slowest_frames, 1);
        let cnn = b.stages.iter().find(|s| s.stage == "CNN").unwrap();
        assert_eq!(cnn.node, "estimator");
        assert!((cnn.p50_ms - 0.1).abs() < 1e-9);
        assert!((cnn.max_ms - 5.0).abs() < 1e-9);
        assert!((cnn.slowest_mean_ms - 5.0).abs() < 1e-9);
        assert!((b.total.p50_ms - 1.2).abs() < 1e-9);
        assert!((b.total.max_ms - 6.1).abs() < 1e-9);
        // From the render's end: the whole path less the render's 0.1 ms.
        assert!((b.image_to_action.p50_ms - 1.1).abs() < 1e-9);
        assert!((b.image_to_action.max_ms - 6.0).abs() < 1e-9);
        let render = &b.stages[0];
        assert_eq!(render.stage, "render");
        assert!((render.slowest_mean_ms - 0.1).abs() < 1e-9);
    }

    #[test]
    fn no_complete_frame_gives_an_empty_breakdown() {
        let b = breakdown(&frame(1, [1; 12])[..3], 0);
        assert_eq!(b.frames, 0);
        assert_eq!(b.total.p99_ms, 0.0);
    }
}
