//! rcl's command-line arguments, parsed as rcl parses them, since ros2-client parses none:
//! everything between `--ros-args` and `--` (or the end; several `--ros-args` sections add up).
//!
//! - `-r [node:]from:=to` / `--remap`: topic remaps, and `__ns:=/rig2`, `__node:=name`
//!   (`__name` too) for the node's namespace and name;
//! - `-p [node:]name:=value` / `--param`: a parameter, the value typed as YAML (`true`, `3`,
//!   `3.0`, `text`, `[1, 2]`);
//! - `--params-file FILE.yaml`: rcl's format (`/ns/node: ros__parameters: {...}`, node keys
//!   with `*` and `**` wildcards, nested keys joined by `.`);
//! - `--log-level [logger:=]LEVEL`; `--enable-/--disable-rosout-logs`, `-stdout-logs` and
//!   `-external-lib-logs`.
//!
//! Parameters set our own flags (`rate_hz` is `--rate-hz`). Order, later winning: the flag's
//! default, `--config FILE.toml`, the flags on the command line, each `--params-file` in turn,
//! each `-p` in turn: the ROS layer comes last, as rcl's parameter overrides come after
//! everything a node was started with, so a launch file's parameters hold whatever the
//! command in it says.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{Context, Result, anyhow, bail};
use yaml_rust2::{Yaml, YamlLoader};

use super::names::{self, NodeIdentity};

/// A typed parameter value (rcl_interfaces' ParameterValue without byte arrays).
#[derive(Debug, Clone, PartialEq)]
pub enum ParamValue {
    Bool(bool),
    Integer(i64),
    Double(f64),
    String(String),
    BoolArray(Vec<bool>),
    IntegerArray(Vec<i64>),
    DoubleArray(Vec<f64>),
    StringArray(Vec<String>),
}

impl ParamValue {
    /// A YAML value as rcl types it; arrays must hold one type.
    pub fn from_yaml(y: &Yaml) -> Result<Self> {
        Ok(match y {
            Yaml::Boolean(b) => Self::Bool(*b),
            Yaml::Integer(i) => Self::Integer(*i),
            Yaml::Real(_) => Self::Double(y.as_f64().ok_or_else(|| anyhow!("bad number {y:?}"))?),
            Yaml::String(s) => Self::String(s.clone()),
            Yaml::Array(items) => {
                let items: Vec<Self> = items.iter().map(Self::from_yaml).collect::<Result<_>>()?;
                let all = |f: fn(&Self) -> bool| items.iter().all(f);
                if items.is_empty() {
                    bail!("an empty array has no type: give at least one element")
                } else if all(|v| matches!(v, Self::Bool(_))) {
                    Self::BoolArray(
                        items
                            .iter()
                            .map(|v| matches!(v, Self::Bool(true)))
                            .collect(),
                    )
                } else if all(|v| matches!(v, Self::Integer(_))) {
                    Self::IntegerArray(items.iter().filter_map(Self::as_i64).collect())
                } else if all(|v| matches!(v, Self::Double(_) | Self::Integer(_))) {
                    // rcl refuses `[10, 3.14]`; a number list is what anyone means by it.
                    Self::DoubleArray(items.iter().filter_map(Self::as_f64).collect())
                } else if all(|v| matches!(v, Self::String(_))) {
                    Self::StringArray(items.iter().map(Self::flag_text).collect())
                } else {
                    bail!("array elements must all have one type (rcl's rule), got {y:?}")
                }
            }
            Yaml::Null => bail!("a parameter needs a value, got null"),
            other => bail!("not a parameter value: {other:?}"),
        })
    }

    pub fn as_i64(&self) -> Option<i64> {
        match self {
            Self::Integer(i) => Some(*i),
            _ => None,
        }
    }

