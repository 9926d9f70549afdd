//! Uniform experience replay with a fixed capacity (oldest transitions overwritten).

use rand::Rng;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transition {
    pub obs: [f32; 4],
    pub action: u8,
    pub reward: f32,
    pub next_obs: [f32; 4],
    /// True termination only: a time-limit truncation is not terminal in the TD target.
    pub terminal: bool,
}

pub struct ReplayBuffer {
    items: Vec<Transition>,
    capacity: usize,
    next: usize,
}

/// A sampled batch laid out for tensors.
pub struct Batch {
    pub obs: Vec<f32>,
    pub actions: Vec<i64>,
    pub rewards: Vec<f32>,
    pub next_obs: Vec<f32>,
    /// 1.0 where the transition terminated.
    pub terminal: Vec<f32>,
}

impl ReplayBuffer {
    pub fn new(capacity: usize) -> Self {
        assert!(capacity > 0, "replay capacity must be positive");
        Self {
            items: Vec::with_capacity(capacity.min(1 << 20)),
            capacity,
            next: 0,
        }
    }

    /// The stored transitions (oldest overwritten first from `next`), `next`, the capacity.
    pub fn parts(&self) -> (&[Transition], usize, usize) {
        (&self.items, self.next, self.capacity)
    }

    /// A buffer as [`ReplayBuffer::parts`] described it.
    pub fn from_parts(
        items: Vec<Transition>,
        next: usize,
        capacity: usize,
    ) -> anyhow::Result<Self> {
        anyhow::ensure!(
            capacity > 0 && items.len() <= capacity && next < capacity,
            "a replay buffer of {} items, next {next}, capacity {capacity} is inconsistent",
            items.len()
        );
        Ok(Self {
            items,
            capacity,
            next,
        })
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    pub fn push(&mut self, t: Transition) {
        if self.items.len() < self.capacity {
            self.items.push(t);
        } else {
            self.items[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// `n` transitions drawn uniformly with replacement.
    pub fn sample<R: Rng>(&self, n: usize, rng: &mut R) -> Batch {
        let mut b = Batch {
            obs: Vec::with_capacity(n * 4),
            actions: Vec::with_capacity(n),
            rewards: Vec::with_capacity(n),
            next_obs: Vec::with_capacity(n * 4),
            terminal: Vec::with_capacity(n),
        };
        for _ in 0..n {
            let t = &self.items[rng.random_range(0..self.items.len())];
            b.obs.extend_from_slice(&t.obs);
            b.actions.push(t.action as i64);
            b.rewards.push(t.reward);
            b.next_obs.extend_from_slice(&t.next_obs);
            b.terminal.push(if t.terminal { 1.0 } else { 0.0 });
        }
        b
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn t(i: usize) -> Transition {
        Transition {
            obs: [i as f32; 4],
            action: 0,
            reward: i as f32,
            next_obs: [0.0; 4],
            terminal: false,
        }
    }

    #[test]
    fn overwrites_the_oldest_when_full() {
        let mut r = ReplayBuffer::new(3);
        for i in 0..5 {
            r.push(t(i));
        }
        assert_eq!(r.len(), 3);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let b = r.sample(200, &mut rng);
        assert!(b.rewards.iter().all(|&v| v >= 2.0));
        for v in [2.0, 3.0, 4.0] {
            assert!(b.rewards.contains(&v));
        }
    }
}
