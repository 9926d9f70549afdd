//! Training runs end to end on tiny data: the estimator (with resume), saved
//! and loaded back; bad model files give errors that name the file.

use std::path::Path;

use burn::prelude::Device;
use cartpole::control::policy::save_agent;
use cartpole::estimator::Binning;
use cartpole::estimator::collect::{CollectConfig, collect};
use cartpole::estimator::model_dir::load_estimator;
use cartpole::estimator::train::{Backprop, EvalPoint, TrainConfig, train};
use cartpole::eval::training_plots::plot_estimator_history;

fn tiny_dataset(dir: &Path) {
    let cfg = CollectConfig {
        samples: 400,
        seed: 9,
        binning: Binning {
            cap: 30,
            ..Binning::default()
        },
        ..CollectConfig::default()
    };
    collect(&cfg, None, false).unwrap().save(dir).unwrap();
}

fn train_config(dataset: &Path, run: &Path, max_windows: usize) -> TrainConfig {
    TrainConfig {
        dataset: dataset.to_path_buf(),
        extra_dataset: Vec::new(),
        sizes: cartpole::estimator::train::paper_sizes(),
        run_dir: run.to_path_buf(),
        epochs: 1,
        max_windows,
        max_minutes: 0.0,
        batch: 16,
        lr: 1e-3,
        lr_final_fraction: 0.02,
        val_fraction: 0.2,
        eval_every: 64,
        val_windows: 40,
        patience: 10,
        seed: 1,
        resume: false,
        init_from: None,
        target: None,
        shards: 1,
        backprop: Backprop::Host,
        quiet: true,
    }
}

#[test]
fn estimator_trains_checkpoints_resumes_and_reloads() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, run) = (dir.path().join("ds"), dir.path().join("run"));
    tiny_dataset(&ds);
    let device = Device::flex();
    // The CLI's callback: the loss plot redrawn after each evaluation.
    let mut plot = |h: &[EvalPoint]| plot_estimator_history(&run.join("loss.png"), h);
    let first = train(&train_config(&ds, &run, 128), &device, &mut plot).unwrap();
    assert_eq!(first.history.len(), 2);
    assert!(first.history.iter().all(|p| p.val_loss.is_finite()));
    // The checkpoint is one directory, swapped in whole, with nothing half-written beside it.
    let ckpt: Vec<String> = std::fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(ckpt.len(), 3, "{ckpt:?}");
    assert!(
        std::fs::read_dir(&run).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .starts_with('.')),
        "a temporary file was left in the run directory"
    );
    let mut cfg = train_config(&ds, &run, 256);
    cfg.resume = true;
    let second = train(&cfg, &device, &mut |_| Ok(())).unwrap();
    assert_eq!(
        second.history.len(),
        4,
        "resumed at 128 windows, evaluated at 192 and 256"
    );
    assert_eq!(second.history[1].windows, 128);
    assert!(run.join("loss.png").exists());
    load_estimator(&second.model_path, &device).unwrap();
}

#[test]
fn a_second_stage_starts_from_the_given_weights() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, run) = (dir.path().join("ds"), dir.path().join("run"));
    tiny_dataset(&ds);
    let device = Device::flex();
    let first = train(&train_config(&ds, &run, 128), &device, &mut |_| Ok(())).unwrap();
    let best = first.best.unwrap();
    // At learning rate 0 Adam moves nothing: the second stage's first evaluation is the
    // first stage's best model on the same validation windows.
    let mut cfg = train_config(&ds, &dir.path().join("stage2"), 64);
    cfg.init_from = Some(first.model_path.clone());
    cfg.lr = 0.0;
    let second = train(&cfg, &device, &mut |_| Ok(())).unwrap();
    let got = second.history[0].val_loss;
    assert!(
        (got - best.val_loss).abs() <= 1e-6 * best.val_loss.max(1e-9),
        "stage 2 started at val loss {got}, stage 1's best was {}",
        best.val_loss
    );
    // `--resume` on a run with no checkpoint yet starts it from the given weights too.
    cfg.run_dir = dir.path().join("stage2_resumed");
    cfg.resume = true;
    let resumed = train(&cfg, &device, &mut |_| Ok(())).unwrap();
    assert_eq!(resumed.history[0].val_loss, got);
    cfg.resume = false;
    let err = {
        cfg.init_from = Some(dir.path().join("missing"));
        format!("{:#}", train(&cfg, &device, &mut |_| Ok(())).err().unwrap())
    };
    assert!(err.contains("not found"), "{err}");
}

#[test]
fn broken_model_files_are_reported_not_panicked_on() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let model_dir = dir.path().join("m");
    let model = cartpole::estimator::model::EstimatorConfig::new().init(&device);
    cartpole::estimator::model_dir::save_estimator(
        &model,
        &cartpole::estimator::model::EstimatorConfig::new(),
        &model_dir,
    )
    .unwrap();
    load_estimator(&model_dir, &device).unwrap();
    let weights = model_dir.join("model.bpk");
    let bytes = std::fs::read(&weights).unwrap();

    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let err = format!("{:#}", load_estimator(&model_dir, &device).unwrap_err());
    assert!(
        err.contains("model.bpk") && err.contains("not a valid estimator"),
        "{err}"
    );

    std::fs::write(&weights, b"garbage").unwrap();
    assert!(load_estimator(&model_dir, &device).is_err());

    // A DQN agent's weights in an estimator directory: the wrong architecture.
    let agent_dir = dir.path().join("agent");
    save_agent(
        &cartpole::control::qnet::QNetConfig::new().init(&device),
        &agent_dir,
    )
    .unwrap();
    std::fs::copy(agent_dir.join("model.bpk"), &weights).unwrap();
    assert!(load_estimator(&model_dir, &device).is_err());

    std::fs::remove_file(&weights).unwrap();
    let err = format!("{:#}", load_estimator(&model_dir, &device).unwrap_err());
    assert!(err.contains("not found"), "{err}");

    std::fs::write(model_dir.join("model_config.json"), "{ not json").unwrap();
    std::fs::write(&weights, &bytes).unwrap();
    let err = format!("{:#}", load_estimator(&model_dir, &device).unwrap_err());
    assert!(err.contains("model_config.json"), "{err}");
}

#[test]
fn two_shards_train_as_one_batch_does() {
    let dir = tempfile::tempdir().unwrap();
    let ds = dir.path().join("ds");
    tiny_dataset(&ds);
    let device = Device::flex();
    let run = |name: &str, shards: usize| {
        let mut cfg = train_config(&ds, &dir.path().join(name), 128);
        cfg.shards = shards;
        train(&cfg, &device, &mut |_| Ok(())).unwrap().history
    };
    let (one, two) = (run("one", 1), run("two", 2));
    assert_eq!(one.len(), two.len());
    // The same batches in the same order and the same gradients up to float rounding
    // (`estimator::shards`' unit test checks them to 1e-4). Not the same weights after a step:
    // Adam's first updates are lr x the sign of each gradient element, rounding flips the sign
    // of elements near zero, and burn's own threads already round differently from run to run
    // (two runs with one shard: 0.0453 and 0.0429 after 64 windows here). So: the same windows,
    // and losses within that spread.
    for (a, b) in one.iter().zip(&two) {
        assert_eq!(a.windows, b.windows);
        let rel = (a.val_loss - b.val_loss).abs() / a.val_loss;
        assert!(
            rel < 0.15,
            "at {} windows: {} vs {}",
            a.windows,
            a.val_loss,
            b.val_loss
        );
    }
}