    /// A number: a double, or an integer as one.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Self::Integer(i) => Some(*i as f64),
            Self::Double(d) => Some(*d),
            _ => None,
        }
    }

    /// A string naming one of `E`'s choices (clap's spelling).
    pub fn choice<E: clap::ValueEnum>(&self) -> Option<E> {
        match self {
            Self::String(s) => E::from_str(s, false).ok(),
            _ => None,
        }
    }

    /// `-p`'s value text, typed as YAML.
    pub fn parse(text: &str) -> Result<Self> {
        let docs = YamlLoader::load_from_str(text)
            .map_err(|e| anyhow!("value {text:?} is not YAML: {e}"))?;
        match docs.as_slice() {
            [] => Ok(Self::String(String::new())),
            [one] => Self::from_yaml(one).with_context(|| format!("value {text:?}")),
            _ => bail!("value {text:?} holds several YAML documents"),
        }
    }

    /// The value as our flags spell it: arrays comma-separated.
    pub fn flag_text(&self) -> String {
        fn join<T: ToString>(v: &[T]) -> String {
            v.iter().map(T::to_string).collect::<Vec<_>>().join(",")
        }
        match self {
            Self::Bool(b) => b.to_string(),
            Self::Integer(i) => i.to_string(),
            Self::Double(d) => d.to_string(),
            Self::String(s) => s.clone(),
            Self::BoolArray(v) => join(v),
            Self::IntegerArray(v) => join(v),
            Self::DoubleArray(v) => join(v),
            Self::StringArray(v) => v.join(","),
        }
    }
}

/// A `-r`/`-p` rule, for every node of the process or (with `node:`) one of them.
#[derive(Debug, Clone, PartialEq)]
pub struct Rule<T> {
    pub node: Option<String>,
    pub value: T,
}

impl<T> Rule<T> {
    fn applies_to(&self, node: &str) -> bool {
        self.node.as_deref().is_none_or(|n| n == node)
    }
}

/// A ROS log level (`--log-level`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Debug,
    Info,
    Warn,
    Error,
    Fatal,
}

impl LogLevel {
    fn parse(s: &str) -> Result<Self> {
        Ok(match s.to_ascii_lowercase().as_str() {
            "debug" => Self::Debug,
            "info" => Self::Info,
            "warn" | "warning" => Self::Warn,
            "error" => Self::Error,
            "fatal" => Self::Fatal,
            _ => bail!("unknown log level {s:?} (debug, info, warn, error, fatal)"),
        })
    }

    /// tracing's level for it (tracing has no FATAL: it is ERROR).
    pub fn tracing_level(self) -> &'static str {
        match self {
            Self::Debug => "debug",
            Self::Info => "info",
            Self::Warn => "warn",
            Self::Error | Self::Fatal => "error",
        }
    }
}

/// Everything the `--ros-args` sections of a command line said.
#[derive(Debug, Clone, PartialEq)]
pub struct RosArgs {
    /// `-r from:=to`, in order (`__ns`/`__node` are kept apart below).
    pub remaps: Vec<Rule<(String, String)>>,
    pub namespace: Vec<Rule<String>>,
    pub node_name: Vec<Rule<String>>,
    /// `-p name:=value`, in order.
    pub params: Vec<Rule<(String, ParamValue)>>,
    pub params_files: Vec<PathBuf>,
    /// `--log-level`: the default level and per-logger ones.
    pub log_level: Option<LogLevel>,
    pub logger_levels: Vec<(String, LogLevel)>,
    pub rosout_logs: bool,
    pub stdout_logs: bool,
    /// `-e/--enclave`: the SROS2 enclave the process's nodes take their keys from.
    pub enclave: Option<String>,
}

impl Default for RosArgs {
    fn default() -> Self {
        Self {
            remaps: vec![],
            namespace: vec![],
            node_name: vec![],
            params: vec![],
            params_files: vec![],
            log_level: None,
            logger_levels: vec![],
            rosout_logs: true,
            stdout_logs: true,
            enclave: None,
        }
    }
}

/// `[node:]from:=to`, split at `:=` and the node prefix (a node name has no `:` or `/`).
fn rule_parts<'a>(flag: &str, s: &'a str) -> Result<(Option<String>, &'a str, &'a str)> {
    let (lhs, rhs) = s
        .split_once(":=")
        .ok_or_else(|| anyhow!("{flag} {s:?}: expected NAME:=VALUE"))?;
    let (node, name) = match lhs.split_once(':') {
        Some((node, name)) => {
            names::validate_node_name(node).with_context(|| format!("{flag} {s:?}"))?;
            (Some(node.to_string()), name)
        }
        None => (None, lhs),
    };
    if name.is_empty() {
        bail!("{flag} {s:?}: the name before ':=' is empty");
    }
    Ok((node, name, rhs))
}

