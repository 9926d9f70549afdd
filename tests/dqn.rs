//! DQN end to end on the true state: trains, saves, loads, and is reproducible from its seed.
//! Its own test binary: burn's seeded generator is process-wide, so another test initialising a
//! model concurrently would change these weights.

use burn::prelude::Device;
use cartpole::control::dqn::train_dqn;
use cartpole::control::policy::{GreedyPolicy, save_agent};
use cartpole::eval::report::evaluate_agent;
use cartpole::eval::training_plots::write_episodes_csv;
use cartpole::perception::closed_loop::Observer;

#[test]
fn dqn_learns_saves_and_evaluates_deterministically() {
    let dir = tempfile::tempdir().unwrap();
    let device = Device::flex();
    let cfg = cartpole::control::dqn::DqnConfig {
        total_steps: 1500,
        learning_starts: 200,
        seed: 4,
        ..cartpole::control::dqn::DqnConfig::default()
    };
    let a = train_dqn(&cfg, Observer::TrueState, None, &device, false, None).unwrap();
    write_episodes_csv(&dir.path().join("ep.csv"), &a.episodes).unwrap();
    let b = train_dqn(&cfg, Observer::TrueState, None, &device, false, None).unwrap();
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
    // A second stage starts from the saved weights: before learning starts they are unchanged.
    let stage2 = cartpole::control::dqn::DqnConfig {
        total_steps: 50,
        learning_starts: 1_000,
        init_from: Some(dir.path().join("agent")),
        ..cfg.clone()
    };
    let resumed = train_dqn(&stage2, Observer::TrueState, None, &device, false, None).unwrap();
    assert_eq!(
        GreedyPolicy::from_net(&resumed.model).q_values(&[0.1, -0.2, 0.03, 0.4]),
        policy.q_values(&[0.1, -0.2, 0.03, 0.4])
    );
    let (r1, t1) = evaluate_agent(&policy, Observer::TrueState, 7, 3);
    let (r2, t2) = evaluate_agent(&policy, Observer::TrueState, 7, 3);
    assert_eq!(
        t1.iter().map(|t| t.states.clone()).collect::<Vec<_>>(),
        t2.iter().map(|t| t.states.clone()).collect::<Vec<_>>()
    );
    assert_eq!(r1.mae_pct, r2.mae_pct);
}
