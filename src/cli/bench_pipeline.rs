//! `cartpole bench pipeline`: the nodes as three processes over DDS, as users run them. Per image
//! size, for `--seconds` at 30 Hz: image-to-action latency (p50, p99, max after the warm-up, in
//! which the estimator learns the camera; and the p99 over the whole run), frames lost, steps
//! without a command, CPU % and RSS of each node (RSS after warm-up and at the end, for the
//! soak), and where a frame's time goes stage by stage (`bench_stages`); then lockstep steps/s
//! of the in-process launcher and of the three processes. With `--middleware zenoh` the nodes
//! run over Zenoh, through a router the bench starts (`node zenoh-router`). Run it where DDS may
//! open sockets (on an isolated machine: `launch_scripts/netns-run cartpole bench pipeline`).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;

use super::bench_stages::{self, Breakdown};
use crate::ros::qos::ReliabilityKind;
use crate::ros::timeline::{self, wall_ns};

#[derive(clap::Args, Debug, Clone)]
pub struct BenchPipelineArgs {
    /// Seconds per image size at 30 Hz (600 for the 10-minute soak).
    #[arg(long, default_value_t = 30.0)]
    pub seconds: f64,
    /// Image sizes, WxH, comma separated.
    #[arg(long, default_value = "128x128,600x400", value_delimiter = ',')]
    pub sizes: Vec<String>,
    /// Seconds of warm-up before the RSS baseline is taken.
    #[arg(long, default_value_t = 10.0)]
    pub warmup: f64,
    /// Episodes of the lockstep measurement.
    #[arg(long, default_value_t = 4)]
    pub lockstep_episodes: usize,
    /// Write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// How the estimator reads the images, in the three processes and the lockstep launch:
    /// best effort (what `cartpole launch` and the estimator node use by default) or reliable
    /// (a lost fragment is repaired; the sim keeps every acknowledged frame for 6 s).
    #[arg(long, value_enum, default_value = "best-effort")]
    pub image_reliability: ReliabilityKind,
    /// Run every node with DDS Security (a new keystore; each node its own enclave), to
    /// measure what authentication, signing and encryption cost.
    #[arg(long)]
    pub secure: bool,
}

#[derive(Debug, Serialize, Default, Clone)]
struct NodeUsage {
    cpu_pct: f64,
    rss_after_warmup_mb: f64,
    rss_end_mb: f64,
    rss_max_mb: f64,
}

#[derive(Debug, Serialize)]
struct SizeResult {
    size: String,
    seconds: f64,
    frames_published: u64,
    frames_received: u64,
    frames_lost: u64,
    commands_missing: u64,
    /// Image to action over the whole run, the warm-up included (the sim's own figures);
    /// after the warm-up: `stages.image_to_action`.
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    camera_sim: NodeUsage,
    estimator: NodeUsage,
    controller: NodeUsage,
    /// Where a frame's time goes, from the nodes' timelines (after the warm-up).
    stages: Breakdown,
}

/// Lockstep steps/s of the in-process launcher (`cartpole launch --lockstep`, the top-level
/// fields), and of the three nodes as three processes, as a rig runs them.
#[derive(Debug, Serialize)]
struct LockstepResult {
    size: String,
    steps: usize,
    steps_per_s: f64,
    three_processes: LockstepRun,
}

/// One lockstep run: steps with their command, steps/s over the stepping, steps without one.
#[derive(Debug, Serialize)]
struct LockstepRun {
    steps: u64,
    steps_per_s: f64,
    commands_missing: u64,
}

/// CPU seconds (user + system) and RSS in MB of a process, from /proc.
fn proc_usage(pid: u32) -> Option<(f64, f64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb: f64 = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some((ticks / 100.0, rss_kb / 1024.0))
}

struct Watched {
    child: Child,
    /// CPU seconds and when, at the end of the warm-up and at the latest sample.
    warm: Option<(f64, Instant)>,
    last: Option<(f64, Instant)>,
    usage: NodeUsage,
}