impl RosArgs {
    /// Takes the `--ros-args` sections out of `args`, returning the rest for our own parser.
    pub fn split(args: Vec<OsString>) -> Result<(Vec<OsString>, RosArgs)> {
        let mut ros = RosArgs::default();
        let mut rest = Vec::with_capacity(args.len());
        let mut it = args.into_iter();
        while let Some(a) = it.next() {
            if a != "--ros-args" {
                rest.push(a);
                continue;
            }
            while let Some(a) = it.next() {
                let a = a
                    .into_string()
                    .map_err(|a| anyhow!("ROS argument {a:?} is not UTF-8"))?;
                let mut value = |flag: &str| {
                    it.next()
                        .ok_or_else(|| anyhow!("--ros-args: {flag} needs a value"))?
                        .into_string()
                        .map_err(|a| anyhow!("ROS argument {a:?} is not UTF-8"))
                };
                if let Some(file) = a.strip_prefix("--params-file=") {
                    ros.params_files.push(file.into());
                    continue;
                }
                match a.as_str() {
                    "--" => break,
                    // A launch substitution that came out empty (an optional argument unset).
                    "--ros-args" | "" => {}
                    "-r" | "--remap" => ros.add_remap(&value(&a)?)?,
                    "-p" | "--param" => ros.add_param(&value(&a)?)?,
                    "--params-file" => ros.params_files.push(value(&a)?.into()),
                    "--log-level" => ros.add_log_level(&value(&a)?)?,
                    "--enable-rosout-logs" => ros.rosout_logs = true,
                    "--disable-rosout-logs" => ros.rosout_logs = false,
                    "--enable-stdout-logs" => ros.stdout_logs = true,
                    "--disable-stdout-logs" => ros.stdout_logs = false,
                    // Our external library is the DDS stack, whose logs are quiet unless asked
                    // for with --log-level rustdds:=debug.
                    "--enable-external-lib-logs" | "--disable-external-lib-logs" => {}
                    "-e" | "--enclave" => {
                        let enclave = value(&a)?;
                        names::validate_namespace(&enclave)
                            .with_context(|| format!("--ros-args {a} {enclave:?}"))?;
                        ros.enclave = Some(enclave);
                    }
                    "--log-config-file" => bail!(
                        "--ros-args --log-config-file: logging is configured with \
                         --log-level (or RUST_LOG), not a log4cxx/spdlog file"
                    ),
                    other => bail!(
                        "unknown ROS argument {other:?} (known: -r/--remap, -p/--param, \
                         --params-file, -e/--enclave, --log-level, \
                         --enable-/--disable-rosout-logs, --enable-/--disable-stdout-logs)"
                    ),
                }
            }
        }
        Ok((rest, ros))
    }

    fn add_remap(&mut self, s: &str) -> Result<()> {
        let (node, from, to) = rule_parts("-r", s)?;
        match from {
            "__ns" => {
                names::validate_namespace(to).with_context(|| format!("-r {s:?}"))?;
                self.namespace.push(Rule {
                    node,
                    value: to.to_string(),
                });
            }
            "__node" | "__name" => {
                names::validate_node_name(to).with_context(|| format!("-r {s:?}"))?;
                self.node_name.push(Rule {
                    node,
                    value: to.to_string(),
                });
            }
            _ => {
                // Both sides must be names a node could resolve (checked here once, with a
                // placeholder node, so a typo fails at start-up, not at the first topic).
                for side in [from, to] {
                    names::expand(side, "/ns", "node").with_context(|| format!("-r {s:?}"))?;
                }
                self.remaps.push(Rule {
                    node,
                    value: (from.to_string(), to.to_string()),
                });
            }
        }
        Ok(())
    }

    fn add_param(&mut self, s: &str) -> Result<()> {
        let (node, name, value) = rule_parts("-p", s)?;
        let value = ParamValue::parse(value).with_context(|| format!("-p {s:?}"))?;
        self.params.push(Rule {
            node,
            value: (name.to_string(), value),
        });
        Ok(())
    }

    fn add_log_level(&mut self, s: &str) -> Result<()> {
        match s.split_once(":=") {
            Some((logger, level)) => self
                .logger_levels
                .push((logger.to_string(), LogLevel::parse(level)?)),
            None => self.log_level = Some(LogLevel::parse(s)?),
        }
        Ok(())
    }

