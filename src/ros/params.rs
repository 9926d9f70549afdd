//! A node's settings as ROS parameters, served the way `ros2 param` and rclpy expect
//! (rcl_interfaces' six parameter services and `/parameter_events`).
//!
//! Not ros2-client's own parameter services: those describe every parameter from its value
//! alone (no description, range or read-only flag). Here every flag of the node is a parameter
//! named after it (`--max-image-pixels` is `max_image_pixels`), described by the flag's help,
//! read-only unless the node says it can take a change while running; those carry a range
//! and a check, and a value outside them is refused with the reason, changing nothing. An
//! accepted change goes to the node through a channel, and out as a `ParameterEvent`.

use std::collections::BTreeMap;

use anyhow::Result;
use ros2_client::builtin_interfaces::Time;
use ros2_client::parameters::raw;
use ros2_client::rcl_interfaces as rcl;
use serde::Serialize;
use tokio::sync::mpsc;

use super::context::{RosNode, release_paced};
use super::middleware::{Publisher, Server};
use super::qos;
use super::ros_args::ParamValue;

/// A numeric range a live parameter must stay in (inclusive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Range {
    Integer(i64, i64),
    Double(f64, f64),
}

/// Checks a new value beyond its type and range; `Err` is the reason shown to the caller.
pub type Check = Box<dyn Fn(&ParamValue) -> Result<(), String> + Send + Sync>;

struct Declared {
    value: Option<ParamValue>,
    description: String,
    constraints: String,
    live: Option<(Option<Range>, Check)>,
}

/// An accepted change, for the node to apply.
#[derive(Debug, Clone, PartialEq)]
pub struct Change {
    pub name: String,
    pub value: ParamValue,
}

/// No check beyond type and range.
pub fn any_value() -> Check {
    Box::new(|_| Ok(()))
}

/// The value must name one of `E`'s choices.
pub fn one_of<E: clap::ValueEnum>() -> Check {
    Box::new(|v| match v {
        ParamValue::String(s) => E::from_str(s, false).map(|_| ()),
        other => Err(format!("expected one of the named choices, got {other:?}")),
    })
}

/// The node's parameters: every flag of its config, read-only unless made [`live`].
///
/// [`live`]: ParameterTable::live
pub struct ParameterTable {
    node: String,
    params: BTreeMap<String, Declared>,
}

fn from_json(v: &serde_json::Value) -> Option<ParamValue> {
    use serde_json::Value as J;
    Some(match v {
        J::Bool(b) => ParamValue::Bool(*b),
        J::Number(n) if n.is_i64() => ParamValue::Integer(n.as_i64()?),
        J::Number(n) if n.is_u64() => ParamValue::Integer(i64::try_from(n.as_u64()?).ok()?),
        J::Number(n) => ParamValue::Double(n.as_f64()?),
        J::String(s) => ParamValue::String(s.clone()),
        J::Array(items) if items.iter().all(|i| i.is_number()) => {
            ParamValue::DoubleArray(items.iter().filter_map(|i| i.as_f64()).collect())
        }
        J::Array(items) if items.iter().all(|i| i.is_string()) => ParamValue::StringArray(
            items
                .iter()
                .filter_map(|i| i.as_str().map(str::to_string))
                .collect(),
        ),
        _ => return None,
    })
}

fn type_code(v: Option<&ParamValue>) -> u8 {
    match v {
        None => raw::ParameterType::NOT_SET,
        Some(ParamValue::Bool(_)) => raw::ParameterType::BOOL,
        Some(ParamValue::Integer(_)) => raw::ParameterType::INTEGER,
        Some(ParamValue::Double(_)) => raw::ParameterType::DOUBLE,
        Some(ParamValue::String(_)) => raw::ParameterType::STRING,
        Some(ParamValue::BoolArray(_)) => raw::ParameterType::BOOL_ARRAY,
        Some(ParamValue::IntegerArray(_)) => raw::ParameterType::INTEGER_ARRAY,
        Some(ParamValue::DoubleArray(_)) => raw::ParameterType::DOUBLE_ARRAY,
        Some(ParamValue::StringArray(_)) => raw::ParameterType::STRING_ARRAY,
    }
}

