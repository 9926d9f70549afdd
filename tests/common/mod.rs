//! Helpers shared by the integration tests that open DDS: every such process runs inside a
//! loopback-only network namespace (`launch_scripts/netns-run`), so no test talks to a LAN.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn cartpole_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_cartpole"))
}

/// `program args...` inside a fresh loopback-only network namespace.
pub fn in_netns(program: &str, args: &[&str]) -> Command {
    let mut c = Command::new(repo().join("launch_scripts/netns-run"));
    c.arg(program).args(args).current_dir(repo());
    c
}

/// Runs and returns the output; panics with both streams if it fails.
pub fn run_ok(mut c: Command) -> Output {
    let out = c.output().expect("spawn");
    if !out.status.success() {
        panic!(
            "{c:?} failed ({})\n--- stdout\n{}\n--- stderr\n{}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            tail(&String::from_utf8_lossy(&out.stderr), 60)
        );
    }
    out
}

pub fn tail(s: &str, lines: usize) -> String {
    let v: Vec<&str> = s.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n")
}