    /// Who the node that calls itself `default_name` is in this process: `__node`/`__ns`
    /// (the last rule for it wins; one naming the node beats one for every node) and its
    /// topic remaps.
    pub fn identity(&self, default_name: &str) -> Result<NodeIdentity> {
        fn pick<'a>(rules: &'a [Rule<String>], node: &str) -> Option<&'a str> {
            let last = |named: bool| {
                rules
                    .iter()
                    .rev()
                    .find(|r| r.node.is_some() == named && r.applies_to(node))
            };
            last(true).or_else(|| last(false)).map(|r| r.value.as_str())
        }
        let name = pick(&self.node_name, default_name).unwrap_or(default_name);
        let ns = pick(&self.namespace, default_name).unwrap_or(names::DEFAULT_NAMESPACE);
        let remaps: Vec<(String, String)> = self
            .remaps
            .iter()
            .filter(|r| r.applies_to(default_name) || r.applies_to(name))
            .map(|r| r.value.clone())
            .collect();
        NodeIdentity::new(name, ns, &remaps)
    }

    /// The parameters for the node `node` (fully qualified `fqn`), in the order they apply
    /// (a later one overrides an earlier one of the same name): each params file's matching
    /// sections, then each `-p` for every node or for this one.
    pub fn parameters_for(&self, node: &str, fqn: &str) -> Result<Vec<(String, ParamValue)>> {
        let mut out = Vec::new();
        for path in &self.params_files {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read --params-file {}", path.display()))?;
            for (pattern, params) in parse_params_file(&text, path)? {
                if node_pattern_matches(&pattern, fqn) {
                    out.extend(params);
                }
            }
        }
        out.extend(
            self.params
                .iter()
                .filter(|r| r.applies_to(node))
                .map(|r| r.value.clone()),
        );
        Ok(out)
    }

    /// A tracing filter for the log levels given, on top of `base` (ours, from `--log`).
    pub fn log_filter(&self, base: &str) -> String {
        let mut f = match self.log_level {
            Some(l) => l.tracing_level().to_string(),
            None => base.to_string(),
        };
        for (logger, level) in &self.logger_levels {
            // Logger names are tracing targets: `rustdds`, `ros2_client`, `cartpole::ros`.
            f.push_str(&format!(
                ",{}={}",
                logger.replace('.', "::"),
                level.tracing_level()
            ));
        }
        f
    }
}

static INSTALLED: OnceLock<RosArgs> = OnceLock::new();

/// Makes `ros` the process's ROS arguments (once, at start-up, as `rcl_init` takes them).
pub fn install(ros: RosArgs) -> Result<()> {
    INSTALLED
        .set(ros)
        .map_err(|_| anyhow!("the ROS arguments were installed twice"))
}

/// The process's ROS arguments; none (every default) unless [`install`] ran.
pub fn installed() -> &'static RosArgs {
    INSTALLED.get_or_init(RosArgs::default)
}

/// One node section of a params file: its node pattern and its parameters, in file order.
pub type NodeParams = (String, Vec<(String, ParamValue)>);

/// rcl's params file: per node (a key path ending in `ros__parameters`), its parameters with
/// nested keys joined by `.`.
pub fn parse_params_file(text: &str, path: &Path) -> Result<Vec<NodeParams>> {
    let docs = YamlLoader::load_from_str(text)
        .map_err(|e| anyhow!("{} is not YAML: {e}", path.display()))?;
    let mut out = Vec::new();
    for doc in &docs {
        collect_nodes(doc, String::new(), &mut out)
            .with_context(|| format!("in params file {}", path.display()))?;
    }
    if out.is_empty() {
        bail!(
            "{} has no `ros__parameters` section (rcl's format: `/ns/node:` then \
             `ros__parameters:`)",
            path.display()
        );
    }
    Ok(out)
}

fn key_text(k: &Yaml) -> Result<String> {
    match k {
        Yaml::String(s) => Ok(s.clone()),
        Yaml::Integer(i) => Ok(i.to_string()),
        Yaml::Boolean(b) => Ok(b.to_string()),
        other => bail!("key {other:?} is not a name"),
    }
}

fn collect_nodes(y: &Yaml, node_path: String, out: &mut Vec<NodeParams>) -> Result<()> {
    let Yaml::Hash(map) = y else {
        bail!(
            "expected a mapping under {node_path:?}, got {y:?} (rcl's format: `/ns/node:` then \
             `ros__parameters:` then the parameters)"
        );
    };
    for (k, v) in map {
        let k = key_text(k)?;
        if k == "ros__parameters" {
            let pattern = if node_path.is_empty() {
                bail!("`ros__parameters` must sit under a node name")
            } else {
                node_path.clone()
            };
            let mut params = Vec::new();
            flatten_params(v, String::new(), &mut params)
                .with_context(|| format!("parameters of {pattern}"))?;
            out.push((pattern, params));
        } else {
            let joined = format!("{}/{}", node_path, k.trim_matches('/'));
            collect_nodes(v, joined, out)?;
        }
    }
    Ok(())
}

