//! DQN as stable-baselines3 runs it with the paper's settings, one loop read top to bottom:
//! act (epsilon-greedy) -> store -> sample -> TD target -> Huber loss -> Adam step (grad norm
//! clipped) -> hard target sync.

use std::time::Instant;

use anyhow::Result;
use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::checkpoint::{Checkpoints, ValidationConfig};
use super::dqn_checkpoint::{self as ck, DqnRunState, RngState, RunFiles};
use super::policy::{load_net, save_agent};
use super::qnet::{HostMlp, QNet, QNetConfig};
use super::replay::{ReplayBuffer, Transition};
use crate::perception::closed_loop::{ClosedLoop, LoopStep, Observer, to_f32};
use crate::progress::progress_bar;
use crate::sim::dynamics::X_THRESHOLD;
use crate::sim::env::DEFAULT_RESET_HALF_WIDTH;
use crate::sim::episode::WARMUP_STEPS;
use crate::sim::{Action, CartPoleEnv, ResetRanges, ShapedReward};

#[derive(Debug, Clone, Serialize, Deserialize, clap::Args)]
pub struct DqnConfig {
    /// Environment steps to train for (the paper: 100,000).
    #[arg(long, default_value_t = 100_000)]
    pub total_steps: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-4)]
    pub lr: f64,
    /// Discount factor.
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f64,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Replay capacity.
    #[arg(long, default_value_t = 100_000)]
    pub buffer: usize,
    /// Steps of pure exploration before the first gradient step.
    #[arg(long, default_value_t = 1_000)]
    pub learning_starts: usize,
    /// Gradient steps per environment step.
    #[arg(long, default_value_t = 1)]
    pub gradient_steps: usize,
    /// Hard copy of the online network into the target network every this many steps.
    #[arg(long, default_value_t = 500)]
    pub target_update: usize,
    #[arg(long, default_value_t = 1.0)]
    pub epsilon_start: f64,
    #[arg(long, default_value_t = 0.02)]
    pub epsilon_end: f64,
    /// Share of training over which epsilon decays linearly.
    #[arg(long, default_value_t = 0.1)]
    pub exploration_fraction: f64,
    /// Gradient-norm clip.
    #[arg(long, default_value_t = 10.0)]
    pub max_grad_norm: f32,
    /// Shaped-reward weight on |x| (lambda_1).
    #[arg(long, default_value_t = 0.1)]
    pub reward_position: f64,
    /// Shaped-reward weight on |theta| (lambda_2).
    #[arg(long, default_value_t = 1.0)]
    pub reward_angle: f64,
    /// Shaped-reward penalty on switching action (lambda_3).
    #[arg(long, default_value_t = 0.35)]
    pub reward_switch: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training episodes start with x uniform in [-W, W] m (the other components in
    /// gymnasium's box). gymnasium's 0.05 keeps every start near the centre, so the agent
    /// rarely has to bring the cart back from off centre; validation always uses gymnasium's
    /// starts.
    #[arg(long, default_value_t = DEFAULT_RESET_HALF_WIDTH, value_name = "W")]
    #[serde(default = "default_start_x")]
    pub start_x: f64,
    /// Start from this agent's weights (a model directory) instead of a random initialisation:
    /// a second, fine-tuning stage, typically with a lower `--lr` and `--epsilon-start`.
    #[arg(long)]
    #[serde(default)]
    pub init_from: Option<std::path::PathBuf>,
    /// Write a training checkpoint (networks, optimizer, replay buffer, random state) every this
    /// many steps, at the next episode end, into `RUN/checkpoint` (0: never); `--resume`
    /// continues from it exactly.
    #[arg(long, default_value_t = 10_000)]
    #[serde(skip, default = "default_checkpoint_every")]
    pub checkpoint_every: usize,
    #[command(flatten)]
    #[serde(default)]
    pub validation: ValidationConfig,
}

fn default_start_x() -> f64 {
    DEFAULT_RESET_HALF_WIDTH
}

fn default_checkpoint_every() -> usize {
    10_000
}

/// The paper's settings (as stable-baselines3 runs them); the flags' defaults are these.
impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            lr: 1e-4,
            gamma: 0.99,
            batch: 64,
            buffer: 100_000,
            learning_starts: 1_000,
            gradient_steps: 1,
            target_update: 500,
            epsilon_start: 1.0,
            epsilon_end: 0.02,
            exploration_fraction: 0.1,
            max_grad_norm: 10.0,
            reward_position: 0.1,
            reward_angle: 1.0,
            reward_switch: 0.35,
            seed: 0,
            start_x: DEFAULT_RESET_HALF_WIDTH,
            init_from: None,
            checkpoint_every: default_checkpoint_every(),
            validation: ValidationConfig::default(),
        }
    }
}

