//! DDS Security the SROS2 way: which keys a node opens its participant with.
//!
//! rcl's environment decides, and ours reads it the same way: `ROS_SECURITY_ENABLE=true` turns
//! security on, `ROS_SECURITY_KEYSTORE` names the keystore, `ROS_SECURITY_STRATEGY=Enforce`
//! refuses to start a node without valid keys (anything else, rcl's Permissive, runs it
//! unsecured with a warning), and `ROS_SECURITY_ENCLAVE_OVERRIDE` or `--ros-args -e ENCLAVE`
//! picks the enclave. One difference, on purpose: without either, a node takes the enclave of
//! its role under its namespace (`/cartpole/camera_sim`, ...), not rcl's root enclave `/`,
//! because each of our nodes has permissions of its own (see [`super::keystore`]).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Result, anyhow, bail};

/// What a node without valid keys does when security is on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Strategy {
    /// Refuse to start (rcl's `Enforce`).
    Enforce,
    /// Start without security, warning (rcl's default).
    Permissive,
}

/// The security settings of this process.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    pub enabled: bool,
    pub strategy: Strategy,
    pub keystore: Option<PathBuf>,
    pub enclave_override: Option<String>,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            enabled: false,
            strategy: Strategy::Permissive,
            keystore: None,
            enclave_override: None,
        }
    }
}

/// The files of an enclave that a participant opens with (rmw_dds_common's names).
pub const ENCLAVE_FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

impl Settings {
    /// From rcl's environment variables.
    pub fn from_env() -> Result<Self> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<Self> {
        let enabled = match var("ROS_SECURITY_ENABLE").as_deref() {
            None | Some("") | Some("false") => false,
            Some("true") => true,
            Some(other) => bail!("ROS_SECURITY_ENABLE={other:?}: expected true or false"),
        };
        let strategy = match var("ROS_SECURITY_STRATEGY").as_deref() {
            None | Some("") | Some("Permissive") => Strategy::Permissive,
            Some("Enforce") => Strategy::Enforce,
            Some(other) => bail!("ROS_SECURITY_STRATEGY={other:?}: expected Enforce or Permissive"),
        };
        let keystore = var("ROS_SECURITY_KEYSTORE")
            .filter(|k| !k.is_empty())
            .map(PathBuf::from);
        let enclave_override = match var("ROS_SECURITY_ENCLAVE_OVERRIDE").filter(|e| !e.is_empty())
        {
            Some(e) => {
                super::names::validate_namespace(&e)
                    .map_err(|err| anyhow!("ROS_SECURITY_ENCLAVE_OVERRIDE: {err:#}"))?;
                Some(e)
            }
            None => None,
        };
        Ok(Self {
            enabled,
            strategy,
            keystore,
            enclave_override,
        })
    }

    /// Security on, enforced, with `keystore` (what `launch --secure` runs with).
    pub fn enforced(keystore: &Path) -> Self {
        Self {
            enabled: true,
            strategy: Strategy::Enforce,
            keystore: Some(keystore.to_path_buf()),
            enclave_override: None,
        }
    }

    /// The enclave directory a node opens its participant with, or `None` to run unsecured.
    /// `enclave_arg` is `--ros-args -e`; `own` the node's own enclave (role under namespace).
    pub fn enclave_dir(&self, enclave_arg: Option<&str>, own: &str) -> Result<Option<PathBuf>> {
        if !self.enabled {
            return Ok(None);
        }
        let enclave = self
            .enclave_override
            .as_deref()
            .or(enclave_arg)
            .unwrap_or(own);
        let problem = match &self.keystore {
            None => "ROS_SECURITY_KEYSTORE is not set".to_string(),
            Some(keystore) => {
                let dir = enclave_path(keystore, enclave);
                let missing: Vec<&str> = ENCLAVE_FILES
                    .iter()
                    .copied()
                    .filter(|f| !dir.join(f).is_file())
                    .collect();
                if missing.is_empty() {
                    return Ok(Some(dir));
                }
                format!(
                    "enclave {enclave} ({}) lacks {} (make a keystore with `cartpole security \
                     create-keystore DIR`)",
                    dir.display(),
                    missing.join(", ")
                )
            }
        };
        match self.strategy {
            Strategy::Enforce => bail!("ROS_SECURITY_STRATEGY=Enforce: {problem}"),
            Strategy::Permissive => {
                tracing::warn!("security is enabled but {problem}: running without it");
                Ok(None)
            }
        }
    }
}