impl Watched {
    /// Starts `bin args` in `env`.
    fn spawn(bin: &Path, args: &[&str], out: &Path, env: &NodeEnv) -> Result<Self> {
        let child = command(bin, env)
            .args(["--log", "warn"])
            .args(args)
            .stdout(std::fs::File::create(out)?)
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("cannot start {} {args:?}", bin.display()))?;
        Ok(Self {
            child,
            warm: None,
            last: None,
            usage: NodeUsage::default(),
        })
    }

    fn sample(&mut self) {
        if let Some((cpu, rss)) = proc_usage(self.child.id()) {
            self.usage.rss_max_mb = self.usage.rss_max_mb.max(rss);
            self.usage.rss_end_mb = rss;
            self.last = Some((cpu, Instant::now()));
        }
    }

    fn mark_warm(&mut self) {
        if let Some((cpu, rss)) = proc_usage(self.child.id()) {
            self.warm = Some((cpu, Instant::now()));
            self.usage.rss_after_warmup_mb = rss;
        }
    }

    /// CPU % between the end of the warm-up and the latest sample.
    fn finish_cpu(&mut self) {
        if let (Some((c0, t0)), Some((c1, t1))) = (self.warm, self.last) {
            let wall = t1.duration_since(t0).as_secs_f64();
            self.usage.cpu_pct = 100.0 * (c1 - c0) / wall.max(1e-9);
        }
    }

    fn interrupt_and_wait(&mut self) -> Result<()> {
        let _ = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if self.child.try_wait()?.is_some() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        self.child.kill()?;
        bail!("a node did not stop within 10 s of Ctrl-C")
    }
}

/// How the nodes run: secured with a keystore (each node its own enclave in it), and over
/// which middleware (on Zenoh, the bench's own router's endpoint).
struct NodeEnv<'a> {
    keystore: Option<&'a Path>,
    zenoh_router: Option<&'a str>,
}

/// `bin` in `env`, as rcl's and rmw_zenoh's environment variables say.
fn command(bin: &Path, env: &NodeEnv) -> Command {
    let mut c = Command::new(bin);
    if let Some(ks) = env.keystore {
        c.env("ROS_SECURITY_ENABLE", "true")
            .env("ROS_SECURITY_STRATEGY", "Enforce")
            .env("ROS_SECURITY_KEYSTORE", ks);
    }
    if let Some(router) = env.zenoh_router {
        // The user's own overrides stay (tuning to measure), the router's endpoint after them.
        let user = std::env::var("ZENOH_CONFIG_OVERRIDE").unwrap_or_default();
        c.env("RMW_IMPLEMENTATION", "rmw_zenoh_cpp").env(
            "ZENOH_CONFIG_OVERRIDE",
            format!(r#"{user};connect/endpoints=["{router}"]"#),
        );
    }
    c
}

/// Where the bench's Zenoh router listens: not rmw_zenoh's 7447, which a user's router may hold.
const BENCH_ZENOH_ROUTER: &str = "tcp/127.0.0.1:17447";

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path)?;
    serde_json::from_str(&text).with_context(|| format!("{} is not JSON: {text}", path.display()))
}

fn parse_size(s: &str) -> Result<(usize, usize)> {
    let (w, h) = s
        .split_once('x')
        .ok_or_else(|| anyhow!("size must be WxH, got {s:?}"))?;
    Ok((w.trim().parse()?, h.trim().parse()?))
}

