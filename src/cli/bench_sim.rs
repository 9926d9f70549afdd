//! `cartpole bench sim`: frames per second of each way to a 64x64 training frame.

use std::time::Instant;

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::sim::camera::{FrameMaker, RenderPath};
use crate::sim::{Renderer, State};
use crate::vision::{FRAME_BYTES, Preprocessor};

fn random_states(n: usize) -> Vec<State> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    (0..n)
        .map(|_| {
            State::new(
                rng.random_range(-2.4..2.4),
                0.0,
                rng.random_range(-0.25..0.25),
                0.0,
            )
        })
        .collect()
}

/// Frames per second of `work` over `states`, on one thread or on the rayon pool.
fn rate<W: Fn(&mut Worker, &State) + Sync>(states: &[State], parallel: bool, work: W) -> f64 {
    let t0 = Instant::now();
    if parallel {
        states
            .par_chunks(64)
            .for_each_init(Worker::new, |w, chunk| {
                chunk.iter().for_each(|s| work(w, s))
            });
    } else {
        let mut w = Worker::new();
        states.iter().for_each(|s| work(&mut w, s));
    }
    states.len() as f64 / t0.elapsed().as_secs_f64()
}

struct Worker {
    big: Renderer,
    pre: Preprocessor,
    /// Through a calibrated window of a camera rolled 1.5 deg (sampled upright first).
    rolled: Preprocessor,
    direct: FrameMaker,
    out: Vec<u8>,
    big_buf: Vec<u8>,
}

impl Worker {
    fn new() -> Self {
        Self {
            big: Renderer::new(600, 400).expect("valid"),
            pre: Preprocessor::new(None),
            rolled: Preprocessor::new(None).with_window(Some(crate::vision::Window {
                x: 5.0,
                y: 12.0,
                width: 590.0,
                height: 380.0,
                roll_deg: 1.5,
            })),
            direct: FrameMaker::new(RenderPath::Direct64),
            out: vec![0; FRAME_BYTES],
            big_buf: vec![0; 600 * 400 * 3],
        }
    }
}

pub fn run(frames: usize) -> Result<()> {
    let states = random_states(frames);
    let threads = rayon::current_num_threads();
    type Job = fn(&mut Worker, &State);
    let jobs: [(&str, Job); 4] = [
        ("render 600x400", |w, s| {
            w.big.render_into(s, &mut w.big_buf);
            std::hint::black_box(&w.big_buf);
        }),
        ("render 600x400 + area resize to 64x64", |w, s| {
            let img = w.big.render(s);
            let f = w.pre.to_frame64(&img).expect("valid frame");
            std::hint::black_box(f);
        }),
        ("render 600x400 + rolled window to 64x64", |w, s| {
            let img = w.big.render(s);
            let f = w.rolled.to_frame64(&img).expect("valid frame");
            std::hint::black_box(f);
        }),
        ("render 64x64 directly", |w, s| {
            w.direct.make_into(s, &mut w.out);
            std::hint::black_box(&w.out);
        }),
    ];
    println!(
        "{:<40} {:>14} {:>14}",
        "path",
        "1 thread f/s",
        format!("{threads} threads f/s")
    );
    for (name, job) in jobs {
        let one = rate(&states, false, job);
        let all = rate(&states, true, job);
        println!("{name:<40} {one:>14.0} {all:>14.0}");
    }
    // How close the fast path is to what the camera pipeline computes.
    let mut w = Worker::new();
    let (mut sum, mut max_px) = (0f64, 0u8);
    let sample = &states[..states.len().min(500)];
    for s in sample {
        let resized = w.pre.to_frame64(&w.big.render(s)).expect("valid frame");
        w.direct.make_into(s, &mut w.out);
        for (a, b) in resized.iter().zip(&w.out) {
            sum += (*a as f64 - *b as f64).abs();
            max_px = max_px.max(a.abs_diff(*b));
        }
    }
    let mae = sum / (sample.len() * FRAME_BYTES) as f64;
    println!(
        "direct 64x64 vs 600x400 + area resize over {} states: mean |diff| {mae:.3}/255 per channel, max {max_px}/255",
        sample.len()
    );
    Ok(())
}
