//! DQN training checkpoints: everything a run needs to continue exactly where it stopped, taken
//! at the end of an episode (where the loop's only state is the environment's generator): the
//! online and target networks, Adam's moments, the replay buffer, both generators, the episode
//! log and the validator's kept checkpoints. Swapped in as one directory, so a crash mid-save
//! leaves the previous checkpoint. A run resumed from one plays and learns bit for bit as the
//! run that was never stopped (`tests/dqn_resume.rs`).

use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use byteorder::{LittleEndian, ReadBytesExt, WriteBytesExt};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::dqn::{DqnConfig, EpisodeLog};
use super::replay::{ReplayBuffer, Transition};

/// Where a run keeps its checkpoint, and how this call uses it.
#[derive(Debug, Clone)]
pub struct RunFiles {
    /// The checkpoint directory (`RUN/checkpoint`).
    pub dir: PathBuf,
    /// Continue from the checkpoint in `dir` (a fresh start when there is none).
    pub resume: bool,
    /// Stop at the first episode end at or after this step, once its checkpoint is written
    /// (training on a machine shared by the hour; the tests' interruption).
    pub stop_after: Option<usize>,
}

/// A ChaCha8 generator's position: seed, stream and word position.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct RngState {
    seed: [u8; 32],
    stream: u64,
    /// As text: JSON numbers do not carry 128 bits.
    word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> Self {
        Self {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    pub fn restore(&self) -> Result<ChaCha8Rng> {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().context("bad generator position")?);
        Ok(rng)
    }
}

/// The run's progress (`state.json` in the checkpoint).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DqnRunState {
    pub config: DqnConfig,
    pub step: usize,
    pub episodes: Vec<EpisodeLog>,
    pub seconds: f64,
    pub validation_seconds: f64,
    pub rng: RngState,
    pub env_rng: RngState,
}

pub const STATE: &str = "state.json";
pub const ONLINE: &str = "online";
pub const TARGET: &str = "target";
pub const OPTIMIZER: &str = "optimizer.bpk";
pub const REPLAY: &str = "replay.bin";
/// The validator's own files go here.
pub const VALIDATION: &str = "validation";

impl DqnRunState {
    pub fn load(dir: &Path) -> Result<Self> {
        let path = dir.join(STATE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        serde_json::from_str(&text)
            .with_context(|| format!("{} is not a run state", path.display()))
    }

    /// A resumed run must be the same run: every setting as it was.
    pub fn check_same_run(&self, cfg: &DqnConfig, dir: &Path) -> Result<()> {
        let (was, now) = (
            serde_json::to_value(&self.config)?,
            serde_json::to_value(cfg)?,
        );
        if was != now {
            let differs: Vec<String> = now
                .as_object()
                .into_iter()
                .flatten()
                .filter(|(k, v)| was.get(k.as_str()) != Some(v))
                .map(|(k, v)| {
                    format!(
                        "{k} (was {}, now {v})",
                        was.get(k.as_str()).unwrap_or(&serde_json::Value::Null)
                    )
                })
                .collect();
            bail!(
                "cannot resume {}: the run was started with other settings: {}",
                dir.display(),
                differs.join(", ")
            );
        }
        Ok(())
    }
}

const REPLAY_MAGIC: &[u8; 8] = b"CPREPLY1";

/// The replay buffer as little-endian records (9 f32, the action and the terminal flag).
pub fn write_replay(buffer: &ReplayBuffer, path: &Path) -> Result<()> {
    let mut f = crate::atomic_file::AtomicFile::create(path)?;
    {
        let mut w = BufWriter::new(&mut f);
        let (items, next, capacity) = buffer.parts();
        w.write_all(REPLAY_MAGIC)?;
        for n in [items.len(), next, capacity] {
            w.write_u64::<LittleEndian>(n as u64)?;
        }
        for t in items {
            for v in t.obs.iter().chain([&t.reward]).chain(&t.next_obs) {
                w.write_f32::<LittleEndian>(*v)?;
            }
            w.write_u8(t.action)?;
            w.write_u8(t.terminal.into())?;
        }
        w.flush()?;
    }
    f.commit()
}

/// Reads what [`write_replay`] wrote, checking its size against the file's before allocating.
pub fn read_replay(path: &Path) -> Result<ReplayBuffer> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let file_len = file.metadata()?.len();
    let mut r = BufReader::new(file);
    let mut magic = [0u8; 8];
    r.read_exact(&mut magic)?;
    if &magic != REPLAY_MAGIC {
        bail!("{} is not a replay buffer", path.display());
    }
    let len = r.read_u64::<LittleEndian>()?;
    let next = r.read_u64::<LittleEndian>()? as usize;
    let capacity = r.read_u64::<LittleEndian>()? as usize;
    // The length against the file's before allocating; `from_parts` checks the rest.
    const RECORD: u64 = 9 * 4 + 2;
    if len.checked_mul(RECORD).and_then(|b| b.checked_add(32)) != Some(file_len) {
        bail!("{} is truncated or corrupt", path.display());
    }
    let mut items = Vec::with_capacity(len as usize);
    for _ in 0..len {
        let mut v = [0f32; 9];
        r.read_f32_into::<LittleEndian>(&mut v)?;
        let action = r.read_u8()?;
        let terminal = r.read_u8()? != 0;
        items.push(Transition {
            obs: [v[0], v[1], v[2], v[3]],
            reward: v[4],
            next_obs: [v[5], v[6], v[7], v[8]],
            action,
            terminal,
        });
    }
    ReplayBuffer::from_parts(items, next, capacity)
        .with_context(|| format!("{} is corrupt", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn a_generator_continues_where_it_was_saved() {
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let _: [u64; 7] = a.random();
        let mut b = RngState::of(&a).restore().unwrap();
        assert_eq!(a.random::<u64>(), b.random::<u64>());
    }

    #[test]
    fn the_replay_buffer_round_trips_and_refuses_a_truncated_file() {
        let mut buf = ReplayBuffer::new(5);
        for i in 0..7 {
            buf.push(Transition {
                obs: [i as f32, 1.0, 2.0, 3.0],
                action: (i % 2) as u8,
                reward: 0.5,
                next_obs: [4.0, 5.0, 6.0, i as f32],
                terminal: i == 6,
            });
        }
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(REPLAY);
        write_replay(&buf, &path).unwrap();
        let back = read_replay(&path).unwrap();
        assert_eq!(back.parts().0, buf.parts().0);
        assert_eq!(
            (back.parts().1, back.parts().2),
            (buf.parts().1, buf.parts().2)
        );
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 3]).unwrap();
        let err = read_replay(&path)
            .err()
            .expect("a truncated buffer is refused");
        assert!(err.to_string().contains("truncated"), "{err}");
    }
}