fn run_size(
    bin: &Path,
    size: &str,
    args: &BenchPipelineArgs,
    dir: &Path,
    env: &NodeEnv,
) -> Result<SizeResult> {
    let (w, h) = parse_size(size)?;
    let (ws, hs) = (w.to_string(), h.to_string());
    let total = args.seconds + args.warmup;
    let dur = total.to_string();
    let reliability = reliability_flag(args.image_reliability);
    let timeline = |node: &str| dir.join(format!("{node}.timeline"));
    let (est_tl, ctl_tl, sim_tl) = (
        timeline("estimator"),
        timeline("controller"),
        timeline("camera_sim"),
    );
    let path_arg = |p: &Path| {
        p.to_str()
            .map(str::to_owned)
            .context("a non-UTF-8 temp dir")
    };
    let (est_tl_s, ctl_tl_s, sim_tl_s) =
        (path_arg(&est_tl)?, path_arg(&ctl_tl)?, path_arg(&sim_tl)?);
    let mut est = Watched::spawn(
        bin,
        &[
            "node",
            "estimator",
            "--image-reliability",
            reliability,
            "--timeline",
            &est_tl_s,
        ],
        &dir.join("estimator.json"),
        env,
    )?;
    let mut ctl = Watched::spawn(
        bin,
        &["node", "controller", "--timeline", &ctl_tl_s],
        &dir.join("controller.json"),
        env,
    )?;
    let mut sim = Watched::spawn(
        bin,
        &[
            "node",
            "camera-sim",
            "--width",
            &ws,
            "--height",
            &hs,
            "--duration",
            &dur,
            "--timeline",
            &sim_tl_s,
        ],
        &dir.join("camera_sim.json"),
        env,
    )?;
    let t0 = Instant::now();
    let warm_from_ns = wall_ns() + (args.warmup * 1e9) as i64;
    let bar = indicatif::ProgressBar::new(total.ceil() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} s")
            .expect("template"),
    );
    bar.set_prefix(format!("pipeline {size}"));
    let mut warm = false;
    // Up to 30 s for discovery on top of the run itself.
    while sim.child.try_wait()?.is_none() {
        std::thread::sleep(Duration::from_millis(500));
        for n in [&mut sim, &mut est, &mut ctl] {
            n.sample();
        }
        if !warm && t0.elapsed().as_secs_f64() >= args.warmup {
            for n in [&mut sim, &mut est, &mut ctl] {
                n.mark_warm();
            }
            warm = true;
        }
        bar.set_position(t0.elapsed().as_secs().min(total as u64));
        if t0.elapsed().as_secs_f64() > total + 60.0 {
            sim.child.kill()?;
            bail!("camera-sim did not finish within {} s", total + 60.0);
        }
    }
    bar.finish_and_clear();
    // The sim has exited: its figures are those of its last sample (at most 0.5 s before).
    for n in [&mut est, &mut ctl] {
        n.sample();
    }
    for n in [&mut sim, &mut est, &mut ctl] {
        n.finish_cpu();
    }
    est.interrupt_and_wait()?;
    ctl.interrupt_and_wait()?;
    let s = read_json(&dir.join("camera_sim.json"))?;
    let e = read_json(&dir.join("estimator.json"))?;
    let mut marks = Vec::new();
    for t in [&sim_tl, &est_tl, &ctl_tl] {
        marks.extend(timeline::read(t)?);
    }
    let stages = bench_stages::breakdown(&marks, warm_from_ns);
    let published = s["frames_published"].as_u64().unwrap_or(0);
    let received = e["frames_received"].as_u64().unwrap_or(0);
    Ok(SizeResult {
        size: size.to_string(),
        seconds: s["seconds"].as_f64().unwrap_or(0.0),
        frames_published: published,
        frames_received: received,
        frames_lost: published.saturating_sub(received),
        commands_missing: s["commands_missing"].as_u64().unwrap_or(0),
        p50_ms: s["image_to_action"]["p50_ms"].as_f64().unwrap_or(f64::NAN),
        p99_ms: s["image_to_action"]["p99_ms"].as_f64().unwrap_or(f64::NAN),
        max_ms: s["image_to_action"]["max_ms"].as_f64().unwrap_or(f64::NAN),
        camera_sim: sim.usage,
        estimator: est.usage,
        controller: ctl.usage,
        stages,
    })
}

