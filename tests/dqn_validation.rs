//! DQN training with validation: the checkpoints kept are the ones scored best. Its own test binary:
//! burn's seeded generator is process-wide (see `tests/dqn.rs`).

use burn::prelude::Device;
use cartpole::control::checkpoint::{Checkpoints, ValidationConfig};
use cartpole::control::dqn::train_dqn;
use cartpole::eval::validation::Validator;
use cartpole::perception::closed_loop::Observer;

#[test]
fn validation_keeps_the_checkpoints_it_scored_best() {
    let device = Device::flex();
    let validation = ValidationConfig {
        eval_every: 500,
        eval_episodes: 3,
        eval_seed: 1_000,
        eval_screen: 1,
        eval_keep: 2,
    };
    let cfg = cartpole::control::dqn::DqnConfig {
        total_steps: 2000,
        learning_starts: 200,
        seed: 5,
        validation: validation.clone(),
        ..cartpole::control::dqn::DqnConfig::default()
    };
    let mut validator = Validator::new(validation.clone(), Observer::TrueState);
    let out = train_dqn(
        &cfg,
        Observer::TrueState,
        Some(&mut validator),
        &device,
        false,
        None,
    )
    .unwrap();
    let (history, best_kept) = validator.finish();
    let steps: Vec<usize> = history.iter().map(|v| v.step).collect();
    assert_eq!(steps, vec![500, 1000, 1500, 2000]);
    assert!(history.iter().all(|v| v.episodes == 1 || v.episodes == 3));
    // Only checkpoints played to the end compete; two of them are kept, best first.
    let played: Vec<_> = history.iter().filter(|v| v.episodes == 3).collect();
    assert!(
        played.len() >= 2,
        "this seed plays two checkpoints to the end"
    );
    assert_eq!(best_kept.len(), 2);
    let (best, _) = &best_kept[0];
    assert!(
        history.iter().all(|v| !v.better_than(best)),
        "nothing scored better than the kept checkpoint"
    );
    let (second, _) = &best_kept[1];
    assert!(!second.better_than(best));
    assert!(
        played
            .iter()
            .filter(|v| v.step != best.step && v.step != second.step)
            .all(|v| !v.better_than(second)),
        "the runner-up is the best of the rest"
    );
    // The kept weights are the ones scored: validating them again gives the same scores.
    for (kept, net) in &best_kept {
        let mut again = Validator::new(validation.clone(), Observer::TrueState);
        let (score, _) = again.judge(kept.step, net);
        assert_eq!(score.mae_pct, kept.mae_pct);
        assert_eq!(score.success_rate, kept.success_rate);
    }
    assert!(out.validation_seconds > 0.0 && out.validation_seconds < out.seconds);
}