impl DqnConfig {
    /// Where training episodes start.
    pub fn start_ranges(&self) -> ResetRanges {
        ResetRanges {
            x: (-self.start_x, self.start_x),
            ..ResetRanges::DEFAULT
        }
    }

    pub fn reward(&self) -> ShapedReward {
        ShapedReward {
            position: self.reward_position,
            angle: self.reward_angle,
            switch: self.reward_switch,
        }
    }

    fn epsilon(&self, step: usize) -> f64 {
        let span = (self.exploration_fraction * self.total_steps as f64).max(1.0);
        let t = (step as f64 / span).min(1.0);
        self.epsilon_start + t * (self.epsilon_end - self.epsilon_start)
    }
}

/// One finished training episode (the run's `episodes.csv` has one row each).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpisodeLog {
    pub episode: usize,
    pub total_steps: usize,
    pub shaped_return: f64,
    pub length: usize,
    pub epsilon: f64,
    pub mean_loss: f64,
    pub mean_q: f64,
    pub steps_per_s: f64,
}

pub struct DqnOutcome {
    /// The weights after the last step (the checkpoints kept the best ones).
    pub model: QNet,
    pub episodes: Vec<EpisodeLog>,
    pub seconds: f64,
    /// Of `seconds`, the time spent validating.
    pub validation_seconds: f64,
    /// Training speed, validation excluded.
    pub steps_per_s: f64,
    /// Every step was played (false: stopped at `RunFiles::stop_after`, a checkpoint written).
    pub finished: bool,
}

/// Huber loss with delta 1 (SB3's smooth L1), mean over the batch.
fn huber(diff: Tensor<2>) -> Tensor<1> {
    let abs = diff.abs();
    let quad = abs.clone().clamp_max(1.0);
    (quad.clone().powi_scalar(2).mul_scalar(0.5) + (abs - quad)).mean()
}

