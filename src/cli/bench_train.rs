//! `cartpole bench train-step`: where a training step of the estimator spends its time on this
//! machine: the whole step (forward, MSE, backward, Adam) through burn's autodiff, with burn's
//! `Conv2d` and with the im2col convolution, sharded, and with the host backward pass that
//! `train-estimator` uses by default; then each block's forward + backward in burn.

use std::time::Instant;

use anyhow::Result;
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::relu;

use crate::estimator::batch::{Batch, HostBatch};
use crate::estimator::conv::conv3x3_s2_nhwc;
use crate::estimator::host::backprop::HostBackprop;
use crate::estimator::model::{ConvImpl, EstimatorConfig};
use crate::estimator::shards::{self, ShardPools};

#[derive(clap::Args, Debug)]
pub struct BenchTrainArgs {
    /// Windows (of 4 frames) per batch.
    #[arg(long, default_value_t = 32)]
    pub batch: usize,
    /// Timed repetitions of each measurement (after 3 untimed).
    #[arg(long, default_value_t = 20)]
    pub repeats: usize,
    /// Time only this convolution (default: both).
    #[arg(long, value_enum)]
    pub conv: Option<ConvImpl>,
    /// Shards of a batch, each on its own thread, the gradients summed, as `train-estimator
    /// --shards` splits it: timed for the host backward pass (beside 1 shard) and for burn's
    /// autodiff (each shard with a one-thread pool and its own copy of the parameters; 1: skip).
    #[arg(long, default_value_t = 2)]
    pub shards: usize,
    /// Skip the per-block table.
    #[arg(long)]
    pub no_blocks: bool,
    /// Also write the figures as JSON (`windows_per_s`: the whole step as `train-estimator`
    /// runs it by default: the host backward pass in `--shards` shards).
    #[arg(long, value_name = "FILE")]
    pub json: Option<std::path::PathBuf>,
}

/// One convolution's figures in `--json`.
#[derive(serde::Serialize)]
struct StepFigures {
    conv: ConvImpl,
    step_ms: f64,
    windows_per_s: f64,
    forward_ms: f64,
}

/// A named block of work to time.
type Block<'a> = (&'static str, Box<dyn Fn() + 'a>);

