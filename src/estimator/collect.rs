//! Collection of the state-space-balanced dataset, as the paper: random actions, 40 % of
//! episodes from targeted resets, every 4-frame window whose target state's cell still has room.
//!
//! Collection runs in two passes so that it is both deterministic and parallel: the physics
//! (cheap) decides every window in episode order from one seed; then the frames those windows
//! need are rendered in parallel, each a pure function of its state.

use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::binning::Binning;
use super::dataset::{DATASET_FORMAT_VERSION, Dataset, Manifest, WINDOW};
use crate::sim::{Action, CartPoleEnv, Renderer, ResetRanges, State};
use crate::vision::{FRAME_BYTES, FRAME_SIDE, Preprocessor};

/// How 64x64 frames are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum RenderPath {
    /// Render the scaled geometry straight at 64x64 (fast; see `cartpole bench sim` for how close
    /// it is to the resized frame).
    Direct64,
    /// Render gymnasium's 600x400 frame, then area-resize: what the camera pipeline does.
    Resize600x400,
}

impl RenderPath {
    pub fn name(self) -> &'static str {
        match self {
            RenderPath::Direct64 => "direct64",
            RenderPath::Resize600x400 => "resize600x400",
        }
    }
}

/// Makes 64x64 frames from states along one render path.
pub struct FrameMaker {
    path: RenderPath,
    renderer: Renderer,
    pre: Preprocessor,
}

impl FrameMaker {
    pub fn new(path: RenderPath) -> Self {
        let (w, h) = match path {
            RenderPath::Direct64 => (FRAME_SIDE, FRAME_SIDE),
            RenderPath::Resize600x400 => (600, 400),
        };
        Self {
            path,
            renderer: Renderer::new(w, h).expect("valid size"),
            pre: Preprocessor::new(None),
        }
    }