/// Trains an agent on what `observer` shows it, in seeded CartPole-v1 episodes; `checkpoints`
/// (e.g. a validator with its own observer of the same kind) judges the network along the way
/// and keeps the best. With `run`, training checkpoints go to (and resume from) its directory.
pub fn train_dqn(
    cfg: &DqnConfig,
    observer: Observer,
    mut checkpoints: Option<&mut dyn Checkpoints>,
    device: &Device,
    progress: bool,
    run: Option<&RunFiles>,
) -> Result<DqnOutcome> {
    anyhow::ensure!(
        cfg.batch > 0 && cfg.target_update > 0 && cfg.total_steps > 0,
        "batch, target-update and total-steps must be positive"
    );
    anyhow::ensure!(
        cfg.start_x.is_finite() && (0.0..X_THRESHOLD).contains(&cfg.start_x),
        "--start-x must be in [0, {X_THRESHOLD}) m (inside the cart's bounds), got {}",
        cfg.start_x
    );
    let ad = device.clone().autodiff();
    ad.seed(cfg.seed);
    let mut online: QNet = match &cfg.init_from {
        Some(dir) => load_net(dir, &ad)?,
        None => QNetConfig::new().init(&ad),
    };
    let mut target = online.clone();
    let mut host: HostMlp = online.to_host();
    let mut optim = AdamConfig::new()
        .with_epsilon(1e-8)
        .with_grad_clipping(Some(GradientClippingConfig::Norm(cfg.max_grad_norm)))
        .init();
    let reward_fn = cfg.reward();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut lp = ClosedLoop::new(CartPoleEnv::new(cfg.seed.wrapping_add(1)), observer);
    let starts = cfg.start_ranges();
    let mut buffer = ReplayBuffer::new(cfg.buffer);
    let bar = progress_bar(progress, cfg.total_steps as u64, "DQN steps");
    let t0 = Instant::now();
    let mut validation_seconds = 0.0;
    let mut episodes = Vec::new();

    let mut step = 0usize;
    let mut seconds_before = 0.0;
    if let Some(run) = run.filter(|r| r.resume && r.dir.join(ck::STATE).exists()) {
        let state = DqnRunState::load(&run.dir)?;
        state.check_same_run(cfg, &run.dir)?;
        online = load_net(&run.dir.join(ck::ONLINE), &ad)?;
        target = load_net(&run.dir.join(ck::TARGET), &ad)?;
        host = online.to_host();
        optim = optim
            .load(run.dir.join(ck::OPTIMIZER))
            .map_err(|e| anyhow::anyhow!("cannot load the optimizer state: {e:?}"))?;
        buffer = ck::read_replay(&run.dir.join(ck::REPLAY))?;
        rng = state.rng.restore()?;
        *lp.env.rng() = state.env_rng.restore()?;
        if let Some(v) = checkpoints.as_deref_mut() {
            v.load(&run.dir.join(ck::VALIDATION), device)?;
        }
        (step, episodes) = (state.step, state.episodes);
        (seconds_before, validation_seconds) = (state.seconds, state.validation_seconds);
        tracing::info!(step, "resumed from {}", run.dir.display());
    }
    bar.set_position(step as u64);
    let mut last_checkpoint = step;
    let mut finished = true;
    let (mut obs, mut prev_action) = start_episode(&mut lp, &starts);
    let (mut ep_return, mut ep_len, mut ep_loss, mut ep_q, mut ep_updates) =
        (0f64, 0usize, 0f64, 0f64, 0usize);
    let mut t_episode = Instant::now();
    let mut ep_start_step = 0usize;
    while step < cfg.total_steps {
        // Act.
        let eps = cfg.epsilon(step);
        let a = if rng.random::<f64>() < eps {
            rng.random_range(0..2u8)
        } else {
            host.greedy(&to_f32(&obs))
        };
        let action = Action::from_index(a).expect("0 or 1");
        let LoopStep {
            observation,
            terminated,
            truncated,
            ..
        } = lp.step(action);
        let next_obs = observation.expect("the ring is full after warm-up");
        // The paper's shaped reward, on what the agent observes.
        let r = reward_fn.reward(
            &crate::sim::State::from_array(next_obs),
            action,
            prev_action,
        );
        // Store. A time-limit truncation is not terminal: the TD target still bootstraps.
        buffer.push(Transition {
            obs: to_f32(&obs),
            action: a,
            reward: r as f32,
            next_obs: to_f32(&next_obs),
            terminal: terminated,
        });
        step += 1;
        ep_return += r;
        ep_len += 1;
        obs = next_obs;
        prev_action = Some(action);

        // Learn.
        if step >= cfg.learning_starts && buffer.len() >= cfg.batch {
            for _ in 0..cfg.gradient_steps {
                let b = buffer.sample(cfg.batch, &mut rng);
                let n = cfg.batch;
                let obs_t = Tensor::<2>::from_data(TensorData::new(b.obs, [n, 4]), &ad);
                let next_t = Tensor::<2>::from_data(TensorData::new(b.next_obs, [n, 4]), &ad);
                let act_t = Tensor::<2, Int>::from_data(TensorData::new(b.actions, [n, 1]), &ad);
                let rew_t = Tensor::<2>::from_data(TensorData::new(b.rewards, [n, 1]), &ad);
                let term_t = Tensor::<2>::from_data(TensorData::new(b.terminal, [n, 1]), &ad);
                // TD target from the frozen target network, no gradient through it.
                let next_q = target.forward(next_t).max_dim(1).detach();
                let y = rew_t
                    + next_q
                        .mul(term_t.neg().add_scalar(1.0))
                        .mul_scalar(cfg.gamma);
                let q = online.forward(obs_t).gather(1, act_t);
                ep_q += q.clone().mean().into_scalar::<f32>() as f64;
                let loss = huber(q - y.detach());
                ep_loss += loss.clone().into_scalar::<f32>() as f64;
                ep_updates += 1;
                let grads = GradientsParams::from_grads(loss.backward(), &online);
                online = optim.step(cfg.lr, online, grads);
            }
            host = online.to_host();
        }
        // Sync the target network.
        if step.is_multiple_of(cfg.target_update) {
            target = online.clone();
        }
        if let Some(v) = checkpoints.as_deref_mut()
            && step >= cfg.learning_starts
            && v.due(step)
        {
            let tv = Instant::now();
            let (score, best) = v.judge(step, &online.valid());
            validation_seconds += tv.elapsed().as_secs_f64();
            tracing::info!(
                step,
                episodes = score.episodes,
                success = score.success_rate,
                mean_length = score.mean_length,
                worst_mae_ratio = score.worst_mae_ratio,
                best,
                "validation"
            );
        }

        if terminated || truncated || step == cfg.total_steps {
            let log = EpisodeLog {
                episode: episodes.len(),
                total_steps: step,
                shaped_return: ep_return,
                length: ep_len + WARMUP_STEPS,
                epsilon: eps,
                mean_loss: ep_loss / ep_updates.max(1) as f64,
                mean_q: ep_q / ep_updates.max(1) as f64,
                steps_per_s: (step - ep_start_step) as f64 / t_episode.elapsed().as_secs_f64(),
            };
            bar.set_position(step as u64);
            bar.set_message(format!("ep {} len {}", log.episode, log.length));
            episodes.push(log);
            // Between episodes the loop's state is the environment's generator: the place to
            // checkpoint, before the next reset draws from it.
            if let Some(run) = run {
                let stop = run.stop_after.is_some_and(|s| step >= s) && step < cfg.total_steps;
                let due = cfg.checkpoint_every > 0
                    && step < cfg.total_steps
                    && step - last_checkpoint >= cfg.checkpoint_every;
                if due || stop {
                    let state = DqnRunState {
                        config: cfg.clone(),
                        step,
                        episodes: episodes.clone(),
                        seconds: seconds_before + t0.elapsed().as_secs_f64(),
                        validation_seconds,
                        rng: RngState::of(&rng),
                        env_rng: RngState::of(lp.env.rng()),
                    };
                    let judge = checkpoints.as_deref();
                    save_checkpoint(&run.dir, &state, [&online, &target], &optim, &buffer, judge)?;
                    last_checkpoint = step;
                    if stop {
                        finished = false;
                        break;
                    }
                }
            }
            (obs, prev_action) = start_episode(&mut lp, &starts);
            (ep_return, ep_len, ep_loss, ep_q, ep_updates) = (0.0, 0, 0.0, 0.0, 0);
            t_episode = Instant::now();
            ep_start_step = step;
        }
    }
    bar.finish_and_clear();
    let seconds = seconds_before + t0.elapsed().as_secs_f64();
    Ok(DqnOutcome {
        model: online.valid(),
        episodes,
        seconds,
        validation_seconds,
        steps_per_s: step as f64 / (seconds - validation_seconds),
        finished,
    })
}