/// Median seconds of `f` over `repeats` runs, after three warm-up runs.
fn median_s(repeats: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    let mut t: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

pub fn run(args: &BenchTrainArgs) -> Result<()> {
    anyhow::ensure!(args.batch > 0, "--batch must be positive");
    let dev = Device::flex().autodiff();
    dev.seed(0);
    let model = EstimatorConfig::new().init(&dev);
    let (b, n) = (args.batch, args.batch * 4);
    let frames: Tensor<5> = Tensor::random([b, 4, 3, 64, 64], Distribution::Default, &dev);
    let actions: Tensor<2> = Tensor::random([b, 4], Distribution::Default, &dev);
    let targets: Tensor<2> = Tensor::random([b, 4], Distribution::Default, &dev);
    let r = args.repeats;
    println!(
        "estimator training step, batch {b} windows ({n} frames), {} threads, median of {r}",
        rayon::current_num_threads()
    );
    println!("{:<48} {:>10} {:>12}", "", "ms", "windows/s");

    let mut figures = Vec::new();
    let convs = match args.conv {
        Some(c) => vec![c],
        None => vec![ConvImpl::Burn, ConvImpl::Im2col],
    };
    for conv in convs {
        let mut m = model.clone();
        let mut optim = AdamConfig::new().init();
        let step = median_s(r, || {
            let pred = m.forward_with(frames.clone(), actions.clone(), conv);
            let loss = (pred - targets.clone()).powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            m = optim.step(1e-4, m.clone(), grads);
        });
        println!(
            "{:<48} {:>10.1} {:>12.0}",
            format!("whole step ({conv:?} conv)"),
            step * 1e3,
            b as f64 / step
        );
        let fwd = median_s(r, || {
            let v = model.valid();
            let f = frames.clone().inner();
            std::hint::black_box(v.forward_with(f, actions.clone().inner(), conv).into_data());
        });
        println!(
            "{:<48} {:>10.1} {:>12.0}",
            format!("  forward only, no autodiff ({conv:?} conv)"),
            fwd * 1e3,
            b as f64 / fwd
        );
        figures.push(StepFigures {
            conv,
            step_ms: step * 1e3,
            windows_per_s: b as f64 / step,
            forward_ms: fwd * 1e3,
        });
    }
    let sharded = if args.shards > 1 {
        let k = args.shards;
        anyhow::ensure!(b.is_multiple_of(k), "--batch must divide into --shards");
        let pools = ShardPools::new(k)?;
        let whole = Batch {
            frames: frames.clone(),
            actions: actions.clone(),
            targets: targets.clone(),
            weights: None,
        };
        let (parts, count) = (shards::split(&whole, k), shards::batch_count(&whole));
        let mut m = model.clone();
        let mut optim = AdamConfig::new().init();
        let step = median_s(r, || {
            let (grads, _) = shards::sharded_grads(&m, &parts, &pools, &dev, |m, s| {
                let pred = m.forward_with(s.frames.clone(), s.actions.clone(), ConvImpl::Im2col);
                shards::shard_loss(pred, s, count)
            });
            m = optim.step(1e-4, m.clone(), grads);
        });
        println!(
            "{:<48} {:>10.1} {:>12.0}",
            format!("whole step, {k} shards on {k} threads (Im2col conv)"),
            step * 1e3,
            b as f64 / step
        );
        Some(serde_json::json!({
            "shards": k,
            "step_ms": step * 1e3,
            "windows_per_s": b as f64 / step,
        }))
    } else {
        None
    };
    // The default: the host backward pass (`estimator::host::backprop`), in one shard and in
    // `--shards`, with and without burn's Adam step (which also lays the weights out again).
    let host_batch = HostBatch {
        len: b,
        frames: frames.clone().into_data().try_to_vec::<f32>().expect("f32"),
        actions: actions
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32"),
        targets: targets
            .clone()
            .into_data()
            .try_to_vec::<f32>()
            .expect("f32"),
        track_calibrated: vec![true; b],
    };
    let mut host = Vec::new();
    let mut shard_counts = vec![1, args.shards.max(1)];
    shard_counts.dedup();
    for k in shard_counts {
        anyhow::ensure!(b.is_multiple_of(k), "--batch must divide into --shards");
        let inner = Device::flex();
        let mut m = model.clone();
        let mut optim = AdamConfig::new().init();
        let mut backprop = HostBackprop::new(&m, k);
        let step = median_s(r, || {
            let (_, grads) = backprop.loss_and_grads(&m, &host_batch, &inner);
            m = optim.step(1e-4, m.clone(), grads);
        });
        let grads_only = median_s(r, || {
            std::hint::black_box(backprop.loss_and_grads(&m, &host_batch, &inner));
        });
        println!(
            "{:<48} {:>10.1} {:>12.0}",
            format!("whole step, host backprop, {k} shard(s)"),
            step * 1e3,
            b as f64 / step
        );
        println!(
            "{:<48} {:>10.1} {:>12.0}",
            "  loss and gradients only",
            grads_only * 1e3,
            b as f64 / grads_only
        );
        host.push(serde_json::json!({
            "shards": k,
            "step_ms": step * 1e3,
            "windows_per_s": b as f64 / step,
            "gradients_ms": grads_only * 1e3,
        }));
    }
    if let Some(path) = &args.json {
        let json = serde_json::json!({
            "batch": b,
            "threads": rayon::current_num_threads(),
            "windows_per_s": host.last().map(|v| v["windows_per_s"].clone()),
            "default": "host backprop, --shards shards",
            "host_backprop": host,
            "default_conv": ConvImpl::default(),
            "steps": figures,
            "sharded": sharded,
        });
        crate::atomic_file::write(path, serde_json::to_string_pretty(&json)? + "\n")?;
    }

    if args.no_blocks {
        return Ok(());
    }
    // Each block alone, forward + backward of a sum, on inputs of its training shape. As in
    // training, the frames need no gradient and conv2's input does.
    let (conv1, conv2, fc) = model.layers();
    let grad_of = |y: Tensor<2>| std::hint::black_box(y.sum().backward());
    let x1: Tensor<4> = Tensor::random([n, 3, 64, 64], Distribution::Default, &dev);
    let x1h = x1.clone().permute([0, 2, 3, 1]);
    let x2: Tensor<4> = Tensor::random([n, 16, 32, 32], Distribution::Default, &dev).require_grad();
    let x2h = x2.clone().permute([0, 2, 3, 1]).detach().require_grad();
    let xf: Tensor<2> = Tensor::random([n, 8192], Distribution::Default, &dev).require_grad();
    let rows: [Block; 5] = [
        (
            "conv1 3->16, Conv2d",
            Box::new(|| {
                grad_of(relu(conv1.forward(x1.clone())).flatten(1, 3));
            }),
        ),
        (
            "conv1 3->16, im2col",
            Box::new(|| {
                grad_of(relu(conv3x3_s2_nhwc(conv1, x1h.clone())).flatten(1, 3));
            }),
        ),
        (
            "conv2 16->32, Conv2d",
            Box::new(|| {
                grad_of(relu(conv2.forward(x2.clone())).flatten(1, 3));
            }),
        ),
        (
            "conv2 16->32, im2col",
            Box::new(|| {
                grad_of(relu(conv3x3_s2_nhwc(conv2, x2h.clone())).flatten(1, 3));
            }),
        ),
        (
            "linear 8192->128",
            Box::new(|| {
                grad_of(relu(fc.forward(xf.clone())));
            }),
        ),
    ];
    println!("forward + backward of one block on {n} frames:");
    for (name, f) in rows {
        let t = median_s(r, f);
        println!("{:<48} {:>10.1}", format!("  {name}"), t * 1e3);
    }
    Ok(())
}
