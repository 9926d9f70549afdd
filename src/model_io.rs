//! Saving and loading a burn module as a model directory: `model.bpk` (burnpack weights) beside
//! `model_config.json` (the config that rebuilds the module). Loading never panics: a missing,
//! truncated, corrupt or mismatched file is an error that names the file and what to do.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use burn::config::Config;
use burn::module::Module;

pub const WEIGHTS_FILE: &str = "model.bpk";
pub const CONFIG_FILE: &str = "model_config.json";

/// The directory of a shipped model: `$CARTPOLE_MODELS/NAME` if set, else `models/NAME` under
/// the crate root.
pub fn shipped_dir(name: &str) -> PathBuf {
    match std::env::var_os("CARTPOLE_MODELS") {
        Some(dir) => PathBuf::from(dir).join(name),
        None => Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models")
            .join(name),
    }
}

/// The models the project ships, by the job they do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shipped {
    /// The CNN-GRU-FCNN state estimator, with its filter's noise model beside it.
    Estimator,
    /// The DQN agent trained and run on the simulator's true state.
    FullStateAgent,
    /// The DQN agent trained and run on the raw estimate (the paper's configuration).
    EstimatedStateAgent,
    /// The DQN agent trained and run on the EKF-filtered estimate (the default loop).
    FilteredStateAgent,
}

impl Shipped {
    /// Its directory name under `models/`.
    pub fn dir_name(self) -> &'static str {
        match self {
            Shipped::Estimator => "estimator",
            Shipped::FullStateAgent => "dqn_full_state",
            Shipped::EstimatedStateAgent => "dqn_estimated_state",
            Shipped::FilteredStateAgent => "dqn_filtered_state",
        }
    }

    pub fn dir(self) -> PathBuf {
        shipped_dir(self.dir_name())
    }
}

/// The model directory a command uses: `given` when the user named one, else the shipped one.
pub fn resolve(given: Option<&Path>, shipped: Shipped) -> PathBuf {
    given.map_or_else(|| shipped.dir(), Path::to_path_buf)
}

/// The filter's noise model: `given`, else `filter.json` beside the estimator in `estimator`.
pub fn resolve_filter_noise(given: Option<&Path>, estimator: &Path) -> PathBuf {
    given.map_or_else(|| estimator.join(FILTER_NOISE_FILE), Path::to_path_buf)
}

/// The filter's noise model's file name in an estimator's directory.
pub const FILTER_NOISE_FILE: &str = "filter.json";

/// A model config that can say what is wrong with it before a module is built from it (a
/// hand-edited `actions: 3` must be refused at load, not panic at the first state).
pub trait CheckedConfig: Config {
    fn check(&self) -> Result<(), String>;
}

/// Layer widths a config may ask for: anything larger is a typo, not a model (and would
/// allocate gigabytes before the weights are read).
pub const MAX_LAYER_WIDTH: usize = 4096;

/// `Ok` when `width` is in 1..=MAX_LAYER_WIDTH.
pub fn check_width(name: &str, width: usize) -> Result<(), String> {
    if (1..=MAX_LAYER_WIDTH).contains(&width) {
        Ok(())
    } else {
        Err(format!("{name} = {width} (must be 1..={MAX_LAYER_WIDTH})"))
    }
}

/// Reads a model directory (or a `.bpk` file with its config beside it): the config (checked),
/// then `build(config)` to make the module, then the weights into it.
pub fn load_module<C: CheckedConfig, M: Module>(
    path: &Path,
    what: &str,
    build: impl FnOnce(&C) -> M,
) -> Result<(C, M)> {
    let (dir, weights) = if path.extension().is_some_and(|e| e == "bpk") {
        (
            path.parent().unwrap_or(Path::new(".")).to_path_buf(),
            path.to_path_buf(),
        )
    } else {
        (path.to_path_buf(), path.join(WEIGHTS_FILE))
    };
    if !weights.exists() {
        bail!("{what} weights {} not found", weights.display());
    }
    let config_path = dir.join(CONFIG_FILE);
    let config = C::load(&config_path)
        .map_err(|e| anyhow::anyhow!("{e}"))
        .with_context(|| format!("cannot read the {what} config {}", config_path.display()))?;
    if let Err(problem) = config.check() {
        bail!(
            "the {what} config {} is invalid: {problem}",
            config_path.display()
        );
    }
    let module = build(&config)
        .try_load_file(&weights)
        .map_err(|e| anyhow::anyhow!("{e:?}"))
        .with_context(|| {
            format!(
                "{} is not a valid {what} for {} (corrupt, truncated, or another architecture or version)",
                weights.display(),
                config_path.display()
            )
        })?;
    Ok((config, module))
}

/// Writes a module and its config as a model directory.
pub fn save_module<C: Config, M: Module>(module: &M, config: &C, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // Both files are written whole beside the directory first, then renamed into it (the
    // directory may hold a model card and plots, so it is not swapped as a whole).
    let staging = dir.join(format!(".staging-{}", std::process::id()));
    let written = (|| {
        std::fs::create_dir_all(&staging)?;
        config
            .save(staging.join(CONFIG_FILE))
            .with_context(|| format!("cannot write the config into {}", dir.display()))?;
        module
            .clone()
            .save_file(staging.join(WEIGHTS_FILE))
            .map_err(|e| {
                anyhow::anyhow!("cannot write the weights into {}: {e:?}", dir.display())
            })?;
        for f in [WEIGHTS_FILE, CONFIG_FILE] {
            std::fs::rename(staging.join(f), dir.join(f))
                .with_context(|| format!("cannot write {}", dir.join(f).display()))?;
        }
        Ok(())
    })();
    let _ = std::fs::remove_dir_all(&staging);
    written
}