/// Writes a training checkpoint as one directory (the previous one stays until it is complete).
fn save_checkpoint(
    dir: &std::path::Path,
    state: &DqnRunState,
    [online, target]: [&QNet; 2],
    optim: &burn::optim::ModuleOptimizer,
    buffer: &ReplayBuffer,
    judge: Option<&dyn Checkpoints>,
) -> Result<()> {
    crate::atomic_file::replace_dir(dir, |tmp| {
        save_agent(online, &tmp.join(ck::ONLINE))?;
        save_agent(target, &tmp.join(ck::TARGET))?;
        optim
            .save(tmp.join(ck::OPTIMIZER))
            .map_err(|e| anyhow::anyhow!("cannot save the optimizer state: {e:?}"))?;
        ck::write_replay(buffer, &tmp.join(ck::REPLAY))?;
        if let Some(j) = judge {
            j.save(&tmp.join(ck::VALIDATION))?;
        }
        crate::atomic_file::write(tmp.join(ck::STATE), serde_json::to_string_pretty(state)?)
    })?;
    tracing::info!(step = state.step, "checkpoint written to {}", dir.display());
    Ok(())
}

/// Resets to a start drawn in `starts` and plays the warm-up until an episode survives it.
fn start_episode(lp: &mut ClosedLoop, starts: &ResetRanges) -> ([f64; 4], Option<Action>) {
    loop {
        let start = lp.env.reset_in(starts);
        let steps = lp.begin_episode(start);
        if let Some((a, last)) = steps.last()
            && !(last.terminated || last.truncated)
            && let Some(obs) = last.observation
        {
            return (obs, Some(*a));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn training_starts_are_gymnasiums_unless_widened_in_x() {
        let mut cfg = DqnConfig::default();
        // The default must be gymnasium's box exactly: the shipped agents' runs replay bit for bit.
        assert_eq!(cfg.start_ranges(), ResetRanges::DEFAULT);
        cfg.start_x = 1.0;
        let r = cfg.start_ranges();
        assert_eq!(r.x, (-1.0, 1.0));
        assert_eq!(
            (r.x_dot, r.theta, r.theta_dot),
            (
                ResetRanges::DEFAULT.x_dot,
                ResetRanges::DEFAULT.theta,
                ResetRanges::DEFAULT.theta_dot
            )
        );
        for bad in [-0.1, X_THRESHOLD, f64::NAN] {
            cfg.start_x = bad;
            let err = train_dqn(
                &cfg,
                Observer::TrueState,
                None,
                &Device::flex(),
                false,
                None,
            )
            .err()
            .unwrap();
            assert!(err.to_string().contains("--start-x"), "{err}");
        }
    }

    /// `Default` is what the flags default to: the CLI parses nothing the library does not know.
    #[test]
    fn the_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<DqnConfig>(&[]);
    }
}