/// Our value as the wire's `ParameterValue`.
pub fn to_raw(v: Option<&ParamValue>) -> raw::ParameterValue {
    let mut r = raw::ParameterValue {
        ptype: type_code(v),
        boolean_value: false,
        int_value: 0,
        double_value: 0.0,
        string_value: String::new(),
        byte_array: vec![],
        bool_array: vec![],
        int_array: vec![],
        double_array: vec![],
        string_array: vec![],
    };
    match v {
        None => {}
        Some(ParamValue::Bool(b)) => r.boolean_value = *b,
        Some(ParamValue::Integer(i)) => r.int_value = *i,
        Some(ParamValue::Double(d)) => r.double_value = *d,
        Some(ParamValue::String(s)) => r.string_value = s.clone(),
        Some(ParamValue::BoolArray(a)) => r.bool_array = a.clone(),
        Some(ParamValue::IntegerArray(a)) => r.int_array = a.clone(),
        Some(ParamValue::DoubleArray(a)) => r.double_array = a.clone(),
        Some(ParamValue::StringArray(a)) => r.string_array = a.clone(),
    }
    r
}

/// The wire's `ParameterValue` as ours (`None`: NOT_SET, or a byte array, which we never use).
pub fn from_raw(r: &raw::ParameterValue) -> Option<ParamValue> {
    Some(match r.ptype {
        raw::ParameterType::BOOL => ParamValue::Bool(r.boolean_value),
        raw::ParameterType::INTEGER => ParamValue::Integer(r.int_value),
        raw::ParameterType::DOUBLE => ParamValue::Double(r.double_value),
        raw::ParameterType::STRING => ParamValue::String(r.string_value.clone()),
        raw::ParameterType::BOOL_ARRAY => ParamValue::BoolArray(r.bool_array.clone()),
        raw::ParameterType::INTEGER_ARRAY => ParamValue::IntegerArray(r.int_array.clone()),
        raw::ParameterType::DOUBLE_ARRAY => ParamValue::DoubleArray(r.double_array.clone()),
        raw::ParameterType::STRING_ARRAY => ParamValue::StringArray(r.string_array.clone()),
        _ => return None,
    })
}

