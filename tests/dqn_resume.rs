//! DQN training checkpoints: a run stopped at one and resumed learns exactly what the run that
//! never stopped learns (weights, episodes, validation scores and kept checkpoints, bit for
//! bit), and a resume with other settings is refused. Its own test binary: burn's seeded
//! generator is process-wide (see `tests/dqn.rs`).

use burn::prelude::Device;
use cartpole::control::checkpoint::ValidationConfig;
use cartpole::control::dqn::{DqnConfig, DqnOutcome, train_dqn};
use cartpole::control::dqn_checkpoint::RunFiles;
use cartpole::control::policy::GreedyPolicy;
use cartpole::eval::validation::Validator;
use cartpole::perception::closed_loop::Observer;

const PROBES: [[f64; 4]; 3] = [[0.0; 4], [0.1, -0.3, 0.05, 0.4], [-1.2, 0.8, -0.15, -1.0]];

fn q_values(net: &cartpole::control::qnet::QNet) -> Vec<Vec<f32>> {
    let p = GreedyPolicy::from_net(net);
    PROBES.iter().map(|x| p.q_values(x)).collect()
}

/// Episodes without their wall-clock speed.
fn played(out: &DqnOutcome) -> Vec<(usize, usize, u64, u64, u64)> {
    out.episodes
        .iter()
        .map(|e| {
            (
                e.total_steps,
                e.length,
                e.shaped_return.to_bits(),
                e.mean_loss.to_bits(),
                e.mean_q.to_bits(),
            )
        })
        .collect()
}

#[test]
fn a_resumed_run_is_the_run_that_never_stopped() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let validation = ValidationConfig {
        eval_every: 600,
        eval_episodes: 2,
        eval_seed: 1_000,
        eval_screen: 1,
        eval_keep: 2,
    };
    let cfg = DqnConfig {
        total_steps: 2_400,
        learning_starts: 200,
        buffer: 1_000,
        seed: 6,
        checkpoint_every: 500,
        validation: validation.clone(),
        ..DqnConfig::default()
    };
    let train = |run: &RunFiles, validator: &mut Validator, cfg: &DqnConfig| {
        train_dqn(
            cfg,
            Observer::TrueState,
            Some(validator),
            &device,
            false,
            Some(run),
        )
    };
    let fresh = || Validator::new(validation.clone(), Observer::TrueState);

    // Never stopped (it writes its checkpoints all the same).
    let mut va = fresh();
    let whole = RunFiles {
        dir: dir.path().join("a/checkpoint"),
        resume: false,
        stop_after: None,
    };
    let a = train(&whole, &mut va, &cfg).unwrap();
    assert!(a.finished);

    // Stopped after 1,100 steps (at the next episode end), then resumed by a new process's
    // worth of state: a new validator, nothing kept in memory.
    let mut vb = fresh();
    let mut part = RunFiles {
        dir: dir.path().join("b/checkpoint"),
        resume: false,
        stop_after: Some(1_100),
    };
    let first = train(&part, &mut vb, &cfg).unwrap();
    assert!(!first.finished);
    let stopped_at = first.episodes.last().unwrap().total_steps;
    assert!((1_100..2_400).contains(&stopped_at), "{stopped_at}");
    drop(vb);
    let mut vb = fresh();
    part.resume = true;
    part.stop_after = None;
    let b = train(&part, &mut vb, &cfg).unwrap();
    assert!(b.finished);
    eprintln!(
        "stopped at step {stopped_at}; {} episodes either way",
        b.episodes.len()
    );

    assert_eq!(q_values(&b.model), q_values(&a.model), "the same weights");
    assert_eq!(played(&b), played(&a), "the same episodes");
    let ((ha, ka), (hb, kb)) = (va.finish(), vb.finish());
    let scores = |h: &[cartpole::control::checkpoint::ValidationScore]| {
        h.iter()
            .map(|s| {
                (
                    s.step,
                    s.episodes,
                    s.success_rate.to_bits(),
                    s.mae_pct.map(f64::to_bits),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(scores(&hb), scores(&ha), "the same validations");
    assert_eq!(kb.len(), ka.len());
    for ((sa, na), (sb, nb)) in ka.iter().zip(&kb) {
        assert_eq!(sb.step, sa.step);
        assert_eq!(q_values(nb), q_values(na), "the same kept checkpoints");
    }

    // Resuming with another setting is refused, naming it.
    let other = DqnConfig {
        lr: 2e-4,
        ..cfg.clone()
    };
    let err = train(&part, &mut fresh(), &other)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("lr (was 0.0001, now 0.0002)"), "{err}");
}
