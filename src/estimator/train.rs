//! Training of the estimator: MSE on range-normalised targets, Adam with a cosine-decayed
//! learning rate, batch 32 of i.i.d. windows, an 80:20 random split, evaluation every
//! `eval_every` windows with early stopping, and a checkpoint at every evaluation so that an
//! interrupted run resumes where it stopped (`--resume`).

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::batch::{Batch, HostBatch, masked_mse, rows4, window_example};
use super::dataset::Dataset;
use super::model::{EstimateTarget, Estimator, EstimatorConfig, STATE_RANGES, denormalise};
use crate::progress::progress_bar;

#[derive(Debug, Clone, Serialize, Deserialize, clap::Args)]
pub struct TrainConfig {
    /// Dataset directory (from `cartpole collect`).
    #[arg(long, default_value = "data/estimator")]
    pub dataset: PathBuf,
    /// Further datasets trained on together with --dataset (repeat the flag), e.g. windows from
    /// a balancing agent's episodes (`collect --policy`). Each is split 80:20 on its own, so
    /// --dataset's split is the one it has alone.
    #[arg(long)]
    #[serde(default)]
    pub extra_dataset: Vec<PathBuf>,
    /// Run directory: checkpoints, logs, plots, the final model.
    #[arg(long, default_value = "runs/estimator")]
    pub run_dir: PathBuf,
    /// Passes over the training split at most.
    #[arg(long, default_value_t = 10)]
    pub epochs: usize,
    /// Stop after this many training windows (0 = epochs decide); the cosine schedule spans it.
    #[arg(long, default_value_t = 0)]
    pub max_windows: usize,
    /// Stop after this many minutes of training (0 = no limit); the best checkpoint is kept.
    #[arg(long, default_value_t = 0.0)]
    pub max_minutes: f64,
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Peak learning rate (Adam).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    /// Final learning rate as a fraction of the peak (cosine decay).
    #[arg(long, default_value_t = 0.02)]
    pub lr_final_fraction: f64,
    /// Share of windows held out for validation.
    #[arg(long, default_value_t = 0.2)]
    pub val_fraction: f64,
    /// Evaluate (and checkpoint) every this many training windows.
    #[arg(long, default_value_t = 16_000)]
    pub eval_every: usize,
    /// Validation windows used per evaluation (a fixed subset of the split; 0 = all).
    #[arg(long, default_value_t = 4_000)]
    pub val_windows: usize,
    /// Evaluations without improvement before stopping.
    #[arg(long, default_value_t = 10)]
    pub patience: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Continue from the run directory's last checkpoint.
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights (a model directory or `.bpk`) with a fresh optimizer: a second
    /// stage, e.g. on a dataset binned over the balancing region. Once the run has a checkpoint,
    /// `--resume` continues from that instead.
    #[arg(long)]
    #[serde(default)]
    pub init_from: Option<PathBuf>,
    /// Layer sizes of a fresh model as CONV1,CONV2,FEATURES,HIDDEN (the paper: 16,32,128,128).
    /// A resumed run or a second stage keeps the sizes of the weights it continues.
    #[arg(long, value_parser = parse_sizes, default_value = "16,32,128,128")]
    #[serde(default = "paper_sizes")]
    pub sizes: [usize; 4],
    /// What the network learns to estimate from frames k-3..k: `next` (the paper's s_{k+1},
    /// after the action that follows frame k) or `current` (s_k, the newest frame's own state).
    /// Default: the paper's for a fresh model, the one `--init-from`'s weights learnt for a
    /// second stage; a resumed run keeps its own.
    #[arg(long, value_enum)]
    #[serde(default)]
    pub target: Option<EstimateTarget>,
    /// Split each batch into this many shards, each on its own thread and core, the gradients
    /// summed (the same step as 1, up to float rounding). With `--backprop burn` each shard has
    /// its own copy of the parameters (`estimator::shards`), and 1 means burn's own threading
    /// inside each op (what runs before 2026-12-21 used).
    #[arg(long, default_value_t = 2)]
    #[serde(default = "one_shard")]
    pub shards: usize,
    /// How the gradients are computed on the CPU: `host` (the backward pass written out,
    /// `estimator::host::backprop`; the same gradients as burn's to float rounding) or `burn`
    /// (burn's autodiff). A GPU device always uses burn's.
    #[arg(long, value_enum, default_value_t = Backprop::Host)]
    #[serde(default)]
    pub backprop: Backprop,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Where a CPU training step's gradients come from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Backprop {
    /// The forward and backward passes on host buffers, one SGEMM per product, the batch's
    /// shards on their own cores.
    Host,
    /// burn's autodiff (what run files written before 2026-12-22 used: the serde default).
    #[default]
    Burn,
}

