//! The estimator's training data on disk: each episode's 64x64 frames stored once, an index of
//! 4-frame windows into them, the actions applied after each frame of a window and the state
//! after the last one (s_{k+4}), plus a JSON manifest. Arrays are `.npy` so numpy loads them:
//!
//! | file          | dtype | shape        | meaning                                     |
//! |---------------|-------|--------------|---------------------------------------------|
//! | frames.npz    | u8    | [F, 64, 64, 3] | RGB frames (array `frames`, deflated: mostly white, they shrink ~10x) |
//! | frame_states.npy | f64 | [F, 4]      | the true state each frame shows             |
//! | windows.npy   | u32   | [N]          | index of each window's first frame          |
//! | actions.npy   | u8    | [N, 4]       | action applied after each of the 4 frames   |
//! | targets.npy   | f64   | [N, 4]       | state after the 4th action                  |
//! | episodes.npy  | u32   | [N]          | episode each window came from               |
//! | track_calibrated.npy | u8 | [N]       | 1: the frames show the track where the reference camera does, so x and x_dot can be read; 0: a camera's uncalibrated pose (absent file: all 1) |

use std::fs::File;
use std::io::{BufReader, Seek, SeekFrom};
use std::path::Path;

use anyhow::{Context, Result, bail, ensure};
use ndarray::{Array1, Array2, Array4, ArrayView4};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpyExt, WriteNpyExt};
use serde::{Deserialize, Serialize};

use super::binning::Binning;
use super::npy_header;
use crate::atomic_file::AtomicFile;
use crate::sim::ResetRanges;
use crate::vision::{FRAME_BYTES, FRAME_SIDE};

/// Frames per window (the paper's sequence length).
pub const WINDOW: usize = 4;
/// Bumped whenever the on-disk layout changes.
pub const DATASET_FORMAT_VERSION: u32 = 1;
const FRAMES_FILE: &str = "frames.npz";
/// Optional: datasets written before it existed are all calibrated (our camera, or bags cut
/// through a calibration).
const TRACK_CALIBRATED_FILE: &str = "track_calibrated.npy";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub seed: u64,
    pub samples: usize,
    pub frames: usize,
    pub episodes: usize,
    pub binning: Binning,
    pub targeted_fraction: f64,
    pub targeted_ranges: ResetRanges,
    /// How frames were made: "direct64" (rendered at 64x64), "resize600x400",
    /// "camera600x400" (through a camera drawn per episode, see `camera_ranges`), or "bag"
    /// (a recording, see `source`).
    pub render: String,
    /// Windows per cell, row-major over the 4 dimensions.
    pub bin_counts: Vec<usize>,
    /// The agent that played the episodes; absent: random actions (the paper).
    #[serde(default)]
    pub agent: Option<super::collect::AgentBehaviour>,
    /// The ranges each episode's camera was drawn from; absent: gymnasium's camera.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_ranges: Option<crate::sim::CameraRanges>,
    /// With `camera_ranges`: the share of episodes seen through their camera's calibrated
    /// window (see `Dataset::track_calibrated`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibrated_share: Option<f64>,
    /// The recording the frames came from (`collect --from-bag`); absent: simulated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<RecordedSource>,
    pub crate_version: String,
}

/// A recording of a rig a dataset was built from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedSource {
    pub bag: std::path::PathBuf,
    pub image_topic: String,
    pub action_topic: String,
    pub state_topic: String,
    /// The camera file whose calibrated window cut the frames, if any.
    pub camera: Option<std::path::PathBuf>,
}

