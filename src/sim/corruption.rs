//! Degraded cameras for robustness measurements: frames dropped at random, and Gaussian pixel
//! noise (standard deviation in 8-bit levels, clamped to 0..=255).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

#[derive(clap::Args, Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize)]
pub struct CorruptionArgs {
    /// Share of frames dropped at random (0..1); a dropped frame breaks the estimator's window.
    #[arg(long, default_value_t = 0.0)]
    pub drop_frames: f64,
    /// Gaussian pixel noise, standard deviation in 8-bit levels (e.g. 10).
    #[arg(long, default_value_t = 0.0)]
    pub pixel_noise: f64,
}

impl CorruptionArgs {
    pub fn is_clean(&self) -> bool {
        self.drop_frames <= 0.0 && self.pixel_noise <= 0.0
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        if !(0.0..1.0).contains(&self.drop_frames) {
            anyhow::bail!("--drop-frames must be in [0, 1), got {}", self.drop_frames);
        }
        if !(self.pixel_noise >= 0.0 && self.pixel_noise.is_finite()) {
            anyhow::bail!("--pixel-noise must be >= 0, got {}", self.pixel_noise);
        }
        Ok(())
    }
}

pub struct FrameCorruption {
    args: CorruptionArgs,
    noise: Option<Normal<f64>>,
    rng: ChaCha8Rng,
}

impl FrameCorruption {
    pub fn new(args: CorruptionArgs, seed: u64) -> Self {
        Self {
            args,
            noise: (args.pixel_noise > 0.0)
                .then(|| Normal::new(0.0, args.pixel_noise).expect("sigma > 0")),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xC0_22),
        }
    }

    /// Corrupts `frame` in place; false when the frame is dropped.
    pub fn apply(&mut self, frame: &mut [u8]) -> bool {
        if self.args.drop_frames > 0.0 && self.rng.random_bool(self.args.drop_frames) {
            return false;
        }
        if let Some(n) = self.noise {
            for p in frame.iter_mut() {
                *p = (*p as f64 + n.sample(&mut self.rng))
                    .round()
                    .clamp(0.0, 255.0) as u8;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_the_asked_share_and_noise_has_the_asked_spread() {
        let mut c = FrameCorruption::new(
            CorruptionArgs {
                drop_frames: 0.1,
                pixel_noise: 10.0,
            },
            1,
        );
        let mut kept = 0;
        let mut sq = 0.0;
        for _ in 0..2000 {
            let mut f = vec![128u8; 300];
            if c.apply(&mut f) {
                kept += 1;
                sq += f.iter().map(|&v| (v as f64 - 128.0).powi(2)).sum::<f64>() / 300.0;
            }
        }
        let dropped = 1.0 - kept as f64 / 2000.0;
        assert!((dropped - 0.1).abs() < 0.03, "{dropped}");
        assert!(((sq / kept as f64).sqrt() - 10.0).abs() < 0.5);
    }
}
