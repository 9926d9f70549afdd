//! The paper's state-space balancing: the target state of every window falls in one of
//! `bins^4` cells over fixed ranges, and each cell takes at most `cap` windows.

use serde::{Deserialize, Serialize};

use crate::sim::State;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Binning {
    /// Lower edge per state dimension `[x, x_dot, theta, theta_dot]`.
    pub lo: [f64; 4],
    /// Upper edge per state dimension.
    pub hi: [f64; 4],
    /// Bins per dimension.
    pub bins: usize,
    /// Most windows a cell accepts.
    pub cap: usize,
}

impl Default for Binning {
    /// The paper's: 5 bins over [-2.4, 2.4], [-3, 3], [-0.209, 0.209], [-3, 3], 4,000 per bin.
    fn default() -> Self {
        Self {
            lo: [-2.4, -3.0, -0.209, -3.0],
            hi: [2.4, 3.0, 0.209, 3.0],
            bins: 5,
            cap: 4000,
        }
    }
}

impl Binning {
    pub fn cells(&self) -> usize {
        self.bins.pow(4)
    }

    /// The bin of one component; values outside the range fall in the edge bins.
    pub fn bin_1d(&self, dim: usize, v: f64) -> usize {
        let t = (v - self.lo[dim]) / (self.hi[dim] - self.lo[dim]);
        ((t * self.bins as f64).floor().max(0.0) as usize).min(self.bins - 1)
    }

    /// The cell of a state, row-major over `[x, x_dot, theta, theta_dot]`.
    pub fn cell(&self, s: &State) -> usize {
        s.to_array()
            .iter()
            .enumerate()
            .fold(0, |acc, (d, &v)| acc * self.bins + self.bin_1d(d, v))
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.bins >= 1, "bins must be at least 1");
        anyhow::ensure!(self.cap >= 1, "the per-bin cap must be at least 1");
        for d in 0..4 {
            anyhow::ensure!(
                self.lo[d].is_finite() && self.hi[d].is_finite() && self.lo[d] < self.hi[d],
                "bin range {d} must be finite with lo < hi, got [{}, {}]",
                self.lo[d],
                self.hi[d]
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_cover_and_clamp() {
        let b = Binning::default();
        assert_eq!(b.cells(), 625);
        assert_eq!(b.bin_1d(0, -2.4), 0);
        assert_eq!(b.bin_1d(0, -100.0), 0);
        assert_eq!(b.bin_1d(0, 2.4), 4);
        assert_eq!(b.bin_1d(0, 0.0), 2);
        assert_eq!(
            b.cell(&State::new(0.0, 0.0, 0.0, 0.0)),
            2 * 125 + 2 * 25 + 2 * 5 + 2
        );
        assert_eq!(b.cell(&State::new(9.0, 9.0, 9.0, 9.0)), 624);
    }
}