/// A dataset in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub manifest: Manifest,
    /// F x 64 x 64 x 3 bytes.
    pub frames: Vec<u8>,
    /// The state each frame shows.
    pub frame_states: Vec<[f64; 4]>,
    pub window_start: Vec<u32>,
    pub actions: Vec<[u8; WINDOW]>,
    pub targets: Vec<[f64; 4]>,
    pub episodes: Vec<u32>,
    /// Per window: its frames show the track where the reference camera (our renderer) does,
    /// ours or a camera cut through its calibrated window, so x and x_dot can be read from them.
    /// False: a camera's uncalibrated pose, where no frame tells a moved camera from a moved
    /// cart; training gives such a window's x and x_dot no loss.
    pub track_calibrated: Vec<bool>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.window_start.len()
    }

    pub fn is_empty(&self) -> bool {
        self.window_start.is_empty()
    }

    pub fn frame(&self, i: usize) -> &[u8] {
        &self.frames[i * FRAME_BYTES..(i + 1) * FRAME_BYTES]
    }

    /// The 4 frames of window `w`, oldest first.
    pub fn window_frames(&self, w: usize) -> impl Iterator<Item = &[u8]> {
        let s = self.window_start[w] as usize;
        (s..s + WINDOW).map(|i| self.frame(i))
    }

    /// Appends `other`'s windows after this dataset's and returns the index of its first window.
    /// The manifest keeps describing how the first part was collected; only its counts grow.
    pub fn append(&mut self, other: Dataset) -> usize {
        let (first_window, frame_offset) = (self.len(), self.frame_states.len() as u32);
        let episode_offset = self.manifest.episodes as u32;
        self.frames.extend_from_slice(&other.frames);
        self.frame_states.extend_from_slice(&other.frame_states);
        self.window_start
            .extend(other.window_start.iter().map(|s| s + frame_offset));
        self.actions.extend_from_slice(&other.actions);
        self.targets.extend_from_slice(&other.targets);
        self.episodes
            .extend(other.episodes.iter().map(|e| e + episode_offset));
        self.track_calibrated
            .extend_from_slice(&other.track_calibrated);
        self.manifest.samples += other.manifest.samples;
        self.manifest.frames += other.manifest.frames;
        self.manifest.episodes += other.manifest.episodes;
        first_window
    }

    pub fn save(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let f = self.frames.len() / FRAME_BYTES;
        let frames = ArrayView4::from_shape((f, FRAME_SIDE, FRAME_SIDE, 3), &self.frames)?;
        let path = dir.join(FRAMES_FILE);
        let file = AtomicFile::create(&path)?;
        // An entry over 4 GiB uncompressed needs ZIP64 (~330,000 windows of frames and up).
        let options = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Deflated)
            .large_file(self.frames.len() as u64 >= u64::from(u32::MAX));
        let mut npz = NpzWriter::new_with_options(file, options);
        npz.add_array("frames", &frames)
            .with_context(|| format!("cannot write {}", path.display()))?;
        npz.finish()
            .with_context(|| format!("cannot write {}", path.display()))?
            .commit()?;
        let fs: Vec<f64> = self.frame_states.iter().flatten().copied().collect();
        write_npy(
            &dir.join("frame_states.npy"),
            &Array2::from_shape_vec((f, 4), fs)?,
        )?;
        write_npy(
            &dir.join("windows.npy"),
            &Array1::from_vec(self.window_start.clone()),
        )?;
        let actions: Vec<u8> = self.actions.iter().flatten().copied().collect();
        write_npy(
            &dir.join("actions.npy"),
            &Array2::from_shape_vec((self.len(), WINDOW), actions)?,
        )?;
        let targets: Vec<f64> = self.targets.iter().flatten().copied().collect();
        write_npy(
            &dir.join("targets.npy"),
            &Array2::from_shape_vec((self.len(), 4), targets)?,
        )?;
        write_npy(
            &dir.join("episodes.npy"),
            &Array1::from_vec(self.episodes.clone()),
        )?;
        write_npy(
            &dir.join(TRACK_CALIBRATED_FILE),
            &Array1::from_iter(self.track_calibrated.iter().map(|&c| u8::from(c))),
        )?;
        let json = serde_json::to_string_pretty(&self.manifest)?;
        crate::atomic_file::write(dir.join("manifest.json"), json + "\n")?;
        Ok(())
    }

    /// Loads and validates a dataset directory written by [`Dataset::save`].
    pub fn load(dir: &Path) -> Result<Self> {
        let manifest_path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&manifest_path).with_context(|| {
            format!(
                "cannot read {} (make a dataset with `cartpole collect --out {}`)",
                manifest_path.display(),
                dir.display()
            )
        })?;
        let manifest: Manifest = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a dataset manifest", manifest_path.display()))?;
        if manifest.format_version != DATASET_FORMAT_VERSION {
            bail!(
                "{} has dataset format {}, this build reads {}: collect it again",
                dir.display(),
                manifest.format_version,
                DATASET_FORMAT_VERSION
            );
        }
        let path = dir.join(FRAMES_FILE);
        check_npz_entry(&path, "frames.npy")?;
        let file = File::open(&path).with_context(|| format!("cannot open {}", path.display()))?;
        let frames: Array4<u8> = NpzReader::new(BufReader::new(file))
            .and_then(|mut npz| npz.by_name("frames"))
            .with_context(|| {
                format!(
                    "{} is not an npz archive holding a u8 array `frames`",
                    path.display()
                )
            })?;
        ensure!(
            frames.shape()[1..] == [FRAME_SIDE, FRAME_SIDE, 3],
            "frames have shape {:?}, expected [F, 64, 64, 3]",
            frames.shape()
        );
        let n_frames = frames.shape()[0];
        let frame_states: Array2<f64> = read_npy(&dir.join("frame_states.npy"))?;
        ensure!(
            frame_states.shape() == [n_frames, 4],
            "frame_states.npy has shape {:?}, expected [{n_frames}, 4]",
            frame_states.shape()
        );
        let window_start: Array1<u32> = read_npy(&dir.join("windows.npy"))?;
        let actions: Array2<u8> = read_npy(&dir.join("actions.npy"))?;
        let targets: Array2<f64> = read_npy(&dir.join("targets.npy"))?;
        let episodes: Array1<u32> = read_npy(&dir.join("episodes.npy"))?;
        let n = window_start.len();
        ensure!(
            actions.shape() == [n, WINDOW],
            "actions.npy has shape {:?}, expected [{n}, 4]",
            actions.shape()
        );
        ensure!(
            targets.shape() == [n, 4],
            "targets.npy has shape {:?}, expected [{n}, 4]",
            targets.shape()
        );
        ensure!(
            episodes.len() == n,
            "episodes.npy has {} entries, expected {n}",
            episodes.len()
        );
        let track_calibrated: Vec<bool> = match dir.join(TRACK_CALIBRATED_FILE) {
            path if path.exists() => {
                let flags: Array1<u8> = read_npy(&path)?;
                ensure!(
                    flags.len() == n && flags.iter().all(|&f| f <= 1),
                    "{} must hold {n} flags of 0 or 1",
                    path.display()
                );
                flags.iter().map(|&f| f == 1).collect()
            }
            _ => vec![true; n],
        };
        ensure!(
            n == manifest.samples,
            "manifest says {} samples, the arrays hold {n}",
            manifest.samples
        );
        if let Some(bad) = window_start
            .iter()
            .find(|&&s| s as usize + WINDOW > n_frames)
        {
            bail!("window starting at frame {bad} runs past the {n_frames} frames");
        }
        ensure!(
            actions.iter().all(|&a| a <= 1),
            "actions.npy holds an action other than 0 or 1"
        );
        ensure!(
            targets.iter().all(|v| v.is_finite()),
            "targets.npy holds a non-finite state"
        );
        Ok(Self {
            manifest,
            frames: frames.into_raw_vec_and_offset().0,
            frame_states: frame_states
                .rows()
                .into_iter()
                .map(|r| [r[0], r[1], r[2], r[3]])
                .collect(),
            window_start: window_start.to_vec(),
            actions: actions
                .rows()
                .into_iter()
                .map(|r| [r[0], r[1], r[2], r[3]])
                .collect(),
            targets: targets
                .rows()
                .into_iter()
                .map(|r| [r[0], r[1], r[2], r[3]])
                .collect(),
            episodes: episodes.to_vec(),
            track_calibrated,
        })
    }
}