impl ParameterTable {
    /// Every flag of `T` as a read-only parameter holding `cfg`'s value (flags whose value is
    /// unset are declared NOT_SET), described by the flag's help; plus rcl's `use_sim_time`.
    pub fn from_config<T: clap::Args + Serialize>(node: &str, cfg: &T) -> Result<Self> {
        let values = serde_json::to_value(cfg)?;
        let command = T::augment_args(clap::Command::new("node"));
        let mut params = BTreeMap::new();
        for arg in command.get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            let name = long.replace('-', "_");
            let help = arg
                .get_long_help()
                .or(arg.get_help())
                .map(|h| h.to_string())
                .unwrap_or_default();
            let choices: Vec<String> = arg
                .get_possible_values()
                .iter()
                .map(|p| p.get_name().to_string())
                .collect();
            params.insert(
                name.clone(),
                Declared {
                    value: values.get(&name).and_then(from_json),
                    description: format!("--{long}: {help}"),
                    constraints: if choices.is_empty() {
                        String::new()
                    } else {
                        format!("one of: {}", choices.join(", "))
                    },
                    live: None,
                },
            );
        }
        params.entry("use_sim_time".into()).or_insert(Declared {
            value: Some(ParamValue::Bool(false)),
            description: "rcl's simulated-clock switch; this node follows no simulated \
                              clock"
                .into(),
            constraints: String::new(),
            live: None,
        });
        Ok(Self {
            node: node.to_string(),
            params,
        })
    }

    /// Lets `name` change while the node runs: within `range` (if any) and passing `check`.
    pub fn live(mut self, name: &str, range: Option<Range>, check: Check) -> Self {
        let p = self
            .params
            .get_mut(name)
            .unwrap_or_else(|| panic!("live parameter {name} is no flag of the node"));
        if let Some(r) = range {
            p.constraints = match r {
                Range::Integer(a, b) => format!("{a} to {b}"),
                Range::Double(a, b) => format!("{a} to {b}"),
            } + &if p.constraints.is_empty() {
                String::new()
            } else {
                format!("; {}", p.constraints)
            };
        }
        p.live = Some((range, check));
        self
    }

    pub fn names(&self) -> Vec<String> {
        self.params.keys().cloned().collect()
    }

    pub fn get(&self, name: &str) -> Option<&ParamValue> {
        self.params.get(name).and_then(|p| p.value.as_ref())
    }

    fn describe(&self, name: &str) -> raw::ParameterDescriptor {
        let p = self.params.get(name);
        let (float_range, int_range) = match p.and_then(|p| p.live.as_ref()).and_then(|l| l.0) {
            Some(Range::Double(a, b)) => (
                vec![raw::FloatingPointRange {
                    from_value: a,
                    to_value: b,
                    step: 0.0,
                }],
                vec![],
            ),
            Some(Range::Integer(a, b)) => (
                vec![],
                vec![raw::IntegerRange {
                    from_value: a,
                    to_value: b,
                    step: 0,
                }],
            ),
            None => (vec![], vec![]),
        };
        raw::ParameterDescriptor {
            name: name.to_string(),
            r#type: type_code(p.and_then(|p| p.value.as_ref())),
            description: p.map_or_else(
                || "not a parameter of this node".into(),
                |p| p.description.clone(),
            ),
            additional_constraints: p.map(|p| p.constraints.clone()).unwrap_or_default(),
            read_only: p.is_none_or(|p| p.live.is_none()),
            dynamic_typing: false,
            floating_point_range: float_range,
            integer_range: int_range,
        }
    }

    /// Whether `value` may become `name`'s value: the value as it is stored, or the reason.
    pub fn check(&self, name: &str, value: Option<&ParamValue>) -> Result<ParamValue, String> {
        let p = self
            .params
            .get(name)
            .ok_or_else(|| format!("{} has no parameter {name:?}", self.node))?;
        let Some((range, check)) = &p.live else {
            return Err(format!(
                "{name} is read-only: it takes effect at start-up (--ros-args -p {name}:=...)"
            ));
        };
        let Some(value) = value else {
            return Err(format!("{name} cannot be unset"));
        };
        // A double parameter takes an integer, as rclpy's callers often send one.
        let value = &match (p.value.as_ref(), value) {
            (Some(ParamValue::Double(_)), ParamValue::Integer(i)) => ParamValue::Double(*i as f64),
            _ => value.clone(),
        };
        if type_code(Some(value)) != type_code(p.value.as_ref()) {
            return Err(format!(
                "{name} is of type {}, not {}",
                type_code(p.value.as_ref()),
                type_code(Some(value))
            ));
        }
        match (range, value) {
            (Some(Range::Double(a, b)), ParamValue::Double(v)) if !(*a..=*b).contains(v) => {
                return Err(format!("{name} = {v} is outside {a} to {b}"));
            }
            (Some(Range::Integer(a, b)), ParamValue::Integer(v)) if !(*a..=*b).contains(v) => {
                return Err(format!("{name} = {v} is outside {a} to {b}"));
            }
            _ => {}
        }
        check(value)?;
        Ok(value.clone())
    }

    /// Checks and stores every change, or none if one fails (the atomic set).
    pub fn set_all(
        &mut self,
        changes: &[(String, Option<ParamValue>)],
    ) -> Result<Vec<Change>, String> {
        let checked = changes
            .iter()
            .map(|(name, value)| {
                Ok(Change {
                    name: name.clone(),
                    value: self.check(name, value.as_ref())?,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        for c in &checked {
            self.params.get_mut(&c.name).expect("checked").value = Some(c.value.clone());
        }
        Ok(checked)
    }

    fn list(&self, prefixes: &[String]) -> rcl::ListParametersResult {
        let names = self
            .params
            .keys()
            .filter(|n| {
                prefixes.is_empty()
                    || prefixes
                        .iter()
                        .any(|p| *n == p || n.starts_with(&format!("{p}.")))
            })
            .cloned()
            .collect();
        rcl::ListParametersResult {
            names,
            prefixes: vec![],
        }
    }
}

fn raw_parameter(name: &str, value: &ParamValue) -> raw::Parameter {
    raw::Parameter {
        name: name.to_string(),
        value: to_raw(Some(value)),
    }
}

fn event(
    node: &str,
    new: Vec<raw::Parameter>,
    changed: Vec<raw::Parameter>,
) -> raw::ParameterEvent {
    raw::ParameterEvent {
        stamp: Time::now(),
        node: node.to_string(),
        new_parameters: new,
        changed_parameters: changed,
        deleted_parameters: vec![],
    }
}

/// The parameter services of one node, answering until dropped.
pub struct ParameterServices {
    task: tokio::task::JoinHandle<()>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Drop for ParameterServices {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl ParameterServices {
    /// Stops the services and drops their endpoints; call it before the node closes, as for
    /// every publisher and subscription (endpoints dropped after their participant make
    /// RustDDS log "Cannot remove Writer/Reader GUID" errors).
    pub async fn close(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        let _ = (&mut self.task).await;
    }
}

impl ParameterServices {
    /// Serves `table` on `ros` (`<node>/get_parameters` and the rest) and announces every
    /// parameter on `/parameter_events`; accepted changes arrive on the receiver.
    pub fn start(
        ros: &mut RosNode,
        mut table: ParameterTable,
    ) -> Result<(Self, mpsc::Receiver<Change>)> {
        let fqn = ros.fully_qualified_name();
        let log_as = ros.code_name().to_string();
        let q = qos::services();
        macro_rules! server {
            ($name:literal, $ty:literal) => {
                ros.server(
                    &format!("{fqn}/{}", $name),
                    ("rcl_interfaces", $ty),
                    q.clone(),
                )?
            };
        }
        let get: Server<rcl::GetParametersRequest, rcl::GetParametersResponse> =
            server!("get_parameters", "GetParameters");
        let types: Server<rcl::GetParameterTypesRequest, rcl::GetParameterTypesResponse> =
            server!("get_parameter_types", "GetParameterTypes");
        let set: Server<rcl::SetParametersRequest, rcl::SetParametersResponse> =
            server!("set_parameters", "SetParameters");
        let set_atomic: Server<rcl::SetParametersRequest, rcl::SetParametersAtomicallyResponse> =
            server!("set_parameters_atomically", "SetParametersAtomically");
        let list: Server<rcl::ListParametersRequest, rcl::ListParametersResponse> =
            server!("list_parameters", "ListParameters");
        let describe: Server<rcl::DescribeParametersRequest, rcl::DescribeParametersResponse> =
            server!("describe_parameters", "DescribeParameters");
        let events = ros.publisher::<raw::ParameterEvent>(
            "/parameter_events",
            ("rcl_interfaces", "ParameterEvent"),
            qos::parameter_events(),
        )?;
        let (tx, rx) = mpsc::channel(16);
        let (stop, mut stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let declared: Vec<raw::Parameter> = table
                .names()
                .iter()
                .filter_map(|n| table.get(n).map(|v| raw_parameter(n, v)))
                .collect();
            let _ = events.async_publish(event(&fqn, declared, vec![])).await;
            loop {
                // Each arm answers one request; a failed reply (the caller left) is nothing
                // to stop for.
                tokio::select! {
                    Ok((id, req)) = get.async_receive_request() => {
                        let values = req.names.iter().map(|n| to_raw(table.get(n))).collect();
                        let _ = get.async_send_response(id, rcl::GetParametersResponse { values }).await;
                    }
                    Ok((id, req)) = types.async_receive_request() => {
                        let values = req.names.iter().map(|n| type_code(table.get(n))).collect();
                        let _ = types.async_send_response(id, rcl::GetParameterTypesResponse { values }).await;
                    }
                    Ok((id, req)) = list.async_receive_request() => {
                        let result = table.list(&req.prefixes);
                        let _ = list.async_send_response(id, rcl::ListParametersResponse { result }).await;
                    }
                    Ok((id, req)) = describe.async_receive_request() => {
                        let values = req.names.iter().map(|n| table.describe(n)).collect();
                        let _ = describe.async_send_response(id, rcl::DescribeParametersResponse { values }).await;
                    }
                    Ok((id, req)) = set.async_receive_request() => {
                        let mut results = Vec::new();
                        let mut changed = Vec::new();
                        for p in &req.parameter {
                            let result = table.set_all(&[(p.name.clone(), from_raw(&p.value))]);
                            results.push(reply(&log_as, &result));
                            changed.extend(result.unwrap_or_default());
                        }
                        announce(&fqn, &log_as, changed, &tx, &events).await;
                        let _ = set.async_send_response(id, rcl::SetParametersResponse { results }).await;
                    }
                    Ok((id, req)) = set_atomic.async_receive_request() => {
                        let all: Vec<_> = req.parameter.iter().map(|p| (p.name.clone(), from_raw(&p.value))).collect();
                        let result = table.set_all(&all);
                        let reply = reply(&log_as, &result);
                        announce(&fqn, &log_as, result.unwrap_or_default(), &tx, &events).await;
                        let _ = set_atomic.async_send_response(id, rcl::SetParametersAtomicallyResponse { result: reply }).await;
                    }
                    _ = &mut stopped => break,
                }
            }
            release_paced(vec![
                Box::new(get),
                Box::new(types),
                Box::new(set),
                Box::new(set_atomic),
                Box::new(list),
                Box::new(describe),
                Box::new(events),
            ])
            .await;
        });
        Ok((
            Self {
                task,
                stop: Some(stop),
            },
            rx,
        ))
    }
}

fn reply(log_as: &str, result: &Result<Vec<Change>, String>) -> raw::SetParametersResult {
    match result {
        Ok(_) => raw::SetParametersResult {
            successful: true,
            reason: String::new(),
        },
        Err(reason) => {
            tracing::warn!(node = log_as, "parameter change refused: {reason}");
            raw::SetParametersResult {
                successful: false,
                reason: reason.clone(),
            }
        }
    }
}

async fn announce(
    node: &str,
    log_as: &str,
    changes: Vec<Change>,
    tx: &mpsc::Sender<Change>,
    events: &Publisher<raw::ParameterEvent>,
) {
    if changes.is_empty() {
        return;
    }
    let changed = changes
        .iter()
        .map(|c| raw_parameter(&c.name, &c.value))
        .collect();
    for c in changes {
        tracing::info!(
            node = log_as,
            "parameter {} = {}",
            c.name,
            c.value.flag_text()
        );
        let _ = tx.send(c).await;
    }
    let _ = events.async_publish(event(node, vec![], changed)).await;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(clap::Args, Serialize)]
    struct Cfg {
        /// Frames per second.
        #[arg(long, default_value_t = 30.0)]
        rate: f64,
        /// Pixels at most.
        #[arg(long, default_value_t = 100)]
        max_pixels: u64,
        #[arg(long)]
        camera: Option<String>,
        #[arg(long)]
        lockstep: bool,
    }

    fn table() -> ParameterTable {
        let cfg = Cfg {
            rate: 30.0,
            max_pixels: 100,
            camera: None,
            lockstep: false,
        };
        ParameterTable::from_config("/cartpole/x", &cfg)
            .unwrap()
            .live(
                "rate",
                Some(Range::Double(1.0, 240.0)),
                Box::new(|_| Ok(())),
            )
            .live(
                "max_pixels",
                None,
                Box::new(|v| match v {
                    ParamValue::Integer(i) if *i % 2 == 0 => Ok(()),
                    _ => Err("must be even".into()),
                }),
            )
    }

    #[test]
    fn every_flag_is_a_described_parameter() {
        let t = table();
        assert_eq!(
            t.names(),
            ["camera", "lockstep", "max_pixels", "rate", "use_sim_time"]
        );
        assert_eq!(t.get("rate"), Some(&ParamValue::Double(30.0)));
        assert_eq!(t.get("max_pixels"), Some(&ParamValue::Integer(100)));
        assert_eq!(t.get("camera"), None);
        let d = t.describe("rate");
        assert_eq!(d.description, "--rate: Frames per second");
        assert!(!d.read_only);
        assert_eq!(d.floating_point_range[0].to_value, 240.0);
        assert!(t.describe("lockstep").read_only);
        assert_eq!(t.describe("lockstep").r#type, raw::ParameterType::BOOL);
        assert_eq!(t.describe("camera").r#type, raw::ParameterType::NOT_SET);
    }

    #[test]
    fn changes_are_checked_and_all_or_nothing() {
        let mut t = table();
        let set =
            |t: &mut ParameterTable, n: &str, v: ParamValue| t.set_all(&[(n.into(), Some(v))]);
        assert!(
            set(&mut t, "rate", ParamValue::Double(500.0))
                .unwrap_err()
                .contains("outside 1 to 240")
        );
        assert!(
            set(&mut t, "rate", ParamValue::String("fast".into()))
                .unwrap_err()
                .contains("type")
        );
        assert!(
            set(&mut t, "lockstep", ParamValue::Bool(true))
                .unwrap_err()
                .contains("read-only")
        );
        assert!(
            set(&mut t, "nope", ParamValue::Bool(true))
                .unwrap_err()
                .contains("no parameter")
        );
        assert!(
            set(&mut t, "max_pixels", ParamValue::Integer(3))
                .unwrap_err()
                .contains("even")
        );
        assert_eq!(
            t.get("rate"),
            Some(&ParamValue::Double(30.0)),
            "nothing changed"
        );
        // An integer for a double parameter is taken as the double.
        assert_eq!(
            set(&mut t, "rate", ParamValue::Integer(20)).unwrap(),
            [Change {
                name: "rate".into(),
                value: ParamValue::Double(20.0)
            }]
        );
        let both = [
            ("rate".to_string(), Some(ParamValue::Double(10.0))),
            ("max_pixels".to_string(), Some(ParamValue::Integer(7))),
        ];
        assert!(t.set_all(&both).is_err());
        assert_eq!(
            t.get("rate"),
            Some(&ParamValue::Double(20.0)),
            "the atomic set changed nothing"
        );
    }

    #[test]
    fn wire_values_round_trip() {
        for v in [
            ParamValue::Bool(true),
            ParamValue::Integer(-3),
            ParamValue::Double(2.5),
            ParamValue::String("ekf".into()),
            ParamValue::DoubleArray(vec![1.0, 2.0]),
            ParamValue::StringArray(vec!["a".into()]),
        ] {
            assert_eq!(from_raw(&to_raw(Some(&v))), Some(v));
        }
        assert_eq!(from_raw(&to_raw(None)), None);
    }
}
