//! Training runs end to end on tiny data: the estimator (with resume) and a DQN agent, saved
//! and loaded back; bad model files give errors that name the file.

use std::path::Path;

use burn::prelude::Device;
use cartpole::control::closed_loop::Observer;
use cartpole::control::dqn::train_dqn;
use cartpole::control::policy::{GreedyPolicy, save_agent};
use cartpole::estimator::Binning;
use cartpole::estimator::bundle::load_estimator;
use cartpole::estimator::collect::{CollectConfig, collect};
use cartpole::estimator::train::{TrainConfig, train};
use cartpole::eval::report::evaluate_agent;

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
    collect(&cfg, false).unwrap().save(dir).unwrap();
}

fn train_config(dataset: &Path, run: &Path, max_windows: usize) -> TrainConfig {
    TrainConfig {
        dataset: dataset.to_path_buf(),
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
        quiet: true,
    }
}

#[test]
fn estimator_trains_checkpoints_resumes_and_reloads() {
    let dir = tempfile::tempdir().unwrap();
    let (ds, run) = (dir.path().join("ds"), dir.path().join("run"));
    tiny_dataset(&ds);
    let device = Device::flex();
    let first = train(&train_config(&ds, &run, 128), &device).unwrap();
    assert_eq!(first.history.len(), 2);
    assert!(first.history.iter().all(|p| p.val_loss.is_finite()));
    let mut cfg = train_config(&ds, &run, 256);
    cfg.resume = true;
    let second = train(&cfg, &device).unwrap();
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
fn broken_model_files_are_reported_not_panicked_on() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let model_dir = dir.path().join("m");
    let model = cartpole::estimator::model::EstimatorConfig::new().init(&device);
    cartpole::estimator::bundle::save_estimator(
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
fn dqn_learns_saves_and_evaluates_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let cfg = cartpole::control::dqn::DqnConfig {
        total_steps: 1500,
        learning_starts: 200,
        seed: 4,
        ..cartpole::cli::reproduce::default_dqn()
    };
    let a = train_dqn(
        &cfg,
        Observer::TrueState,
        &device,
        Some(&dir.path().join("ep.csv")),
        false,
    )
    .unwrap();
    let b = train_dqn(&cfg, Observer::TrueState, &device, None, false).unwrap();
    assert_eq!(
        a.episodes.len(),
        b.episodes.len(),
        "same seed, same training"
    );
    assert!(a.episodes.iter().all(|e| e.mean_loss.is_finite()));
    let csv = std::fs::read_to_string(dir.path().join("ep.csv")).unwrap();
    assert_eq!(csv.lines().count(), a.episodes.len() + 1);
    save_agent(&a.model, &dir.path().join("agent")).unwrap();
    let policy = GreedyPolicy::load(&dir.path().join("agent")).unwrap();
    assert_eq!(
        policy.q_values(&[0.0; 4]),
        GreedyPolicy::from_net(&a.model).q_values(&[0.0; 4])
    );
    let (r1, t1) = evaluate_agent(&policy, Observer::TrueState, 7, 3);
    let (r2, t2) = evaluate_agent(&policy, Observer::TrueState, 7, 3);
    assert_eq!(
        t1.iter().map(|t| t.states.clone()).collect::<Vec<_>>(),
        t2.iter().map(|t| t.states.clone()).collect::<Vec<_>>()
    );
    assert_eq!(r1.mae_pct, r2.mae_pct);
}
