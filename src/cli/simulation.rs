//! `cartpole rollout` and `cartpole render`: the simulator and renderer for scripts.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use serde::Serialize;

use crate::sim::{Action, MAX_EPISODE_STEPS, Renderer, State, dynamics};

/// Parses `X,XD,TH,THD`.
pub fn parse_state(s: &str) -> Result<State, String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|p| p.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("state must be X,X_DOT,THETA,THETA_DOT: {e}"))?;
    let arr: [f64; 4] = v
        .try_into()
        .map_err(|v: Vec<f64>| format!("state needs 4 numbers, got {}", v.len()))?;
    let state = State::from_array(arr);
    if !state.is_finite() {
        return Err(format!("state must be finite, got {s:?}"));
    }
    Ok(state)
}

/// Parses `0,1,1,...`.
pub fn parse_actions(s: &str) -> Result<Vec<Action>, String> {
    if s.trim().is_empty() {
        return Ok(Vec::new());
    }
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<u8>()
                .ok()
                .and_then(Action::from_index)
                .ok_or_else(|| format!("action {p:?} is not 0 (push left) or 1 (push right)"))
        })
        .collect()
}

#[derive(Args, Debug)]
pub struct RolloutArgs {
    /// Initial state X,X_DOT,THETA,THETA_DOT (SI units).
    #[arg(long, value_parser = parse_state, allow_hyphen_values = true)]
    pub state: State,
    /// Actions to apply, comma separated (0 = push left, 1 = push right).
    #[arg(long, value_parser = parse_actions)]
    pub actions: std::vec::Vec<Action>,
    /// Keep stepping after termination or truncation (gymnasium then rewards 0).
    #[arg(long)]
    pub ignore_termination: bool,
}

#[derive(Serialize)]
struct StepLine {
    step: u64,
    state: [f64; 4],
    reward: f64,
    terminated: bool,
    truncated: bool,
}

pub fn rollout(args: &RolloutArgs) -> Result<()> {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut s = args.state;
    let mut terminated_before = false;
    for (k, &a) in args.actions.iter().enumerate() {
        s = dynamics::step(s, a);
        let step = k as u64 + 1;
        let terminated = s.is_terminal();
        let truncated = !terminated && step >= MAX_EPISODE_STEPS as u64;
        let line = StepLine {
            step,
            state: s.to_array(),
            reward: if terminated_before { 0.0 } else { 1.0 },
            terminated,
            truncated,
        };
        serde_json::to_writer(&mut out, &line)?;
        out.write_all(b"\n")?;
        terminated_before |= terminated;
        if (terminated || truncated) && !args.ignore_termination {
            break;
        }
    }
    out.flush()?;
    Ok(())
}

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// State to draw X,X_DOT,THETA,THETA_DOT (only x and theta show).
    #[arg(long, value_parser = parse_state, allow_hyphen_values = true)]
    pub state: State,
    #[arg(long, default_value_t = 600)]
    pub width: usize,
    #[arg(long, default_value_t = 400)]
    pub height: usize,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Through this camera (TOML: pose, background, light, blur, noise, JPEG; docs/cameras.md).
    #[arg(long)]
    pub camera: Option<PathBuf>,
    /// Seed of the camera's sensor noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn render(args: &RenderArgs) -> Result<()> {
    use rand::SeedableRng;
    let mut r = Renderer::new(args.width, args.height)?;
    let camera = args
        .camera
        .as_deref()
        .map(crate::sim::CameraModel::load)
        .transpose()?;
    if let Some(c) = &camera {
        c.configure(&mut r);
    }
    let mut img = r.render(&args.state);
    if let Some(c) = &camera {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
        c.develop(&mut img.data, img.width, img.height, &mut rng);
    }
    img.save_png(&args.out)
        .with_context(|| format!("rendering {:?}", args.state))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_states_and_actions() {
        assert_eq!(
            parse_state("1,-2,0.5,3e-1").unwrap(),
            State::new(1.0, -2.0, 0.5, 0.3)
        );
        assert!(parse_state("1,2,3").is_err());
        assert!(parse_state("1,2,3,nan").is_err());
        assert_eq!(
            parse_actions("0,1").unwrap(),
            vec![Action::PushLeft, Action::PushRight]
        );
        assert!(parse_actions("0,2").is_err());
    }
}