fn flatten_params(y: &Yaml, prefix: String, out: &mut Vec<(String, ParamValue)>) -> Result<()> {
    match y {
        Yaml::Hash(map) => {
            for (k, v) in map {
                let k = key_text(k)?;
                let name = if prefix.is_empty() {
                    k
                } else {
                    format!("{prefix}.{k}")
                };
                flatten_params(v, name, out)?;
            }
            Ok(())
        }
        value => {
            out.push((
                prefix.clone(),
                ParamValue::from_yaml(value).with_context(|| prefix)?,
            ));
            Ok(())
        }
    }
}

/// Whether a params file's node key (`/rig1/camera_sim`, `/**`, `/*/camera_sim`) names the
/// node `fqn`: `*` is one name token, `**` any number of them.
pub fn node_pattern_matches(pattern: &str, fqn: &str) -> bool {
    fn go(p: &[&str], n: &[&str]) -> bool {
        match (p.first(), n.first()) {
            (None, None) => true,
            (Some(&"**"), _) => go(&p[1..], n) || (!n.is_empty() && go(p, &n[1..])),
            (Some(&"*"), Some(_)) => go(&p[1..], &n[1..]),
            (Some(a), Some(b)) if a == b => go(&p[1..], &n[1..]),
            _ => false,
        }
    }
    let split = |s: &str| -> Vec<String> {
        s.trim_matches('/')
            .split('/')
            .filter(|t| !t.is_empty())
            .map(str::to_string)
            .collect()
    };
    let (p, n) = (split(pattern), split(fqn));
    go(
        &p.iter().map(String::as_str).collect::<Vec<_>>(),
        &n.iter().map(String::as_str).collect::<Vec<_>>(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn split(args: &[&str]) -> Result<(Vec<String>, RosArgs)> {
        let (rest, ros) = RosArgs::split(args.iter().map(OsString::from).collect())?;
        Ok((
            rest.into_iter().map(|s| s.into_string().unwrap()).collect(),
            ros,
        ))
    }

    #[test]
    fn ros_sections_come_out_and_the_rest_stays_in_order() {
        let (rest, ros) = split(&[
            "cartpole",
            "node",
            "camera-sim",
            "--rate-hz",
            "20",
            "--ros-args",
            "-r",
            "__ns:=/rig2",
            "-p",
            "lockstep:=true",
            "--",
            "--seed",
            "3",
            "--ros-args",
            "--log-level",
            "debug",
        ])
        .unwrap();
        assert_eq!(
            rest,
            [
                "cartpole",
                "node",
                "camera-sim",
                "--rate-hz",
                "20",
                "--seed",
                "3"
            ]
        );
        assert_eq!(ros.identity("camera_sim").unwrap().namespace, "/rig2");
        assert_eq!(
            ros.params,
            [Rule {
                node: None,
                value: ("lockstep".into(), ParamValue::Bool(true))
            }]
        );
        assert_eq!(ros.log_level, Some(LogLevel::Debug));
    }

    #[test]
    fn values_are_typed_as_yaml() {
        let p = |s| ParamValue::parse(s).unwrap();
        assert_eq!(p("true"), ParamValue::Bool(true));
        assert_eq!(p("30"), ParamValue::Integer(30));
        assert_eq!(p("-2.5"), ParamValue::Double(-2.5));
        assert_eq!(p("ekf"), ParamValue::String("ekf".into()));
        assert_eq!(p("'true'"), ParamValue::String("true".into()));
        assert_eq!(p("[10, 50, 3.14, 100]").flag_text(), "10,50,3.14,100");
        assert_eq!(p("[1, 2]"), ParamValue::IntegerArray(vec![1, 2]));
        assert!(ParamValue::parse("[1, true]").is_err(), "mixed types");
        assert_eq!(p("[1.0, 2.5]"), ParamValue::DoubleArray(vec![1.0, 2.5]));
        assert_eq!(p("[a, b]").flag_text(), "a,b");
        assert!(ParamValue::parse("[]").is_err());
    }

    #[test]
    fn node_rules_beat_process_rules_and_remaps_follow_the_node() {
        let (_, ros) = split(&[
            "x",
            "--ros-args",
            "-r",
            "__ns:=/rig1",
            "-r",
            "estimator:__node:=est2",
            "-r",
            "estimator:image_raw:=/camera/image",
            "-r",
            "camera_sim:__ns:=/sim",
            "-p",
            "estimator:max_image_pixels:=100",
            "-p",
            "rate_hz:=20.0",
        ])
        .unwrap();
        let est = ros.identity("estimator").unwrap();
        assert_eq!(est.fully_qualified_name(), "/rig1/est2");
        assert_eq!(est.resolve("image_raw").unwrap(), "/camera/image");
        let cam = ros.identity("camera_sim").unwrap();
        assert_eq!(cam.fully_qualified_name(), "/sim/camera_sim");
        assert_eq!(cam.resolve("image_raw").unwrap(), "/sim/image_raw");
        let names = |node| -> Vec<String> {
            ros.parameters_for(node, "/x")
                .unwrap()
                .into_iter()
                .map(|(n, _)| n)
                .collect()
        };
        assert_eq!(names("estimator"), ["max_image_pixels", "rate_hz"]);
        assert_eq!(names("camera_sim"), ["rate_hz"]);
    }

    #[test]
    fn bad_ros_arguments_are_refused_by_name() {
        for (args, says) in [
            (&["--ros-args", "-r", "image_raw"][..], "NAME:=VALUE"),
            (&["--ros-args", "-r", "__ns:=rig1"][..], "absolute"),
            (
                &["--ros-args", "-r", "__node:=my-node"][..],
                "bad node name",
            ),
            (&["--ros-args", "-r", "a//b:=c"][..], "bad topic name"),
            (&["--ros-args", "-p"][..], "needs a value"),
            (&["--ros-args", "-p", "x:=[1, true]"][..], "one type"),
            (
                &["--ros-args", "--log-level", "loud"][..],
                "unknown log level",
            ),
            (
                &["--ros-args", "-e", "no_slash"][..],
                "-e \"no_slash\": bad namespace",
            ),
            (&["--ros-args", "--frobnicate"][..], "unknown ROS argument"),
        ] {
            let e = format!("{:#}", split(args).unwrap_err());
            assert!(e.contains(says), "{args:?}: {e}");
        }
    }

    #[test]
    fn params_files_match_nodes_with_wildcards_and_flatten_nested_keys() {
        let text = "\
/**:
  ros__parameters:
    rate_hz: 15.0
/rig1/camera_sim:
  ros__parameters:
    rate_hz: 20.0
    guard:
      max_input_rate_hz: 500
rig2:
  camera_sim:
    ros__parameters:
      lockstep: true
/*/estimator:
  ros__parameters:
    filter: none
";
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.yaml");
        std::fs::write(&path, text).unwrap();
        let ros = RosArgs {
            params_files: vec![path.clone()],
            params: vec![Rule {
                node: None,
                value: ("rate_hz".into(), ParamValue::Double(25.0)),
            }],
            ..RosArgs::default()
        };
        let got = |node, fqn| ros.parameters_for(node, fqn).unwrap();
        assert_eq!(
            got("camera_sim", "/rig1/camera_sim"),
            [
                ("rate_hz".into(), ParamValue::Double(15.0)),
                ("rate_hz".into(), ParamValue::Double(20.0)),
                ("guard.max_input_rate_hz".into(), ParamValue::Integer(500)),
                ("rate_hz".into(), ParamValue::Double(25.0)),
            ]
        );
        assert!(
            got("camera_sim", "/rig2/camera_sim")
                .contains(&("lockstep".into(), ParamValue::Bool(true)))
        );
        assert!(
            got("estimator", "/rig1/estimator")
                .contains(&("filter".into(), ParamValue::String("none".into())))
        );
        assert!(
            !got("estimator", "/a/b/estimator")
                .iter()
                .any(|(n, _)| n == "filter")
        );
        assert!(node_pattern_matches("/**", "/cartpole/controller"));
        assert!(node_pattern_matches("/**/controller", "/controller"));
        assert!(!node_pattern_matches("/*/controller", "/controller"));

        std::fs::write(&path, "camera_sim:\n  rate_hz: 3\n").unwrap();
        assert!(
            format!(
                "{:#}",
                ros.parameters_for("camera_sim", "/camera_sim").unwrap_err()
            )
            .contains("ros__parameters")
        );
    }

    #[test]
    fn log_levels_become_a_tracing_filter() {
        let (_, ros) = split(&[
            "x",
            "--ros-args",
            "--log-level",
            "WARN",
            "--log-level",
            "rustdds:=debug",
        ])
        .unwrap();
        assert_eq!(ros.log_filter("info"), "warn,rustdds=debug");
        assert_eq!(
            RosArgs::default().log_filter("info,x=debug"),
            "info,x=debug"
        );
    }
}
