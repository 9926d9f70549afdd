//! DQN training with validation: the checkpoint kept is the one scored best. Its own test binary:
//! burn's seeded generator is process-wide (see `tests/dqn.rs`).

use burn::prelude::Device;
use cartpole::control::closed_loop::Observer;
use cartpole::control::dqn::train_dqn;
use cartpole::control::validation::{ValidationConfig, Validator};

#[test]
fn validation_keeps_the_checkpoint_it_scored_best() {
    let device = Device::flex();
    let validation = ValidationConfig {
        eval_every: 500,
        eval_episodes: 3,
        eval_seed: 1_000,
        eval_screen: 1,
    };
    let cfg = cartpole::control::dqn::DqnConfig {
        total_steps: 2000,
        learning_starts: 200,
        seed: 5,
        validation: validation.clone(),
        ..cartpole::cli::reproduce::default_dqn()
    };
    let validator = Validator::new(validation.clone(), Observer::TrueState);
    let out = train_dqn(
        &cfg,
        Observer::TrueState,
        Some(validator),
        &device,
        None,
        false,
    )
    .unwrap();
    let steps: Vec<usize> = out.validation.iter().map(|v| v.step).collect();
    assert_eq!(steps, vec![500, 1000, 1500, 2000]);
    let (best, net) = out.best.expect("validation ran");
    assert_eq!(best.episodes, 3, "the best was played to the end");
    assert!(
        out.validation
            .iter()
            .all(|v| v.episodes == 1 || v.episodes == 3)
    );
    assert!(
        out.validation.iter().all(|v| !v.better_than(&best)),
        "nothing scored better than the kept checkpoint"
    );
    // The kept weights are the ones scored: validating them again gives the same score.
    let mut again = Validator::new(validation, Observer::TrueState);
    let (score, _) = again.evaluate(best.step, &net);
    assert_eq!(score.mae_pct, best.mae_pct);
    assert_eq!(score.success_rate, best.success_rate);
    assert!(out.validation_seconds > 0.0 && out.validation_seconds < out.seconds);
}
