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

/// The Python venv with ROS 2 and the bag and Foxglove readers (`scripts/setup_ros_venv.sh`):
/// `.venv-ros`, or `$CARTPOLE_ROS_VENV`.
pub fn ros_venv() -> Option<PathBuf> {
    let dir = std::env::var_os("CARTPOLE_ROS_VENV")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv-ros"));
    dir.join("bin/python").exists().then_some(dir)
}

/// The venv's Python; panics with the way to make it when it is missing.
pub fn venv_python() -> PathBuf {
    ros_venv()
        .expect(
            "no ROS 2 venv at .venv-ros or $CARTPOLE_ROS_VENV: run scripts/setup_ros_venv.sh \
             (scripts/test does)",
        )
        .join("bin/python")
}

/// `program args...` inside a fresh loopback-only network namespace.
pub fn in_netns(program: &str, args: &[&str]) -> Command {
    let mut c = Command::new(repo().join("launch_scripts/netns-run"));
    c.arg(program).args(args).current_dir(repo());
    c
}

/// The loop most DDS tests run: `cartpole launch`, two lockstep episodes at 128x128
/// (deterministic, so a run nothing disturbed is the same step for step), quiet, the summary
/// as JSON in `json`. Add flags after it.
pub fn lockstep_launch(json: &std::path::Path) -> Command {
    let mut c = Command::new(cartpole_bin());
    c.args([
        "launch",
        "--lockstep",
        "--episodes",
        "2",
        "--width",
        "128",
        "--height",
        "128",
        "--quiet",
        "--json",
    ])
    .arg(json)
    .current_dir(repo());
    c
}

/// A JSON file a node or launch wrote.
pub fn read_json(path: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text)
        .unwrap_or_else(|e| panic!("{} is not JSON ({e}): {text}", path.display()))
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

/// Whether this process already runs inside the loopback-only namespace.
pub fn inside_netns() -> bool {
    std::env::var("CARTPOLE_IN_NETNS").as_deref() == Ok("1")
}

/// Re-runs test `name` of this test binary inside a fresh loopback-only namespace and asserts
/// that it passed. Returns true when the caller is the outer process (and must return).
pub fn rerun_in_netns(name: &str) -> bool {
    if inside_netns() {
        return false;
    }
    let exe = std::env::current_exe().unwrap();
    let out = in_netns(
        exe.to_str().unwrap(),
        &[
            name,
            "--exact",
            "--include-ignored",
            "--nocapture",
            "--test-threads=1",
        ],
    )
    .output()
    .expect("spawn the test in a namespace");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{}", tail(&stderr, 80));
    assert!(
        out.status.success() && stdout.contains("1 passed"),
        "{name} failed inside the namespace ({}):\n{}",
        out.status,
        tail(&stdout, 80)
    );
    true
}

/// A node process of ours, its stdout (the JSON report) and stderr (the log) in files.
pub struct NodeProcess {
    pub child: std::process::Child,
    pub stdout: PathBuf,
    pub stderr: PathBuf,
}

impl NodeProcess {
    pub fn start(dir: &std::path::Path, label: &str, args: &[&str]) -> Self {
        let stdout = dir.join(format!("{label}.json"));
        let stderr = dir.join(format!("{label}.log"));
        let child = Command::new(cartpole_bin())
            .args(["--log", "info"])
            .args(args)
            .current_dir(repo())
            .stdout(std::fs::File::create(&stdout).unwrap())
            .stderr(std::fs::File::create(&stderr).unwrap())
            .spawn()
            .expect("spawn node");
        Self {
            child,
            stdout,
            stderr,
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Still running (never crashed)?
    pub fn alive(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }

    /// Ctrl-C, then its JSON report; panics if it had crashed or does not stop.
    pub fn stop(self) -> serde_json::Value {
        let text = self.stop_text();
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("report is not JSON ({e}): {text}"))
    }

    /// Ctrl-C, then what it printed; panics if it had crashed or does not stop.
    pub fn stop_text(mut self) -> String {
        assert!(self.alive(), "node crashed:\n{}", tail(&self.log(), 40));
        Command::new("kill")
            .args(["-INT", &self.pid().to_string()])
            .status()
            .unwrap();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
        while self.alive() {
            assert!(
                std::time::Instant::now() < deadline,
                "node did not stop on Ctrl-C"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let status = self.child.wait().unwrap();
        assert!(
            status.success(),
            "node exited {status}:\n{}",
            tail(&self.log(), 40)
        );
        std::fs::read_to_string(&self.stdout).unwrap()
    }

    /// Kills it hard (a crash, as far as its peers can tell).
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }

    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }
}

/// A test that fails midway leaves no node running (they would load every later test).
impl Drop for NodeProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Threads and RSS (MB) of a process.
pub fn threads_and_rss(pid: u32) -> (u64, f64) {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let field = |name: &str| -> f64 {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap()
    };
    (field("Threads:") as u64, field("VmRSS:") / 1024.0)
}

/// A Python script of `tests/interop` run from the ROS 2 venv that touches `--ready` once it
/// listens or publishes, and writes one JSON object to `--out` when SIGTERM stops it: the rclpy
/// attacker (`rogue_peer.py`), the wire sniffer (`sniff.py`).
pub struct PythonPeer {
    child: std::process::Child,
    out: PathBuf,
}

impl PythonPeer {
    /// Starts `tests/interop/SCRIPT` and waits until it is ready.
    pub fn start(dir: &std::path::Path, label: &str, script: &str) -> Self {
        let (ready, out) = (
            dir.join(format!("{label}.ready")),
            dir.join(format!("{label}.json")),
        );
        let child = Command::new(venv_python())
            .arg(repo().join("tests/interop").join(script))
            .arg("--ready")
            .arg(&ready)
            .arg("--out")
            .arg(&out)
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("start {script}: {e}"));
        let t0 = std::time::Instant::now();
        while !ready.exists() {
            assert!(
                t0.elapsed() < std::time::Duration::from_secs(60),
                "{script} did not start"
            );
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
        Self { child, out }
    }

    /// Stops it (SIGTERM) and returns what it wrote.
    pub fn stop(mut self) -> serde_json::Value {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        assert!(self.child.wait().unwrap().success());
        read_json(&self.out)
    }
}

impl Drop for PythonPeer {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}