fn write_npy<T: WriteNpyExt>(path: &Path, array: &T) -> Result<()> {
    let mut file = AtomicFile::create(path)?;
    array
        .write_npy(&mut file)
        .with_context(|| format!("cannot write {}", path.display()))?;
    file.commit()
}

/// The header of an array in an npz archive, checked against the entry's size before the
/// array is read.
fn check_npz_entry(path: &Path, entry: &str) -> Result<()> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut zip = zip::ZipArchive::new(BufReader::new(file))
        .with_context(|| format!("{} is not an npz (zip) archive", path.display()))?;
    let mut npy = zip
        .by_name(entry)
        .with_context(|| format!("{} holds no {entry}", path.display()))?;
    let size = npy.size();
    npy_header::check(&mut npy, size)
        .with_context(|| format!("{entry} in {} is not a valid .npy array", path.display()))?;
    Ok(())
}

fn read_npy<T: ReadNpyExt>(path: &Path) -> Result<T> {
    let mut file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let len = file.metadata().map(|m| m.len()).unwrap_or(0);
    npy_header::check(&mut BufReader::new(&file), len)
        .with_context(|| format!("{} is not a valid .npy array", path.display()))?;
    // The header was checked; the array reader reads it again from the start.
    file.seek(SeekFrom::Start(0))?;
    T::read_npy(BufReader::new(file)).with_context(|| {
        format!(
            "{} is not a valid .npy array of the expected type",
            path.display()
        )
    })
}
