//! Whom a node listens to. Without DDS Security anyone on the domain can publish on our topics,
//! so each input follows one publisher at a time, by its GID: the first one heard, until the DDS
//! graph reports it gone (its writer disposed, its participant lost) or it has been silent for a
//! while (killed, or restarted under a new GID); every other publisher's
//! messages are refused and counted, and the first of each is logged with its GID. A second
//! camera, controller or launch on the domain therefore changes nothing.
//!
//! The nodes of one `cartpole launch` know each other: each announces its DDS participant in a
//! shared [`Rig`], and their inputs take only those participants, so two launches on one domain
//! each keep their own loop whichever publisher was heard first.

use std::collections::BTreeSet;
use std::fmt;
use std::sync::{Arc, RwLock};
use std::time::{Duration, Instant};

use ros2_client::Gid;
use ros2_client::dds::rustdds::{DomainParticipant, GUID};

/// A DDS participant: the GUID prefix (first 12 bytes) that all its entities' GIDs share.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Participant([u8; 12]);

impl Participant {
    pub fn of(gid: Gid) -> Self {
        let mut p = [0u8; 12];
        p.copy_from_slice(&gid.as_bytes()[..12]);
        Self(p)
    }
}

impl fmt::Display for Participant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

impl fmt::Debug for Participant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// The participants of one launch's nodes, filled in as each node comes up. On DDS a
/// publisher's participant covers all its node's entities. On Zenoh a GID is a hash of the
/// entity's liveliness key, so its "participant" prefix is its own: there a node joins with
/// every publisher the others read.
#[derive(Debug, Clone, Default)]
pub struct Rig(Arc<RwLock<Vec<Participant>>>);

impl Rig {
    /// A node of this launch says who it is, by its publishers' GIDs (on DDS any one will do).
    pub fn join(&self, gid: Gid) {
        let p = Participant::of(gid);
        let mut members = self.0.write().unwrap_or_else(|e| e.into_inner());
        if !members.contains(&p) {
            members.push(p);
        }
    }

    /// Whether the publisher `gid` is of this launch.
    pub fn admits(&self, gid: Gid) -> bool {
        self.0
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .contains(&Participant::of(gid))
    }

    fn members(&self) -> Vec<Participant> {
        self.0.read().unwrap_or_else(|e| e.into_inner()).clone()
    }
}

/// Whether a publisher is still on the DDS graph, from the participant's discovery database: a
/// writer leaves it when its node disposes it (a clean stop) or when its participant's lease
/// runs out. A follower lets go of a departed publisher at once instead of waiting out its
/// silence, so a controller restarted by hand is followed from its first command.
///
/// The database, not ros2-client's graph events: those reach a listener through a channel of 8
/// that drops what does not fit, and a participant leaving sends one event per entity (17 for
/// our controller); measured, the event for the followed writer was lost in 3 of 5 handovers.
#[derive(Clone, Default)]
pub struct Departures(Option<DomainParticipant>);

impl Departures {
    /// The departures `participant` sees. A handle to it: the participant is closed when the
    /// last follower holding it is dropped, after the node's endpoints (the order RustDDS
    /// needs for a quiet shutdown).
    pub fn of(participant: &DomainParticipant) -> Self {
        Self(Some(participant.clone()))
    }

    /// Whether the publisher `gid` has left the graph (never, without a participant).
    pub fn has_left(&self, gid: Gid) -> bool {
        let Some(participant) = &self.0 else {
            return false;
        };
        let guid = GUID::from(gid);
        !participant
            .discovered_writers()
            .iter()
            .any(|w| w.writer_proxy.remote_writer_guid == guid)
    }
}

/// Why a message was not taken from its publisher.
pub const NOT_IN_RIG: &str = "publisher outside this launch";
pub const SECOND_PUBLISHER: &str = "a second publisher";
pub const OVER_RATE: &str = "over the input rate limit";

/// A token bucket: `rate` messages a second on average, bursts of a tenth of a second.
struct Throttle {
    rate: f64,
    tokens: f64,
    last: Option<Instant>,
}

impl Throttle {
    fn new(rate: f64) -> Self {
        Self {
            rate,
            tokens: Self::burst(rate),
            last: None,
        }
    }

    fn burst(rate: f64) -> f64 {
        (rate * 0.1).max(1.0)
    }

