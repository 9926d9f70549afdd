//! ROS time for a node: the wall clock, or with `use_sim_time` the simulated clock on `/clock`
//! (`rosgraph_msgs/Clock`), as rcl's time source does. The camera sim in lockstep owns that
//! clock: one control step is CartPole's 0.02 s, counted over every step it has played, and it
//! publishes the time on `/clock` before each frame. With `use_sim_time` it also stamps its
//! frames, states and actions with it, and the estimator and controller read "now" (for their
//! stale and future-stamp checks) from `/clock`. Before the first `/clock` message ROS time is 0,
//! as in rcl.

use std::sync::Arc;
use std::sync::atomic::{AtomicI64, Ordering};

use anyhow::Result;
use futures::StreamExt;
use serde::{Deserialize, Serialize};

use super::context::RosNode;
use super::msgs::Time;
use super::qos;

pub const TOPIC: &str = "/clock";
pub const TYPE_NAME: (&str, &str) = ("rosgraph_msgs", "Clock");

/// `rosgraph_msgs/Clock`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Clock {
    pub clock: Time,
}

/// One lockstep control step of simulated time (CartPole-v1's tau).
pub const STEP_NS: i64 = 20_000_000;

/// Where a node reads "now".
pub struct RosClock {
    /// The simulated time in ns (None: the wall clock).
    sim: Option<Arc<AtomicI64>>,
    feed: Option<tokio::task::JoinHandle<()>>,
}

impl RosClock {
    pub fn wall() -> Self {
        Self {
            sim: None,
            feed: None,
        }
    }

    /// A simulated clock this node sets itself ([`RosClock::set`]): the camera sim's.
    pub fn owned() -> Self {
        Self {
            sim: Some(Arc::new(AtomicI64::new(0))),
            feed: None,
        }
    }

    /// With `use_sim_time`, the latest `/clock` (a subscription on `ros` keeps it); else the
    /// wall clock.
    pub fn for_node(ros: &mut RosNode, use_sim_time: bool) -> Result<Self> {
        if !use_sim_time {
            return Ok(Self::wall());
        }
        let latest = Arc::new(AtomicI64::new(0));
        let sub = ros.subscription::<Clock>(TOPIC, TYPE_NAME, qos::clock_subscription())?;
        let into = latest.clone();
        let feed = tokio::spawn(async move {
            let mut ticks = Box::pin(sub.async_stream());
            while let Some(m) = ticks.next().await {
                if let Ok((c, _)) = m {
                    into.store(c.clock.as_nanos(), Ordering::Relaxed);
                }
            }
        });
        Ok(Self {
            sim: Some(latest),
            feed: Some(feed),
        })
    }

    pub fn now(&self) -> Time {
        match &self.sim {
            Some(ns) => Time::from_nanos(ns.load(Ordering::Relaxed)),
            None => Time::now(),
        }
    }

    /// Sets an owned simulated clock (no effect on the wall clock).
    pub fn set(&self, t: Time) {
        if let Some(ns) = &self.sim {
            ns.store(t.as_nanos(), Ordering::Relaxed);
        }
    }

    /// Stops the `/clock` subscription (before the node closes, as every subscription).
    pub async fn close(self) {
        if let Some(feed) = self.feed {
            feed.abort();
            let _ = feed.await;
        }
    }
}

/// The simulated time after `steps` lockstep steps.
pub fn sim_time(steps: u64) -> Time {
    // `Time` counts whole seconds in an i32: stop there (after 1,360 years of steps).
    let steps = steps.min(i32::MAX as u64 * (1_000_000_000 / STEP_NS) as u64) as i64;
    Time::from_nanos(steps * STEP_NS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_time_counts_control_steps() {
        assert_eq!(sim_time(0), Time { sec: 0, nanosec: 0 });
        assert_eq!(
            sim_time(51),
            Time {
                sec: 1,
                nanosec: 20_000_000
            }
        );
        assert!(sim_time(u64::MAX).sec > 0, "saturates instead of wrapping");
        let c = RosClock::owned();
        c.set(sim_time(3));
        assert_eq!(
            c.now(),
            Time {
                sec: 0,
                nanosec: 60_000_000
            }
        );
        assert!(RosClock::wall().now().sec > 1_700_000_000);
    }
}
