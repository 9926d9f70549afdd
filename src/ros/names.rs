//! ROS 2 names as rcl resolves them: a node's name and namespace, and a topic name expanded
//! against them (absolute `/a/b`, relative `b` under the namespace, private `~/b` under the node)
//! and then remapped (`--ros-args -r from:=to`, the first matching rule wins). ros2-client does
//! none of this for us: it takes a namespace and a name, and resolves relative names itself
//! only against the namespace, without remapping. Every node resolves its topics here so that
//! `__ns:=/rig2` moves all of them and a remap sees the same name a ROS tool shows.

use anyhow::{Result, bail};

/// The namespace our nodes run under unless `-r __ns:=...` says otherwise.
pub const DEFAULT_NAMESPACE: &str = "/cartpole";

/// A node name: letters, digits and underscores, not starting with a digit (rmw's rule).
pub fn validate_node_name(name: &str) -> Result<()> {
    if !is_token(name) {
        bail!("bad node name {name:?}: letters, digits and '_' only, not starting with a digit");
    }
    Ok(())
}

/// A namespace: `/` or absolute tokens joined by `/`, without a trailing `/`.
pub fn validate_namespace(ns: &str) -> Result<()> {
    if ns == "/" {
        return Ok(());
    }
    let Some(rest) = ns.strip_prefix('/') else {
        bail!("bad namespace {ns:?}: it must be absolute (start with '/')");
    };
    if !rest.split('/').all(is_token) {
        bail!(
            "bad namespace {ns:?}: tokens of letters, digits and '_' joined by '/', none \
             starting with a digit, no trailing '/'"
        );
    }
    Ok(())
}

fn is_token(t: &str) -> bool {
    let mut chars = t.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn join(ns: &str, rest: &str) -> String {
    if ns == "/" {
        format!("/{rest}")
    } else {
        format!("{ns}/{rest}")
    }
}

/// `name` as an absolute topic name for a node `node` in namespace `ns` (rcl's expansion,
/// `{node}` and `{ns}` substitutions included), checked against rcl's topic-name rules.
pub fn expand(name: &str, ns: &str, node: &str) -> Result<String> {
    let substituted = name
        .replace("{node}", node)
        .replace("{namespace}", ns)
        .replace("{ns}", ns);
    let full = if substituted.starts_with('/') {
        substituted
    } else if substituted == "~" {
        join(ns, node)
    } else if let Some(rest) = substituted.strip_prefix("~/") {
        join(&join(ns, node), rest)
    } else {
        join(ns, &substituted)
    };
    let tokens = full.strip_prefix('/').unwrap_or(&full);
    if tokens.is_empty() || !tokens.split('/').all(is_token) {
        bail!(
            "bad topic name {name:?} (as {full:?}): tokens of letters, digits and '_' joined by \
             '/', none starting with a digit, no empty token"
        );
    }
    Ok(full)
}

/// A node's resolved identity: its name, namespace, and the topic remaps that apply to it
/// (both sides already expanded).
#[derive(Debug, Clone, PartialEq)]
pub struct NodeIdentity {
    pub name: String,
    pub namespace: String,
    remaps: Vec<(String, String)>,
}

impl NodeIdentity {
    /// `remaps` as written (`from`, `to`), expanded against this node's name and namespace.
    pub fn new(name: &str, namespace: &str, remaps: &[(String, String)]) -> Result<Self> {
        validate_node_name(name)?;
        validate_namespace(namespace)?;
        let remaps = remaps
            .iter()
            .map(|(from, to)| Ok((expand(from, namespace, name)?, expand(to, namespace, name)?)))
            .collect::<Result<_>>()?;
        Ok(Self {
            name: name.to_string(),
            namespace: namespace.to_string(),
            remaps,
        })
    }

    /// `/ns/name`, as `ros2 node list` shows it.
    pub fn fully_qualified_name(&self) -> String {
        join(&self.namespace, &self.name)
    }

    /// The absolute name this node uses for `topic`: expanded, then the first matching remap.
    pub fn resolve(&self, topic: &str) -> Result<String> {
        let full = expand(topic, &self.namespace, &self.name)?;
        Ok(self
            .remaps
            .iter()
            .find(|(from, _)| *from == full)
            .map_or(full, |(_, to)| to.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_expand_as_rcl_expands_them() {
        let e = |n| expand(n, "/rig1", "camera_sim");
        assert_eq!(e("image_raw").unwrap(), "/rig1/image_raw");
        assert_eq!(e("/diagnostics").unwrap(), "/diagnostics");
        assert_eq!(e("~/status").unwrap(), "/rig1/camera_sim/status");
        assert_eq!(e("~").unwrap(), "/rig1/camera_sim");
        assert_eq!(e("{node}/info").unwrap(), "/rig1/camera_sim/info");
        assert_eq!(expand("image_raw", "/", "x").unwrap(), "/image_raw");
        for bad in ["", "/", "a//b", "a/", "9lives", "a-b", "a b", "~x"] {
            assert!(e(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn node_names_and_namespaces_follow_rmw_rules() {
        assert!(validate_node_name("camera_sim").is_ok());
        for bad in ["", "1cam", "cam-sim", "cam/sim"] {
            assert!(validate_node_name(bad).is_err(), "{bad:?}");
        }
        for good in ["/", "/rig1", "/lab/rig_2"] {
            assert!(validate_namespace(good).is_ok(), "{good:?}");
        }
        for bad in ["rig1", "/rig1/", "//", "/2rig", "/rig-1"] {
            assert!(validate_namespace(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_first_matching_remap_wins_on_expanded_names() {
        let remaps = [
            (
                "image_raw".to_string(),
                "/camera/color/image_raw".to_string(),
            ),
            ("/rig1/image_raw".to_string(), "/never".to_string()),
            ("~/debug".to_string(), "debug".to_string()),
        ];
        let id = NodeIdentity::new("estimator", "/rig1", &remaps).unwrap();
        assert_eq!(id.fully_qualified_name(), "/rig1/estimator");
        assert_eq!(id.resolve("image_raw").unwrap(), "/camera/color/image_raw");
        assert_eq!(
            id.resolve("/rig1/image_raw").unwrap(),
            "/camera/color/image_raw"
        );
        assert_eq!(id.resolve("~/debug").unwrap(), "/rig1/debug");
        assert_eq!(id.resolve("action").unwrap(), "/rig1/action");
        assert_eq!(
            NodeIdentity::new("controller", DEFAULT_NAMESPACE, &[])
                .unwrap()
                .resolve("action")
                .unwrap(),
            "/cartpole/action"
        );
    }
}
