//! `cartpole node zenoh-router`: a Zenoh router (what `zenohd` is, without its plugins) for
//! rigs without one, so nodes on `--middleware zenoh` find each other with no multicast: peers
//! gossip their addresses through it, clients send everything through it.

use anyhow::{Result, anyhow};
use zenoh::Wait;

#[derive(clap::Args, Debug, Clone)]
pub struct ZenohRouterConfig {
    /// Endpoints to listen on (rmw_zenoh's nodes connect to tcp/localhost:7447).
    #[arg(long, default_value = "tcp/localhost:7447", value_delimiter = ',')]
    pub listen: Vec<String>,
}

/// Routes until `shutdown`; the report is how long it ran.
pub async fn run(
    cfg: ZenohRouterConfig,
    mut shutdown: tokio::sync::watch::Receiver<bool>,
) -> Result<serde_json::Value> {
    let mut config = zenoh::Config::default();
    let endpoints = serde_json::to_string(&cfg.listen)?;
    for (key, value) in [
        ("mode", r#""router""#),
        ("listen/endpoints", endpoints.as_str()),
        ("scouting/multicast/enabled", "false"),
    ] {
        config
            .insert_json5(key, value)
            .map_err(|e| anyhow!("zenoh config {key}: {e}"))?;
    }
    let started = std::time::Instant::now();
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("cannot start a Zenoh router on {:?}: {e}", cfg.listen))?;
    tracing::info!(zid = %session.zid(), listen = ?cfg.listen, "Zenoh router up");
    let _ = shutdown.changed().await;
    session
        .close()
        .wait()
        .map_err(|e| anyhow!("closing the Zenoh router: {e}"))?;
    Ok(serde_json::json!({ "seconds": started.elapsed().as_secs_f64(), "listen": cfg.listen }))
}