/// Run files written before `--shards` existed trained unsharded.
fn one_shard() -> usize {
    1
}

/// The flags' defaults, with the dataset where `cartpole collect` writes by default.
impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            dataset: PathBuf::from("data/estimator"),
            extra_dataset: Vec::new(),
            run_dir: PathBuf::from("runs/estimator"),
            epochs: 10,
            max_windows: 0,
            max_minutes: 0.0,
            batch: 32,
            lr: 1e-3,
            lr_final_fraction: 0.02,
            val_fraction: 0.2,
            eval_every: 16_000,
            val_windows: 4_000,
            patience: 10,
            seed: 0,
            resume: false,
            init_from: None,
            sizes: paper_sizes(),
            target: None,
            shards: 2,
            backprop: Backprop::Host,
            quiet: false,
        }
    }
}

/// The paper's layer sizes, as `--sizes` takes them.
pub fn paper_sizes() -> [usize; 4] {
    let [conv1, conv2] = EstimatorConfig::PAPER_CONV_CHANNELS;
    let paper = EstimatorConfig::new();
    [conv1, conv2, paper.features, paper.hidden]
}

fn parse_sizes(s: &str) -> Result<[usize; 4], String> {
    let sizes = crate::flag_values::parse::<usize, 4>(s)
        .map_err(|e| format!("sizes are CONV1,CONV2,FEATURES,HIDDEN: {e}"))?;
    if sizes.contains(&0) {
        return Err(format!("every size must be positive, got {s:?}"));
    }
    Ok(sizes)
}

impl TrainConfig {
    /// The architecture of a fresh model.
    pub fn fresh_model(&self) -> EstimatorConfig {
        let [conv1, conv2, features, hidden] = self.sizes;
        let convs = [conv1, conv2];
        EstimatorConfig::new()
            .with_conv_channels((convs != EstimatorConfig::PAPER_CONV_CHANNELS).then_some(convs))
            .with_features(features)
            .with_hidden(hidden)
            .for_target(self.target.unwrap_or_default())
    }
}

/// What one evaluation measured.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EvalPoint {
    pub windows: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub val_rmse_pct: [f64; 4],
    pub lr: f64,
    pub windows_per_s: f64,
}

/// Progress saved beside every checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunState {
    windows: usize,
    best_val_loss: f64,
    evals_since_best: usize,
    history: Vec<EvalPoint>,
    train_seconds: f64,
}

pub struct TrainOutcome {
    pub best: Option<EvalPoint>,
    pub history: Vec<EvalPoint>,
    pub model_path: PathBuf,
    pub train_seconds: f64,
}

const CHECKPOINT: &str = "checkpoint.bpk";
const OPTIMIZER: &str = "optimizer.bpk";
/// The checkpoint's three files (weights, optimizer, run state) live in this directory of the
/// run, swapped in as one unit at each evaluation: a crash mid-save leaves the previous one.
/// Runs written before kept them flat in the run directory; those still resume.
const CHECKPOINT_DIR: &str = "checkpoint";

/// Where a run's checkpoint files are: its checkpoint directory, else (older runs) the run
/// directory itself.
fn checkpoint_dir(run_dir: &Path) -> PathBuf {
    let dir = run_dir.join(CHECKPOINT_DIR);
    if dir.join(STATE).exists() || !run_dir.join(STATE).exists() {
        dir
    } else {
        run_dir.to_path_buf()
    }
}
const BEST: &str = "best.bpk";
const STATE: &str = "state.json";

