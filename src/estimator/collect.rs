//! Collection of the state-space-balanced dataset, as the paper: random actions, 40 % of
//! episodes from targeted resets, every 4-frame window whose target state's cell still has room.
//!
//! Episodes can instead be played by a trained agent on the true state, each action replaced by
//! a random one with probability epsilon ([`AgentBehaviour`]): windows from where a balancing
//! controller keeps the pole, which random actions reach only for a few steps after a reset.
//!
//! Collection runs in two passes so that it is both deterministic and parallel: the physics
//! (cheap) decides every window in episode order from one seed; then the frames those windows
//! need are rendered in parallel, each a pure function of its state.

use std::path::PathBuf;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::binning::Binning;
use super::dataset::{DATASET_FORMAT_VERSION, Dataset, Manifest, WINDOW};
use crate::progress::progress_bar;
use crate::sim::camera::{FrameMaker, RenderPath};
use crate::sim::{Action, CartPoleEnv, Policy, ResetRanges, State};
use crate::vision::FRAME_BYTES;

/// Who chooses the actions of an agent-played collection (the caller loads the agent and
/// passes it to [`collect`]; the manifest records where it came from).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentBehaviour {
    /// The agent's model directory; it acts greedily on the true state.
    pub policy: PathBuf,
    /// Probability that an action is uniformly random instead.
    pub epsilon: f64,
}

/// Chooses each episode's actions: uniformly random (the paper) or an epsilon-greedy agent.
enum ActionSource<'a> {
    Random,
    Agent {
        policy: &'a dyn Policy,
        epsilon: f64,
    },
}

impl<'a> ActionSource<'a> {
    fn new(agent: Option<&AgentBehaviour>, policy: Option<&'a dyn Policy>) -> Result<Self> {
        let (agent, policy) = match (agent, policy) {
            (None, None) => return Ok(Self::Random),
            (Some(a), Some(p)) => (a, p),
            (Some(a), None) => anyhow::bail!("no agent given for {}", a.policy.display()),
            (None, Some(_)) => anyhow::bail!("an agent was given but the config names none"),
        };
        anyhow::ensure!(
            (0.0..=1.0).contains(&agent.epsilon),
            "the agent's epsilon must be in [0, 1], got {}",
            agent.epsilon
        );
        Ok(Self::Agent {
            policy,
            epsilon: agent.epsilon,
        })
    }