/// The estimator's and the launcher's `--image-reliability` value.
fn reliability_flag(kind: ReliabilityKind) -> &'static str {
    match kind {
        ReliabilityKind::Reliable => "reliable",
        ReliabilityKind::BestEffort => "best-effort",
    }
}

fn run_lockstep(
    bin: &Path,
    size: &str,
    args: &BenchPipelineArgs,
    dir: &Path,
    env: &NodeEnv,
) -> Result<LockstepResult> {
    let (w, h) = parse_size(size)?;
    let json = dir.join("lockstep.json");
    let status = command(bin, env)
        .args([
            "--log",
            "warn",
            "launch",
            "--lockstep",
            "--quiet",
            "--episodes",
        ])
        .arg(args.lockstep_episodes.to_string())
        .args([
            "--image-reliability",
            reliability_flag(args.image_reliability),
            "--width",
            &w.to_string(),
            "--height",
            &h.to_string(),
            "--json",
        ])
        .arg(&json)
        .stdout(Stdio::null())
        .status()?;
    if !status.success() {
        bail!("cartpole launch --lockstep failed ({status})");
    }
    let r = read_json(&json)?;
    let steps = r["camera_sim"]["commands_applied"].as_u64().unwrap_or(0) as usize;
    Ok(LockstepResult {
        size: size.to_string(),
        steps,
        steps_per_s: r["steps_per_s"].as_f64().unwrap_or(0.0),
        three_processes: run_lockstep_processes(bin, size, args, dir, env)?,
    })
}

/// The same episodes with `node camera-sim --lockstep` beside an estimator and a controller
/// process: what the sim's report says it stepped, over the stepping alone.
fn run_lockstep_processes(
    bin: &Path,
    size: &str,
    args: &BenchPipelineArgs,
    dir: &Path,
    env: &NodeEnv,
) -> Result<LockstepRun> {
    let (w, h) = parse_size(size)?;
    let reliability = reliability_flag(args.image_reliability);
    let sim_json = dir.join("lockstep_camera_sim.json");
    let sim_out = std::fs::File::create(&sim_json)?;
    let mut est = Watched::spawn(
        bin,
        &["node", "estimator", "--image-reliability", reliability],
        &dir.join("lockstep_estimator.json"),
        env,
    )?;
    let mut ctl = Watched::spawn(
        bin,
        &["node", "controller"],
        &dir.join("lockstep_controller.json"),
        env,
    )?;
    let status = command(bin, env)
        .args([
            "--log",
            "warn",
            "node",
            "camera-sim",
            "--lockstep",
            "--episodes",
        ])
        .arg(args.lockstep_episodes.to_string())
        .args(["--width", &w.to_string(), "--height", &h.to_string()])
        // Stepping before both peers are matched would time steps that cannot be answered.
        .args(["--wait-for-peers", "60"])
        .stdout(sim_out)
        .status();
    // The estimator and the controller stop whether or not the sim could run.
    est.interrupt_and_wait()?;
    ctl.interrupt_and_wait()?;
    let status = status.context("cannot start node camera-sim")?;
    if !status.success() {
        bail!("cartpole node camera-sim --lockstep failed ({status})");
    }
    let s = read_json(&sim_json)?;
    // Over the steps played, warm-ups included, as `launch` counts its steps/s.
    let played = s["steps_played"].as_u64().unwrap_or(0);
    Ok(LockstepRun {
        steps: s["commands_applied"].as_u64().unwrap_or(0),
        steps_per_s: played as f64 / s["seconds"].as_f64().unwrap_or(0.0).max(1e-9),
        commands_missing: s["commands_missing"].as_u64().unwrap_or(0),
    })
}