/// The random 80:20 split of window indices, fixed by the seed.
pub fn split(n: usize, val_fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut idx: Vec<usize> = (0..n).collect();
    idx.shuffle(&mut ChaCha8Rng::seed_from_u64(seed ^ 0x5EED_5911));
    let n_val = ((n as f64) * val_fraction).round() as usize;
    let val = idx.split_off(n - n_val.min(n));
    (idx, val)
}

/// The validation windows used at each evaluation: all (`limit` 0) or the first `limit` of the
/// parts' validation splits, each part contributing in proportion to its size.
fn validation_subset(parts: &[Vec<usize>], limit: usize) -> Vec<usize> {
    let total: usize = parts.iter().map(Vec::len).sum();
    if limit == 0 || limit >= total {
        return parts.concat();
    }
    parts
        .iter()
        .flat_map(|p| p.iter().copied().take(limit * p.len() / total))
        .collect()
}

fn cosine_lr(cfg: &TrainConfig, windows: usize, total: usize) -> f64 {
    let t = (windows as f64 / total.max(1) as f64).min(1.0);
    let lo = cfg.lr * cfg.lr_final_fraction;
    lo + 0.5 * (cfg.lr - lo) * (1.0 + (std::f64::consts::PI * t).cos())
}

/// Validation loss (normalised MSE) and RMSE % of range per state, of a network estimating
/// `target`.
pub fn evaluate(
    model: &Estimator,
    ds: &Dataset,
    windows: &[usize],
    target: EstimateTarget,
    device: &Device,
) -> (f64, [f64; 4]) {
    let (mut sq, mut n) = ([0f64; 4], [0usize; 4]);
    for chunk in windows.chunks(128) {
        let batch = HostBatch::from_windows(ds, chunk, target).to_tensors(device);
        let pred = rows4(model.forward(batch.frames, batch.actions));
        for (p, &w) in pred.iter().zip(chunk) {
            let p = denormalise(*p);
            let (_, truth) = window_example(ds, w, target);
            // An uncalibrated camera's x and x_dot are not in the frames: not scored.
            let scored = if ds.track_calibrated[w] { 0 } else { 2 };
            for d in scored..4 {
                let e = (p[d] - truth[d]) / STATE_RANGES[d];
                sq[d] += e * e;
                n[d] += 1;
            }
        }
    }
    let mse = (0..4).map(|d| sq[d] / n[d].max(1) as f64).sum::<f64>() / 4.0;
    (
        mse,
        std::array::from_fn(|d| 100.0 * (sq[d] / n[d].max(1) as f64).sqrt()),
    )
}

fn ensure_finite(loss: f32, windows: usize) -> Result<()> {
    anyhow::ensure!(
        loss.is_finite(),
        "training diverged: loss is {loss} at {windows} windows"
    );
    Ok(())
}