    fn act(&self, state: &State, rng: &mut impl Rng) -> u8 {
        match self {
            Self::Agent { policy, epsilon } if rng.random::<f64>() >= *epsilon => {
                policy.act(&state.to_array()).index()
            }
            _ => rng.random_range(0..2),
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
    /// Episodes played by this agent instead of random actions.
    pub agent: Option<AgentBehaviour>,
    /// A camera drawn per episode from these ranges (frames then go through it at 600x400
    /// and are area-resized, whatever `render` says).
    #[serde(default)]
    pub camera_ranges: Option<crate::sim::CameraRanges>,
    /// With `camera_ranges`: the share of episodes seen through their camera's calibrated
    /// window (x and x_dot readable); the others keep the drawn pose, and their windows are
    /// marked uncalibrated (no x, x_dot loss).
    #[serde(default)]
    pub calibrated_share: f64,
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
            agent: None,
            camera_ranges: None,
            calibrated_share: 0.0,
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

/// Collects the dataset `cfg` describes; `policy` plays the episodes when `cfg.agent` names one.
pub fn collect(
    cfg: &CollectConfig,
    policy: Option<&dyn Policy>,
    progress: bool,
) -> Result<Dataset> {
    cfg.binning.validate()?;
    anyhow::ensure!(cfg.samples > 0, "--samples must be positive");
    anyhow::ensure!(
        (0.0..=1.0).contains(&cfg.targeted_fraction),
        "the targeted fraction must be in [0, 1]"
    );
    anyhow::ensure!(
        (0.0..=1.0).contains(&cfg.calibrated_share),
        "the calibrated share must be in [0, 1]"
    );
    let source = ActionSource::new(cfg.agent.as_ref(), policy)?;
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
            let a = source.act(states.last().expect("the reset state"), env.rng());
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
    // The planned episode of each stored frame (its camera, under --camera-randomize).
    let mut frame_episode: Vec<u32> = Vec::new();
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
                frame_episode.resize(frame_states.len(), ep as u32);
                stored_until = k + WINDOW;
                window_start.push((base) as u32);
                base += WINDOW;
            } else {
                frame_states.extend_from_slice(&p.states[stored_until..k + WINDOW]);
                frame_episode.resize(frame_states.len(), ep as u32);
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
    // One camera per episode, drawn from its own stream so the windows do not depend on it;
    // each seen through its calibrated window or as it is.
    let (cameras, calibrated): (Vec<Option<crate::sim::CameraModel>>, Vec<bool>) = {
        let mut cam_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0xCA_3E_7A_00);
        (0..planned.len())
            .map(|_| match &cfg.camera_ranges {
                None => (None, true),
                Some(r) => {
                    let camera = r.sample(&mut cam_rng);
                    if cam_rng.random_bool(cfg.calibrated_share) {
                        (Some(camera.calibrated_view(&mut cam_rng)), true)
                    } else {
                        (Some(camera), false)
                    }
                }
            })
            .unzip()
    };

    let bar = progress_bar(progress, frame_states.len() as u64, "rendering frames");
    let mut frames = vec![0u8; frame_states.len() * FRAME_BYTES];
    frames
        .par_chunks_mut(FRAME_BYTES * 256)
        .zip(
            frame_states
                .par_chunks(256)
                .zip(frame_episode.par_chunks(256)),
        )
        .for_each_init(
            || (FrameMaker::new(cfg.render), None::<u32>),
            |(maker, camera_of), (out, (states, eps))| {
                // Each chunk draws its noise afresh: the frames do not depend on how rayon
                // splits the work.
                *camera_of = None;
                for ((slot, s), &ep) in out.chunks_exact_mut(FRAME_BYTES).zip(states).zip(eps) {
                    if cfg.camera_ranges.is_some() && *camera_of != Some(ep) {
                        maker.set_camera(cameras[ep as usize].clone(), cfg.seed ^ ep as u64);
                        *camera_of = Some(ep);
                    }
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
            render: match cfg.camera_ranges {
                Some(_) => "camera600x400".to_string(),
                None => cfg.render.name().to_string(),
            },
            bin_counts: counts,
            camera_ranges: cfg.camera_ranges.clone(),
            calibrated_share: cfg.camera_ranges.as_ref().map(|_| cfg.calibrated_share),
            agent: cfg.agent.clone(),
            source: None,
            crate_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        frames,
        frame_states: frame_states.iter().map(|s| s.to_array()).collect(),
        window_start,
        actions: window_actions,
        track_calibrated: episodes.iter().map(|&ep| calibrated[ep as usize]).collect(),
        targets,
        episodes,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pushes toward where the pole falls: balances for hundreds of steps.
    struct Balancer;

    impl Policy for Balancer {
        fn act(&self, s: &[f64; 4]) -> Action {
            let lean = s[2] + 0.5 * s[3] + 0.02 * s[0] + 0.1 * s[1];
            if lean > 0.0 {
                Action::PushRight
            } else {
                Action::PushLeft
            }
        }
    }

    fn agent_of(cfg: &CollectConfig) -> Option<&'static dyn Policy> {
        cfg.agent.as_ref().map(|_| &Balancer as &dyn Policy)
    }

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
    fn a_randomised_camera_changes_the_frames_but_not_the_windows() {
        // Few windows: every frame is rendered at 600x400 and developed (JPEG included).
        let tiny = CollectConfig {
            samples: 40,
            ..small(5)
        };
        let plain = collect(&tiny, None, false).unwrap();
        let cfg = CollectConfig {
            camera_ranges: Some(crate::sim::CameraRanges::default()),
            ..tiny
        };
        let seen = collect(&cfg, None, false).unwrap();
        assert_eq!(seen.frame_states, plain.frame_states);
        assert_eq!(seen.targets, plain.targets);
        assert_ne!(seen.frames, plain.frames);
        assert_eq!(seen.manifest.render, "camera600x400");
        assert!(seen.manifest.camera_ranges.is_some());
        // Frames of one episode share a camera: the same state looks the same within it.
        let again = collect(&cfg, None, false).unwrap();
        assert_eq!(again.frames, seen.frames, "seeded: the same cameras again");
        // Drawn poses, never calibrated: no window's x can be read.
        assert!(seen.track_calibrated.iter().all(|&c| !c));
        assert!(plain.track_calibrated.iter().all(|&c| c));
    }

    #[test]
    fn a_calibrated_share_of_episodes_is_marked_per_episode() {
        let cfg = CollectConfig {
            samples: 120,
            camera_ranges: Some(crate::sim::CameraRanges::default()),
            calibrated_share: 0.5,
            ..small(6)
        };
        let ds = collect(&cfg, None, false).unwrap();
        assert_eq!(ds.manifest.calibrated_share, Some(0.5));
        let calibrated = ds.track_calibrated.iter().filter(|&&c| c).count();
        assert!(
            calibrated > 0 && calibrated < ds.len(),
            "{calibrated} of {}",
            ds.len()
        );
        for w in 1..ds.len() {
            if ds.episodes[w] == ds.episodes[w - 1] {
                assert_eq!(ds.track_calibrated[w], ds.track_calibrated[w - 1]);
            }
        }
        let dir = tempfile::tempdir().unwrap();
        ds.save(dir.path()).unwrap();
        assert_eq!(Dataset::load(dir.path()).unwrap(), ds);
        let bad = CollectConfig {
            calibrated_share: 1.5,
            ..cfg
        };
        assert!(collect(&bad, None, false).is_err());
    }

    #[test]
    fn windows_are_consecutive_simulated_frames_with_their_target() {
        let cfg = small(3);
        let ds = collect(&cfg, agent_of(&cfg), false).unwrap();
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
    fn an_agent_played_collection_stays_near_upright_and_records_its_agent() {
        let agent = AgentBehaviour {
            policy: "a hand-written balancing law".into(),
            epsilon: 0.1,
        };
        let cfg = CollectConfig {
            samples: 2_000,
            binning: Binning {
                cap: 2_000,
                ..Binning::default()
            },
            targeted_fraction: 0.0,
            agent: Some(agent.clone()),
            ..small(4)
        };
        let ds = collect(&cfg, agent_of(&cfg), false).unwrap();
        assert_eq!(ds.manifest.agent.as_ref(), Some(&agent));
        // Random actions end an episode after ~20 steps; the agent balances to the time limit.
        assert!(
            ds.manifest.episodes <= 5,
            "{} episodes for 2,000 windows",
            ds.manifest.episodes
        );
        let upright = |d: &Dataset| d.targets.iter().filter(|t| t[2].abs() < 0.02).count();
        assert!(
            upright(&ds) * 4 > ds.len() * 3,
            "{} of {} upright",
            upright(&ds),
            ds.len()
        );
        let random = collect(&small(4), None, false).unwrap();
        assert_eq!(random.manifest.agent, None);
        assert!(random.manifest.episodes > 20);
        assert!(
            upright(&random) * 4 < random.len(),
            "{} upright",
            upright(&random)
        );
    }

    #[test]
    fn an_out_of_range_epsilon_is_refused() {
        let cfg = CollectConfig {
            agent: Some(AgentBehaviour {
                policy: "a hand-written balancing law".into(),
                epsilon: 1.5,
            }),
            ..small(4)
        };
        let err = collect(&cfg, agent_of(&cfg), false)
            .unwrap_err()
            .to_string();
        assert!(err.contains("epsilon"), "{err}");
    }

    #[test]
    fn appended_windows_keep_their_frames_actions_and_targets() {
        let (a, b) = (
            collect(&small(7), None, false).unwrap(),
            collect(&small(8), None, false).unwrap(),
        );
        let mut joined = a.clone();
        assert_eq!(joined.append(b.clone()), a.len());
        assert_eq!(joined.len(), a.len() + b.len());
        assert_eq!(
            joined.manifest.episodes,
            a.manifest.episodes + b.manifest.episodes
        );
        for w in (0..b.len()).step_by(13) {
            let j = a.len() + w;
            assert!(joined.window_frames(j).eq(b.window_frames(w)), "window {w}");
            assert_eq!(joined.actions[j], b.actions[w]);
            assert_eq!(joined.targets[j], b.targets[w]);
            assert_eq!(
                joined.episodes[j],
                b.episodes[w] + a.manifest.episodes as u32
            );
        }
        assert!(joined.window_frames(5).eq(a.window_frames(5)));
    }

    #[test]
    fn same_seed_same_dataset() {
        let a = collect(&small(5), None, false).unwrap();
        assert_eq!(a, collect(&small(5), None, false).unwrap());
        assert_ne!(a.targets, collect(&small(6), None, false).unwrap().targets);
    }
}