/// Where an enclave's files lie in a keystore (`KEYSTORE/enclaves/cartpole/camera_sim`).
pub fn enclave_path(keystore: &Path, enclave: &str) -> PathBuf {
    let mut dir = keystore.join("enclaves");
    for part in enclave.split('/').filter(|p| !p.is_empty()) {
        dir.push(part);
    }
    dir
}

/// The role of one of our nodes, by the name its code opens it under: whose permissions it
/// needs. A replay publishes what the camera does; the monitor, recorder and Foxglove bridge
/// only read.
pub fn role_of(code_name: &str) -> &'static str {
    match code_name {
        "camera_sim" | "replay" => "camera_sim",
        "estimator" => "estimator",
        "controller" => "controller",
        _ => "echo",
    }
}

static INSTALLED: OnceLock<std::result::Result<Settings, String>> = OnceLock::new();

/// Sets this process's security settings before any node opens (`launch --secure`); without
/// it they come from the environment.
pub fn install(settings: Settings) -> Result<()> {
    INSTALLED
        .set(Ok(settings))
        .map_err(|_| anyhow!("the security settings were read before --secure set them"))
}

/// This process's security settings.
pub fn installed() -> Result<&'static Settings> {
    INSTALLED
        .get_or_init(|| Settings::from_env().map_err(|e| format!("{e:#}")))
        .as_ref()
        .map_err(|e| anyhow!("{e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars<'a>(pairs: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| {
            pairs
                .iter()
                .find(|(name, _)| *name == k)
                .map(|(_, v)| v.to_string())
        }
    }

    #[test]
    fn the_environment_is_read_as_rcl_reads_it() {
        let s = Settings::from_vars(vars(&[])).unwrap();
        assert_eq!(s, Settings::default());
        let s = Settings::from_vars(vars(&[
            ("ROS_SECURITY_ENABLE", "true"),
            ("ROS_SECURITY_STRATEGY", "Enforce"),
            ("ROS_SECURITY_KEYSTORE", "/ks"),
            ("ROS_SECURITY_ENCLAVE_OVERRIDE", "/cartpole/echo"),
        ]))
        .unwrap();
        assert!(s.enabled && s.strategy == Strategy::Enforce);
        assert_eq!(s.keystore.as_deref(), Some(Path::new("/ks")));
        assert_eq!(s.enclave_override.as_deref(), Some("/cartpole/echo"));
        for (pairs, says) in [
            (&[("ROS_SECURITY_ENABLE", "yes")][..], "ROS_SECURITY_ENABLE"),
            (
                &[("ROS_SECURITY_STRATEGY", "enforce")][..],
                "Enforce or Permissive",
            ),
            (&[("ROS_SECURITY_ENCLAVE_OVERRIDE", "rel")][..], "absolute"),
        ] {
            let e = format!("{:#}", Settings::from_vars(vars(pairs)).unwrap_err());
            assert!(e.contains(says), "{pairs:?}: {e}");
        }
    }

    #[test]
    fn the_enclave_comes_from_the_override_the_argument_or_the_role() {
        let ks = tempfile::tempdir().unwrap();
        for e in ["cartpole/camera_sim", "cartpole/echo", "rig"] {
            let dir = ks.path().join("enclaves").join(e);
            std::fs::create_dir_all(&dir).unwrap();
            for f in ENCLAVE_FILES {
                std::fs::write(dir.join(f), "x").unwrap();
            }
        }
        let mut s = Settings::enforced(ks.path());
        let own = "/cartpole/camera_sim";
        let dir = |s: &Settings, arg| s.enclave_dir(arg, own).unwrap().unwrap();
        assert_eq!(
            dir(&s, None),
            ks.path().join("enclaves/cartpole/camera_sim")
        );
        assert_eq!(dir(&s, Some("/rig")), ks.path().join("enclaves/rig"));
        s.enclave_override = Some("/cartpole/echo".into());
        assert_eq!(
            dir(&s, Some("/rig")),
            ks.path().join("enclaves/cartpole/echo")
        );

        // Enforce refuses a missing enclave by name; Permissive runs without security.
        s.enclave_override = None;
        let e = format!("{:#}", s.enclave_dir(Some("/nowhere"), own).unwrap_err());
        assert!(e.contains("/nowhere") && e.contains("cert.pem"), "{e}");
        s.strategy = Strategy::Permissive;
        assert_eq!(s.enclave_dir(Some("/nowhere"), own).unwrap(), None);
        assert_eq!(Settings::default().enclave_dir(None, own).unwrap(), None);
    }
}
