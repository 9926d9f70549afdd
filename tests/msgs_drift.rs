//! The Rust message structs must match `msgs/msg/*.msg` (and `sensor_msgs/Image`) field for
//! field: plain CDR is positional, so a renamed, reordered, retyped, added or dropped field
//! breaks the wire. The test parses each `.msg`, encodes a message from that schema with the
//! values of the Rust struct's fields (looked up by name), and compares bytes with what the
//! Rust struct serialises to.

use byteorder::{LittleEndian, WriteBytesExt};
use cartpole::ros::msgs::{CartPoleAction, CartPoleState, Header, Image, Time};
use serde_json::Value;

/// (type, name) of each field, constants skipped.
fn parse_msg(text: &str) -> Vec<(String, String)> {
    text.lines()
        .map(|l| l.split('#').next().unwrap().trim())
        .filter(|l| !l.is_empty())
        .filter_map(|l| {
            let mut parts = l.split_whitespace();
            let (ty, name) = (parts.next()?, parts.next()?);
            (!name.contains('=') && !l.contains('=')).then(|| (ty.to_string(), name.to_string()))
        })
        .collect()
}

fn schema(ty: &str) -> Vec<(String, String)> {
    match ty {
        "std_msgs/Header" => parse_msg("builtin_interfaces/Time stamp\nstring frame_id"),
        "builtin_interfaces/Time" => parse_msg("int32 sec\nuint32 nanosec"),
        // sensor_msgs/msg/Image.msg, as ROS 2 defines it.
        "sensor_msgs/Image" => parse_msg(
            "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
             uint8 is_bigendian\nuint32 step\nuint8[] data",
        ),
        other => {
            let name = other.strip_prefix("cartpole_msgs/").unwrap_or(other);
            let path = format!("{}/msgs/msg/{name}.msg", env!("CARGO_MANIFEST_DIR"));
            parse_msg(&std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}")))
        }
    }
}

struct Cdr(Vec<u8>);

impl Cdr {
    fn align(&mut self, n: usize) {
        while !self.0.len().is_multiple_of(n) {
            self.0.push(0);
        }
    }

    fn primitive(&mut self, ty: &str, v: &Value) {
        let num = || v.as_f64().unwrap_or_else(|| panic!("{ty} field holds {v}"));
        match ty {
            "uint8" | "byte" => self.0.push(num() as u8),
            "uint32" => {
                self.align(4);
                self.0.write_u32::<LittleEndian>(num() as u32).unwrap()
            }
            "int32" => {
                self.align(4);
                self.0.write_i32::<LittleEndian>(num() as i32).unwrap()
            }
            "uint64" => {
                self.align(8);
                self.0
                    .write_u64::<LittleEndian>(v.as_u64().unwrap())
                    .unwrap()
            }
            "float64" => {
                self.align(8);
                self.0.write_f64::<LittleEndian>(num()).unwrap()
            }
            "string" => {
                let s = v
                    .as_str()
                    .unwrap_or_else(|| panic!("string field holds {v}"));
                self.align(4);
                self.0
                    .write_u32::<LittleEndian>(s.len() as u32 + 1)
                    .unwrap();
                self.0.extend_from_slice(s.as_bytes());
                self.0.push(0);
            }
            other => self.message(other, v),
        }
    }

    fn message(&mut self, ty: &str, v: &Value) {
        let obj = v
            .as_object()
            .unwrap_or_else(|| panic!("{ty} is not a struct in Rust: {v}"));
        let fields = schema(ty);
        let names: Vec<&str> = fields.iter().map(|(_, n)| n.as_str()).collect();
        let mut rust: Vec<&str> = obj.keys().map(String::as_str).collect();
        let mut want = names.clone();
        rust.sort();
        want.sort();
        assert_eq!(rust, want, "{ty}: Rust fields differ from the .msg");
        for (fty, name) in &fields {
            let fv = &obj[name];
            if let Some((elem, len)) = fty.split_once('[') {
                let items = fv
                    .as_array()
                    .unwrap_or_else(|| panic!("{name} is not a sequence"));
                let len = len.trim_end_matches(']');
                if len.is_empty() {
                    self.align(4);
                    self.0
                        .write_u32::<LittleEndian>(items.len() as u32)
                        .unwrap();
                } else {
                    assert_eq!(
                        items.len(),
                        len.parse::<usize>().unwrap(),
                        "{name}: array length"
                    );
                }
                items.iter().for_each(|i| self.primitive(elem, i));
            } else {
                self.primitive(fty, fv);
            }
        }
    }
}

fn check<T: serde::Serialize>(ty: &str, msg: &T) {
    let rust = cdr_encoding::to_vec::<_, LittleEndian>(msg).unwrap();
    let mut from_schema = Cdr(Vec::new());
    from_schema.message(ty, &serde_json::to_value(msg).unwrap());
    assert_eq!(
        rust, from_schema.0,
        "{ty}: the Rust struct's CDR differs from the .msg layout"
    );
}

fn header() -> Header {
    Header {
        stamp: Time {
            sec: 1_700_000_000,
            nanosec: 123_456_789,
        },
        frame_id: "cartpole".into(),
    }
}

#[test]
fn cartpole_state_matches_its_msg() {
    let mut covariance = [0.0; 16];
    covariance
        .iter_mut()
        .enumerate()
        .for_each(|(i, c)| *c = i as f64 * 0.25 + 0.1);
    check(
        "cartpole_msgs/CartPoleState",
        &CartPoleState {
            header: header(),
            step: 77,
            episode: 5,
            x: 0.5,
            x_dot: -1.25,
            theta: 0.0625,
            theta_dot: 2.5,
            covariance,
        },
    );
}

#[test]
fn cartpole_action_matches_its_msg() {
    check(
        "cartpole_msgs/CartPoleAction",
        &CartPoleAction {
            header: header(),
            step: 12,
            episode: 3,
            action: CartPoleAction::PUSH_RIGHT,
        },
    );
    // The constants too.
    let text = std::fs::read_to_string(format!(
        "{}/msgs/msg/CartPoleAction.msg",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    assert!(text.contains("uint8 PUSH_LEFT=0") && text.contains("uint8 PUSH_RIGHT=1"));
    assert_eq!(
        (CartPoleAction::PUSH_LEFT, CartPoleAction::PUSH_RIGHT),
        (0, 1)
    );
}

#[test]
fn image_matches_sensor_msgs() {
    check(
        "sensor_msgs/Image",
        &Image {
            header: header(),
            height: 2,
            width: 3,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 9,
            data: (0..18).collect(),
        },
    );
}