    /// Writes the 64x64 RGB8 frame of `state` into `out` (64 x 64 x 3 bytes).
    pub fn make_into(&mut self, state: &State, out: &mut [u8]) {
        let out: &mut [u8; FRAME_BYTES] = out.try_into().expect("a 64x64x3 slot");
        match self.path {
            RenderPath::Direct64 => self.renderer.render_into(state, out),
            RenderPath::Resize600x400 => {
                let img = self.renderer.render(state);
                self.pre
                    .to_frame64_into(&img, out)
                    .expect("rendered frames are valid");
            }
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CollectConfig {
    pub samples: usize,
    pub seed: u64,
    pub binning: Binning,
    /// Share of episodes that start from a targeted reset.
    pub targeted_fraction: f64,
    pub targeted_ranges: ResetRanges,
    pub render: RenderPath,
}

impl Default for CollectConfig {
    fn default() -> Self {
        Self {
            samples: 200_000,
            seed: 0,
            binning: Binning::default(),
            targeted_fraction: 0.4,
            targeted_ranges: ResetRanges::TARGETED,
            render: RenderPath::Direct64,
        }
    }
}

/// The windows chosen from one episode, before rendering.
struct PlannedEpisode {
    /// States s_0 .. s_T of the episode.
    states: Vec<State>,
    actions: Vec<u8>,
    /// Accepted window starts k (frames k..k+3, target s_{k+4}), increasing.
    windows: Vec<usize>,
}

/// Gives up when this many episodes in a row add nothing (every reachable cell is full).
const MAX_BARREN_EPISODES: usize = 200_000;

pub fn collect(cfg: &CollectConfig, progress: bool) -> Result<Dataset> {
    cfg.binning.validate()?;
    anyhow::ensure!(cfg.samples > 0, "--samples must be positive");
    anyhow::ensure!(
        (0.0..=1.0).contains(&cfg.targeted_fraction),
        "the targeted fraction must be in [0, 1]"
    );
    let bar = progress_bar(progress, cfg.samples as u64, "planning windows");
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut counts = vec![0usize; cfg.binning.cells()];
    let mut planned = Vec::new();
    let mut accepted = 0usize;
    let mut barren = 0usize;
    while accepted < cfg.samples {
        let mut env = CartPoleEnv::new(rng.random());
        let start = if env.rng().random::<f64>() < cfg.targeted_fraction {
            env.reset_in(&cfg.targeted_ranges)
        } else {
            env.reset()
        };
        let mut states = vec![start];
        let mut actions = Vec::new();
        loop {
            let a: u8 = env.rng().random_range(0..2);
            let out = env.step(Action::from_index(a).expect("0 or 1"));
            states.push(out.state);
            actions.push(a);
            if out.done() {
                break;
            }
        }
        let mut windows = Vec::new();
        for k in 0..states.len().saturating_sub(WINDOW) {
            if accepted == cfg.samples {
                break;
            }
            let cell = cfg.binning.cell(&states[k + WINDOW]);
            if counts[cell] < cfg.binning.cap {
                counts[cell] += 1;
                accepted += 1;
                windows.push(k);
            }
        }
        if windows.is_empty() {
            barren += 1;
            anyhow::ensure!(
                barren < MAX_BARREN_EPISODES,
                "only {accepted} of {} windows fit: every reachable cell is full; raise the per-bin cap or lower --samples",
                cfg.samples
            );
        } else {
            barren = 0;
            bar.set_position(accepted as u64);
            planned.push(PlannedEpisode {
                states,
                actions,
                windows,
            });
        }
    }
    bar.finish_and_clear();

    // Frames to store: the union of each episode's windows, as contiguous runs.
    let mut frame_states: Vec<State> = Vec::new();
    let mut window_start = Vec::with_capacity(accepted);
    let mut window_actions = Vec::with_capacity(accepted);
    let mut targets = Vec::with_capacity(accepted);
    let mut episodes = Vec::with_capacity(accepted);
    for (ep, p) in planned.iter().enumerate() {
        let mut stored_until = 0usize; // episode frames [.., stored_until) already stored
        let mut base = 0usize; // storage index of episode frame `stored_until - 1` + 1
        for &k in &p.windows {
            if k >= stored_until {
                base = frame_states.len();
                frame_states.extend_from_slice(&p.states[k..k + WINDOW]);
                stored_until = k + WINDOW;
                window_start.push((base) as u32);
                base += WINDOW;
            } else {
                frame_states.extend_from_slice(&p.states[stored_until..k + WINDOW]);
                base += k + WINDOW - stored_until;
                stored_until = k + WINDOW;
                window_start.push((base - WINDOW) as u32);
            }
            let a = &p.actions[k..k + WINDOW];
            window_actions.push([a[0], a[1], a[2], a[3]]);
            targets.push(p.states[k + WINDOW].to_array());
            episodes.push(ep as u32);
        }
    }
    anyhow::ensure!(
        frame_states.len() < u32::MAX as usize,
        "too many frames for a u32 index"
    );

    let bar = progress_bar(progress, frame_states.len() as u64, "rendering frames");
    let mut frames = vec![0u8; frame_states.len() * FRAME_BYTES];
    frames
        .par_chunks_mut(FRAME_BYTES * 256)
        .zip(frame_states.par_chunks(256))
        .for_each_init(
            || FrameMaker::new(cfg.render),
            |maker, (out, states)| {
                for (slot, s) in out.chunks_exact_mut(FRAME_BYTES).zip(states) {
                    maker.make_into(s, slot);
                }
                bar.inc(states.len() as u64);
            },
        );
    bar.finish_and_clear();

    Ok(Dataset {
        manifest: Manifest {
            format_version: DATASET_FORMAT_VERSION,
            seed: cfg.seed,
            samples: accepted,
            frames: frame_states.len(),
            episodes: planned.len(),
            binning: cfg.binning.clone(),
            targeted_fraction: cfg.targeted_fraction,
            targeted_ranges: cfg.targeted_ranges,
            render: cfg.render.name().to_string(),
            bin_counts: counts,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        frames,
        frame_states: frame_states.iter().map(|s| s.to_array()).collect(),
        window_start,
        actions: window_actions,
        targets,
        episodes,
    })
}

pub fn progress_bar(enabled: bool, len: u64, msg: &'static str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template("{msg:>18} [{bar:40}] {pos}/{len} ({per_sec}, eta {eta})")
            .expect("valid template")
            .progress_chars("=> "),
    );
    bar.set_message(msg);
    bar
}

/// Histograms of the target states, one per dimension, for the dataset PNG.
pub fn target_histograms(ds: &Dataset, bins_per_dim: usize) -> Vec<crate::plot::Histogram> {
    const NAMES: [&str; 4] = ["x [m]", "x_dot [m/s]", "theta [rad]", "theta_dot [rad/s]"];
    let b = &ds.manifest.binning;
    (0..4)
        .map(|d| {
            let mut counts = vec![0u64; bins_per_dim];
            for t in &ds.targets {
                let u = ((t[d] - b.lo[d]) / (b.hi[d] - b.lo[d]) * bins_per_dim as f64).floor();
                counts[(u.max(0.0) as usize).min(bins_per_dim - 1)] += 1;
            }
            crate::plot::Histogram {
                title: NAMES[d].to_string(),
                lo: b.lo[d],
                hi: b.hi[d],
                counts,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(seed: u64) -> CollectConfig {
        CollectConfig {
            samples: 600,
            seed,
            binning: Binning {
                cap: 40,
                ..Binning::default()
            },
            ..CollectConfig::default()
        }
    }

    #[test]
    fn windows_are_consecutive_simulated_frames_with_their_target() {
        let cfg = small(3);
        let ds = collect(&cfg, false).unwrap();
        assert_eq!(ds.len(), 600);
        let mut maker = FrameMaker::new(cfg.render);
        let mut frame = vec![0u8; FRAME_BYTES];
        for w in 0..ds.len() {
            let start = ds.window_start[w] as usize;
            let mut s = State::from_array(ds.frame_states[start]);
            for i in 0..WINDOW {
                assert_eq!(
                    s.to_array(),
                    ds.frame_states[start + i],
                    "window {w} frame {i}"
                );
                s = crate::sim::dynamics::step(s, Action::from_index(ds.actions[w][i]).unwrap());
            }
            assert_eq!(s.to_array(), ds.targets[w], "window {w} target is s_(k+4)");
        }
        for i in (0..ds.frame_states.len()).step_by(17) {
            maker.make_into(&State::from_array(ds.frame_states[i]), &mut frame);
            assert_eq!(
                frame.as_slice(),
                ds.frame(i),
                "frame {i} is the render of its state"
            );
        }
        assert!(ds.manifest.bin_counts.iter().all(|&c| c <= 40));
        assert_eq!(ds.manifest.bin_counts.iter().sum::<usize>(), 600);
    }

    #[test]
    fn same_seed_same_dataset() {
        let a = collect(&small(5), false).unwrap();
        assert_eq!(a, collect(&small(5), false).unwrap());
        assert_ne!(a.targets, collect(&small(6), false).unwrap().targets);
    }
}