    fn allow(&mut self, now: Instant) -> bool {
        if let Some(last) = self.last {
            let refill = now.saturating_duration_since(last).as_secs_f64() * self.rate;
            self.tokens = (self.tokens + refill).min(Self::burst(self.rate));
        }
        self.last = Some(now);
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// Follows one publisher of one input.
pub struct Follower {
    topic: String,
    /// After this long without a message the followed publisher counts as gone.
    silence: Duration,
    /// Inside a launch: the only participants this input takes.
    pinned: Option<Rig>,
    departures: Departures,
    /// When the graph was last asked about the followed publisher (at most every
    /// `DEPARTURE_CHECK`: a flood from another publisher must not turn into database scans).
    departure_checked: Option<Instant>,
    followed: Option<(Gid, Instant)>,
    /// Publishers already logged as refused (bounded: a peer can make GIDs without end).
    logged: BTreeSet<Gid>,
    /// The followed publisher's messages beyond this rate are refused (a flood from it must
    /// not starve the node); `None`: no limit.
    throttle: Option<Throttle>,
    pub switches: u64,
}

impl Follower {
    const LOGGED_KEPT: usize = 64;
    const DEPARTURE_CHECK: Duration = Duration::from_millis(50);
    const DEPARTURE_QUIET: Duration = Duration::from_millis(100);

    pub fn new(
        topic: &str,
        silence: Duration,
        pinned: Option<Rig>,
        departures: Departures,
    ) -> Self {
        Self {
            topic: topic.to_string(),
            silence,
            pinned,
            departures,
            departure_checked: None,
            followed: None,
            logged: BTreeSet::new(),
            throttle: None,
            switches: 0,
        }
    }

    /// Refuses the followed publisher's messages beyond `rate` a second (0: no limit).
    pub fn with_rate_limit(mut self, rate: f64) -> Self {
        self.throttle = (rate > 0.0).then(|| Throttle::new(rate));
        self
    }

    /// Whether to take a message from `gid` received at `now`; the refusal's reason if not
    /// (the caller counts it). A newly followed or refused publisher is logged once.
    pub fn admit(&mut self, gid: Gid, now: Instant) -> Result<(), &'static str> {
        self.choose(gid, now)?;
        match self.throttle.as_mut().map(|t| t.allow(now)) {
            Some(false) => Err(OVER_RATE),
            _ => Ok(()),
        }
    }

    fn choose(&mut self, gid: Gid, now: Instant) -> Result<(), &'static str> {
        if let Some(rig) = &self.pinned {
            if rig.admits(gid) {
                self.followed = Some((gid, now));
                return Ok(());
            }
            self.log_refused(gid, NOT_IN_RIG);
            return Err(NOT_IN_RIG);
        }
        match self.followed {
            Some((g, _)) if g == gid => {}
            Some((g, last)) => {
                let quiet = now.saturating_duration_since(last);
                let why = if quiet >= self.silence {
                    format!("silent for {:.1} s", quiet.as_secs_f64())
                } else if self.departed(g, quiet, now) {
                    "left the graph".to_string()
                } else {
                    self.log_refused(gid, SECOND_PUBLISHER);
                    return Err(SECOND_PUBLISHER);
                };
                self.switches += 1;
                tracing::info!(
                    topic = self.topic,
                    "publisher {g:?} {why}: now following {gid:?}"
                );
            }
            None => tracing::info!(topic = self.topic, "following publisher {gid:?}"),
        }
        self.followed = Some((gid, now));
        Ok(())
    }

    /// Whether the followed publisher `g`, quiet for `quiet`, has left the graph. Asked only
    /// once it has been quiet for `DEPARTURE_QUIET` (one that is talking has not left) and at
    /// most every `DEPARTURE_CHECK`: asked every 50 ms during a 300 Hz flood from a second
    /// camera and commander, the sim went without a command on 5-33 of ~575 steps
    /// (`ros_bad_input`, three runs), 3 with the quiet rule (three runs).
    fn departed(&mut self, g: Gid, quiet: Duration, now: Instant) -> bool {
        if quiet < Self::DEPARTURE_QUIET
            || self
                .departure_checked
                .is_some_and(|t| now.saturating_duration_since(t) < Self::DEPARTURE_CHECK)
        {
            return false;
        }
        self.departure_checked = Some(now);
        self.departures.has_left(g)
    }

    /// The publisher followed now.
    pub fn followed(&self) -> Option<Gid> {
        self.followed.map(|(g, _)| g)
    }