/// Trains per `cfg`, resuming from the run directory's checkpoint when asked. `on_evaluation`
/// sees the history after each evaluation (the CLI redraws the loss plot with it).
pub fn train(
    cfg: &TrainConfig,
    device: &Device,
    on_evaluation: &mut dyn FnMut(&[EvalPoint]) -> Result<()>,
) -> Result<TrainOutcome> {
    anyhow::ensure!(
        cfg.batch > 0 && cfg.eval_every > 0,
        "batch and eval-every must be positive"
    );
    anyhow::ensure!(
        cfg.shards > 0 && cfg.batch.is_multiple_of(cfg.shards),
        "--shards must divide --batch ({} into {})",
        cfg.batch,
        cfg.shards
    );
    // Shards are CPU cores; a GPU takes the whole batch.
    let shards = if *device == Device::flex() {
        cfg.shards
    } else {
        1
    };
    let host_backprop = cfg.backprop == Backprop::Host && *device == Device::flex();
    let pools = (shards > 1 && !host_backprop)
        .then(|| super::shards::ShardPools::new(shards))
        .transpose()?;
    let mut ds = Dataset::load(&cfg.dataset)?;
    let (mut train_idx, mut val_parts) = (Vec::new(), Vec::new());
    for extra in std::iter::once(None).chain(cfg.extra_dataset.iter().map(Some)) {
        let offset = match extra {
            None => 0,
            Some(dir) => ds.append(Dataset::load(dir)?),
        };
        let (train, val) = split(ds.len() - offset, cfg.val_fraction, cfg.seed);
        anyhow::ensure!(
            !train.is_empty() && !val.is_empty(),
            "{} is too small to split",
            extra.unwrap_or(&cfg.dataset).display()
        );
        train_idx.extend(train.into_iter().map(|i| i + offset));
        val_parts.push(val.into_iter().map(|i| i + offset).collect::<Vec<_>>());
    }
    let val_idx = validation_subset(&val_parts, cfg.val_windows);
    let total = if cfg.max_windows > 0 {
        cfg.max_windows
    } else {
        cfg.epochs * train_idx.len()
    };
    std::fs::create_dir_all(&cfg.run_dir)
        .with_context(|| format!("cannot create {}", cfg.run_dir.display()))?;
    let train_device = device.clone().autodiff();
    train_device.seed(cfg.seed);
    // `--resume` without a checkpoint starts the run afresh (from `--init-from` if given).
    let ckpt = checkpoint_dir(&cfg.run_dir);
    let resuming = cfg.resume && ckpt.join(STATE).exists();
    let config_path = cfg.run_dir.join("model_config.json");
    // A resumed run and a second stage keep the architecture they continue, whatever it was.
    let (model_cfg, initial) = match &cfg.init_from {
        _ if resuming => (
            EstimatorConfig::load(&config_path)
                .map_err(|e| anyhow::anyhow!("cannot resume: {}: {e}", config_path.display()))?,
            None,
        ),
        Some(path) => {
            let (c, m) = crate::model_io::load_module(path, "estimator", |c: &EstimatorConfig| {
                c.init(&train_device)
            })?;
            tracing::info!("starting from the weights in {}", path.display());
            // A second stage may retarget the weights (they learn the new target from there).
            let target = cfg.target.unwrap_or(c.target());
            (c.for_target(target), Some(m))
        }
        None => (cfg.fresh_model(), None),
    };
    model_cfg.save(&config_path)?;
    let target = model_cfg.target();
    tracing::info!("estimate target: {target:?}");
    crate::atomic_file::write(
        cfg.run_dir.join("train_config.json"),
        serde_json::to_string_pretty(cfg)?,
    )?;

    let mut model = initial.unwrap_or_else(|| model_cfg.init(&train_device));
    let mut optim = AdamConfig::new().init();
    let mut state = RunState {
        windows: 0,
        best_val_loss: f64::INFINITY,
        evals_since_best: 0,
        history: Vec::new(),
        train_seconds: 0.0,
    };
    if resuming {
        state = serde_json::from_str(&std::fs::read_to_string(ckpt.join(STATE))?)?;
        model = model
            .try_load_file(ckpt.join(CHECKPOINT))
            .map_err(|e| anyhow::anyhow!("cannot resume from {}: {e:?}", ckpt.display()))?;
        optim = optim
            .load(ckpt.join(OPTIMIZER))
            .map_err(|e| anyhow::anyhow!("cannot load the optimizer state: {e:?}"))?;
        tracing::info!(
            windows = state.windows,
            "resumed from {}",
            cfg.run_dir.display()
        );
    }

    // Batches are assembled on another thread; the order is a function of (seed, epoch) so a
    // resumed run sees the same sequence.
    let (tx, rx) = mpsc::sync_channel::<HostBatch>(4);
    let start_windows = state.windows;
    let batch = cfg.batch;
    let seed = cfg.seed;
    let ds = std::sync::Arc::new(ds);
    let producer = {
        let ds = ds.clone();
        let train_idx = train_idx.clone();
        std::thread::spawn(move || {
            let per_epoch = train_idx.len() / batch * batch;
            let mut pos = start_windows;
            loop {
                let epoch = pos / per_epoch;
                let mut order = train_idx.clone();
                order.shuffle(&mut ChaCha8Rng::seed_from_u64(
                    seed.wrapping_add(epoch as u64 * 7919),
                ));
                let mut off = pos % per_epoch;
                while off + batch <= per_epoch {
                    if tx
                        .send(HostBatch::from_windows(
                            &ds,
                            &order[off..off + batch],
                            target,
                        ))
                        .is_err()
                    {
                        return;
                    }
                    off += batch;
                    pos += batch;
                }
            }
        })
    };

    let bar = progress_bar(!cfg.quiet, total as u64, "training");
    bar.set_position(state.windows as u64);
    let t0 = Instant::now();
    let mut t_interval = Instant::now();
    let mut interval_loss = 0f64;
    let mut interval_batches = 0usize;
    let mut interval_windows = 0usize;
    let mut stop_reason = "window budget reached";
    let mut backprop =
        host_backprop.then(|| super::host::backprop::HostBackprop::new(&model, shards));
    while state.windows < total {
        let host = rx.recv().context("batch producer stopped")?;
        let (grads, loss_value) = if let Some(backprop) = &mut backprop {
            let (value, grads) = backprop.loss_and_grads(&model, &host, device);
            ensure_finite(value, state.windows)?;
            (grads, value)
        } else {
            let batch_tensors = host.to_tensors(&train_device);
            match &pools {
                None => {
                    let Batch {
                        frames,
                        actions,
                        targets,
                        weights,
                    } = batch_tensors;
                    let loss = masked_mse(model.forward(frames, actions), targets, weights);
                    let value: f32 = loss.clone().into_scalar::<f32>();
                    ensure_finite(value, state.windows)?;
                    (GradientsParams::from_grads(loss.backward(), &model), value)
                }
                Some(pools) => {
                    let count = super::shards::batch_count(&batch_tensors);
                    let parts = super::shards::split(&batch_tensors, pools.len());
                    let (grads, value) = super::shards::sharded_grads(
                        &model,
                        &parts,
                        pools,
                        &train_device,
                        |m, s| {
                            let pred = m.forward(s.frames.clone(), s.actions.clone());
                            super::shards::shard_loss(pred, s, count)
                        },
                    );
                    ensure_finite(value, state.windows)?;
                    (grads, value)
                }
            }
        };
        let lr = cosine_lr(cfg, state.windows, total);
        model = optim.step(lr, model, grads);
        state.windows += batch;
        interval_loss += loss_value as f64;
        interval_batches += 1;
        interval_windows += batch;
        bar.set_position(state.windows as u64);
        bar.set_message(format!(
            "loss {:.5}",
            interval_loss / interval_batches as f64
        ));

        let out_of_time =
            cfg.max_minutes > 0.0 && t0.elapsed().as_secs_f64() > cfg.max_minutes * 60.0;
        if interval_windows >= cfg.eval_every || state.windows >= total || out_of_time {
            let secs = t_interval.elapsed().as_secs_f64();
            let (val_loss, rmse) = evaluate(&model.valid(), &ds, &val_idx, target, device);
            let point = EvalPoint {
                windows: state.windows,
                train_loss: interval_loss / interval_batches as f64,
                val_loss,
                val_rmse_pct: rmse,
                lr,
                windows_per_s: interval_windows as f64 / secs,
            };
            bar.suspend(|| {
                tracing::info!(
                    "{:>8} windows  train {:.5}  val {:.5}  RMSE% x {:.2} x_dot {:.2} theta {:.2} theta_dot {:.2}  {:.0} windows/s",
                    point.windows, point.train_loss, val_loss, rmse[0], rmse[1], rmse[2], rmse[3], point.windows_per_s
                )
            });
            tracing::debug!(?point, "evaluation");
            state.history.push(point);
            if val_loss < state.best_val_loss {
                state.best_val_loss = val_loss;
                state.evals_since_best = 0;
                model
                    .valid()
                    .save_file(cfg.run_dir.join(BEST))
                    .map_err(|e| anyhow::anyhow!("saving best model: {e:?}"))?;
            } else {
                state.evals_since_best += 1;
            }
            state.train_seconds += t_interval.elapsed().as_secs_f64();
            crate::atomic_file::replace_dir(&cfg.run_dir.join(CHECKPOINT_DIR), |dir| {
                model
                    .clone()
                    .save_file(dir.join(CHECKPOINT))
                    .map_err(|e| anyhow::anyhow!("checkpoint: {e:?}"))?;
                optim
                    .save(dir.join(OPTIMIZER))
                    .map_err(|e| anyhow::anyhow!("optimizer checkpoint: {e:?}"))?;
                crate::atomic_file::write(dir.join(STATE), serde_json::to_string_pretty(&state)?)
            })?;
            on_evaluation(&state.history)?;
            interval_loss = 0.0;
            interval_batches = 0;
            interval_windows = 0;
            t_interval = Instant::now();
            if state.evals_since_best >= cfg.patience {
                stop_reason = "early stopping";
                break;
            }
            if out_of_time {
                stop_reason = "time budget reached";
                break;
            }
        }
    }
    bar.finish_and_clear();
    drop(rx);
    let _ = producer.join();
    tracing::info!(windows = state.windows, "training stopped: {stop_reason}");
    let best = state
        .history
        .iter()
        .min_by(|a, b| a.val_loss.total_cmp(&b.val_loss))
        .cloned();
    Ok(TrainOutcome {
        best,
        history: state.history,
        model_path: cfg.run_dir.join(BEST),
        train_seconds: state.train_seconds,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_part_splits_as_it_always_did_and_parts_share_validation_by_size() {
        let (train, val) = split(1_000, 0.2, 3);
        assert_eq!((train.len(), val.len()), (800, 200));
        assert_eq!(validation_subset(std::slice::from_ref(&val), 50), val[..50]);
        assert_eq!(validation_subset(std::slice::from_ref(&val), 0), val);
        let other: Vec<usize> = (1_000..1_100).collect();
        let both = validation_subset(&[val.clone(), other.clone()], 60);
        assert_eq!(both.len(), 60);
        assert_eq!(both[..40], val[..40]);
        assert_eq!(both[40..], other[..20]);
        assert_eq!(
            validation_subset(&[val.clone(), other.clone()], 10_000).len(),
            300
        );
    }

    #[test]
    fn sizes_parse_and_the_papers_keep_the_old_config_shape() {
        assert_eq!(parse_sizes("32, 64,128,256"), Ok([32, 64, 128, 256]));
        for bad in ["16,32,128", "16,32,0,128", "a,32,128,128"] {
            assert!(parse_sizes(bad).is_err(), "{bad}");
        }
        let cfg = |sizes| TrainConfig {
            sizes,
            ..TrainConfig::default()
        };
        assert_eq!(cfg(paper_sizes()).fresh_model().conv_channels, None);
        let wide = cfg([32, 64, 256, 128]).fresh_model();
        assert_eq!(
            (wide.conv_channels(), wide.features, wide.hidden),
            ([32, 64], 256, 128)
        );
        // A model directory from before the sizes were configurable is the paper's network.
        let old: EstimatorConfig =
            serde_json::from_str(r#"{"features": 128, "hidden": 128, "head_hidden": 64}"#).unwrap();
        assert_eq!(old.conv_channels(), EstimatorConfig::PAPER_CONV_CHANNELS);
    }

    /// `Default` is what the flags default to (the dataset given as collect's default).
    #[test]
    fn the_defaults_are_the_flags_defaults() {
        crate::flag_values::assert_default_is_the_flags::<TrainConfig>(&[
            "--dataset",
            "data/estimator",
        ]);
        assert_eq!(
            TrainConfig::default().sizes,
            paper_sizes(),
            "--sizes defaults to the paper's"
        );
    }
}