pub fn run(args: &BenchPipelineArgs) -> Result<()> {
    let bin = std::env::current_exe().context("cannot find the cartpole binary")?;
    let dir = std::env::temp_dir().join(format!("cartpole-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let keystore = dir.join("keystore");
    if args.secure {
        let namespace = crate::ros::names::DEFAULT_NAMESPACE;
        crate::ros::keystore::create(
            &keystore,
            &crate::ros::keystore::pipeline_policies(namespace)?,
        )?;
    }
    let zenoh = crate::ros::middleware::installed()? == crate::ros::middleware::Middleware::Zenoh;
    let env = NodeEnv {
        keystore: args.secure.then_some(keystore.as_path()),
        zenoh_router: zenoh.then_some(BENCH_ZENOH_ROUTER),
    };
    // On Zenoh the nodes find each other through a router of our own (`node zenoh-router`).
    let no_env = NodeEnv {
        keystore: None,
        zenoh_router: None,
    };
    let mut router = zenoh
        .then(|| {
            Watched::spawn(
                &bin,
                &["node", "zenoh-router", "--listen", BENCH_ZENOH_ROUTER],
                &dir.join("router.json"),
                &no_env,
            )
        })
        .transpose()?;
    let mut sizes = Vec::new();
    for size in &args.sizes {
        sizes.push(run_size(&bin, size, args, &dir, &env)?);
    }
    let mut lockstep = Vec::new();
    for size in &args.sizes {
        lockstep.push(run_lockstep(&bin, size, args, &dir, &env)?);
    }
    if let Some(router) = &mut router {
        router.interrupt_and_wait()?;
    }
    let _ = std::fs::remove_dir_all(&dir);
    println!(
        "{:<9} {:>6} {:>9} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>14} {:>14} {:>14}",
        "size",
        "s",
        "frames",
        "lost",
        "no cmd",
        "p50 ms",
        "p99 ms",
        "max ms",
        "p99 all",
        "sim CPU",
        "est CPU",
        "ctl CPU",
        "est RSS MB",
        "sim RSS MB",
        "ctl RSS MB"
    );
    for r in &sizes {
        println!(
            "{:<9} {:>6.0} {:>9} {:>6} {:>8} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>7.1}% {:>7.1}% {:>7.1}% {:>6.1} -> {:>5.1} {:>6.1} -> {:>5.1} {:>6.1} -> {:>5.1}",
            r.size,
            r.seconds,
            r.frames_published,
            r.frames_lost,
            r.commands_missing,
            r.stages.image_to_action.p50_ms,
            r.stages.image_to_action.p99_ms,
            r.stages.image_to_action.max_ms,
            r.p99_ms,
            r.camera_sim.cpu_pct,
            r.estimator.cpu_pct,
            r.controller.cpu_pct,
            r.estimator.rss_after_warmup_mb,
            r.estimator.rss_end_mb,
            r.camera_sim.rss_after_warmup_mb,
            r.camera_sim.rss_end_mb,
            r.controller.rss_after_warmup_mb,
            r.controller.rss_end_mb,
        );
    }
    for r in &sizes {
        bench_stages::print(&r.size, &r.stages);
    }
    println!();
    for l in &lockstep {
        println!(
            "lockstep {:<9} {:>6} steps {:>8.0} steps/s (in-process launcher)",
            l.size, l.steps, l.steps_per_s
        );
        let p = &l.three_processes;
        println!(
            "lockstep {:<9} {:>6} steps {:>8.0} steps/s (three processes, {} without a command)",
            l.size, p.steps, p.steps_per_s, p.commands_missing
        );
    }
    if let Some(path) = &args.json {
        let v = serde_json::json!({
            "at_30_hz": sizes,
            "lockstep": lockstep,
            "seconds": args.seconds,
            "image_reliability": args.image_reliability,
            "secure": args.secure,
        });
        crate::atomic_file::write(path, serde_json::to_string_pretty(&v)? + "\n")
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    Ok(())
}