    fn log_refused(&mut self, gid: Gid, reason: &str) {
        if self.logged.len() < Self::LOGGED_KEPT && self.logged.insert(gid) {
            let following = match (&self.pinned, self.followed) {
                (Some(rig), _) => format!("this launch's participants {:?}", rig.members()),
                (None, Some((g, _))) => format!("{g:?}"),
                (None, None) => "none".into(),
            };
            tracing::warn!(
                topic = self.topic,
                "refusing {reason} {gid:?} (following {following}); its messages are counted, \
                 not used"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gid(participant: u8, entity: u8) -> Gid {
        // Gid has no public constructor; its serde form is its bytes.
        let mut bytes = [0u8; ros2_client::gid::GID_LENGTH];
        bytes[0] = participant;
        bytes[15] = entity;
        let cdr = cdr_encoding::to_vec::<_, byteorder::LittleEndian>(&bytes).unwrap();
        cdr_encoding::from_bytes::<Gid, byteorder::LittleEndian>(&cdr)
            .unwrap()
            .0
    }

    #[test]
    fn follows_the_first_publisher_until_it_falls_silent() {
        let t0 = Instant::now();
        let ms = |n| t0 + Duration::from_millis(n);
        let mut f = Follower::new(
            "/t",
            Duration::from_millis(1000),
            None,
            Departures::default(),
        );
        let (a, b) = (gid(1, 1), gid(2, 1));
        assert_eq!(f.admit(a, ms(0)), Ok(()));
        assert_eq!(f.admit(b, ms(10)), Err(SECOND_PUBLISHER));
        assert_eq!(f.admit(a, ms(900)), Ok(()));
        assert_eq!(f.admit(b, ms(1800)), Err(SECOND_PUBLISHER)); // a spoke 900 ms ago
        assert_eq!(f.admit(b, ms(1901)), Ok(())); // a silent for 1 s: b takes over
        assert_eq!(f.followed(), Some(b));
        assert_eq!(f.admit(a, ms(1902)), Err(SECOND_PUBLISHER));
        assert_eq!(f.switches, 1);
    }

    #[test]
    fn inside_a_launch_only_its_own_participant_is_taken() {
        let rig = Rig::default();
        let t = Instant::now();
        let mut f = Follower::new(
            "/t",
            Duration::from_millis(1),
            Some(rig.clone()),
            Departures::default(),
        );
        let (ours, theirs) = (gid(1, 3), gid(2, 3));
        // Heard before our camera is up: refused, however long it has been talking.
        assert_eq!(f.admit(ours, t), Err(NOT_IN_RIG));
        rig.join(gid(1, 7)); // another entity of the same participant
        rig.join(gid(1, 8));
        assert_eq!(rig.members().len(), 1);
        assert_eq!(f.admit(ours, t), Ok(()));
        assert_eq!(f.followed(), Some(ours));
        assert_eq!(f.admit(theirs, t + Duration::from_secs(5)), Err(NOT_IN_RIG));
    }

    #[test]
    fn a_rig_admits_the_very_publishers_its_nodes_joined_with() {
        // Zenoh GIDs are hashes: two publishers of one node share no prefix.
        let hashed = |seed: u8| Gid::from([seed.wrapping_mul(37); 16]);
        let rig = Rig::default();
        let (image, applied) = (hashed(1), hashed(2));
        rig.join(image);
        rig.join(applied);
        assert!(rig.admits(image) && rig.admits(applied));
        assert!(!rig.admits(hashed(3)), "a publisher no node joined with");
    }

    #[test]
    fn a_flood_from_the_followed_publisher_is_cut_to_the_rate_limit() {
        let t0 = Instant::now();
        let mut f = Follower::new("/t", Duration::from_secs(1), None, Departures::default())
            .with_rate_limit(100.0);
        let a = gid(1, 1);
        // 1,000 messages in one second (10x the limit): about 100 pass, plus the first burst.
        let passed = (0..1000)
            .filter(|i| f.admit(a, t0 + Duration::from_millis(*i)).is_ok())
            .count();
        assert!((100..=111).contains(&passed), "{passed}");
        // At the limit nothing is refused.
        let t1 = t0 + Duration::from_secs(10);
        assert!((0..100).all(|i| f.admit(a, t1 + Duration::from_millis(i * 10)).is_ok()));
    }

    #[test]
    fn refused_publishers_are_logged_a_bounded_number_of_times() {
        let t = Instant::now();
        let mut f = Follower::new("/t", Duration::from_secs(1), None, Departures::default());
        f.admit(gid(0, 0), t).unwrap();
        for i in 0..200u8 {
            let _ = f.admit(gid(1, i), t);
        }
        assert_eq!(f.logged.len(), Follower::LOGGED_KEPT);
    }
}
