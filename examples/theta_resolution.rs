//! How finely a frame shows the pole angle near upright: sweeps theta over +-20 mrad in 0.05 mrad
//! steps at 50 cart positions and counts how often the 64x64 frame changes at all.
//!
//! gymnasium's renderer truncates every polygon vertex to whole pixels of its 600x400 canvas, and
//! the pole's top corners sit 120 px from the axle, so the frame only changes every few mrad of
//! theta whichever way it is made (rendered at 64x64 or resized from 600x400). No single frame
//! resolves theta below that step; the estimator's model card has the figures.
//!
//! `cargo run --release --example theta_resolution`

use cartpole::estimator::model::STATE_RANGES;
use cartpole::sim::State;
use cartpole::sim::camera::{FrameMaker, RenderPath};
use cartpole::vision::FRAME_BYTES;

fn main() {
    let (steps, step) = (800, 0.05e-3);
    println!(
        "{:>14} {:>10} {:>14} {:>16}",
        "frames", "changes", "mean plateau", "% of theta range"
    );
    for path in [RenderPath::Direct64, RenderPath::Resize600x400] {
        let mut frames = FrameMaker::new(path);
        let (mut previous, mut current) = (vec![0u8; FRAME_BYTES], vec![0u8; FRAME_BYTES]);
        let (mut changes, mut compared) = (0usize, 0usize);
        for position in 0..50 {
            // Off the pixel grid on purpose: 8 mm apart plus a fraction.
            let x = -0.2 + 0.008 * position as f64 + 1.23e-4;
            for i in 0..=steps {
                let theta = -0.02 + step * i as f64;
                frames.make_into(&State::new(x, 0.0, theta, 0.0), &mut current);
                if i > 0 {
                    compared += 1;
                    changes += usize::from(current != previous);
                }
                std::mem::swap(&mut previous, &mut current);
            }
        }
        let plateau = step * compared as f64 / changes.max(1) as f64;
        println!(
            "{:>14} {changes:>10} {:>11.2} mrad {:>16.2}",
            path.name(),
            plateau * 1e3,
            100.0 * plateau / STATE_RANGES[2]
        );
    }
}
