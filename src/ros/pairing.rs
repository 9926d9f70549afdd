//! Pairs each frame with the action applied right after it, whatever order DDS delivers them in.
//!
//! Images and applied actions travel on two topics, so a small action can overtake the large
//! frame it belongs to. An applied action names the frame it followed by that frame's stamp
//! (the simulator copies it). A real actuator driver may only know when it acted: then the
//! action pairs with the newest frame captured at or before its stamp, once a later frame shows
//! that no closer one is coming.

use std::collections::VecDeque;

use super::msgs::{CartPoleAction, Time};

/// Frames or actions waiting for their partner; beyond this the oldest are dropped (counted).
pub const MAX_PENDING: usize = 8;

/// A frame this much older than the newest one used means the source's clock went back (or
/// had been ahead): the pairing starts over rather than refuse every frame from then on.
pub const CLOCK_JUMP_S: f64 = 1.0;

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct PairingCounts {
    pub pairs: u64,
    /// Frames no action ever named (dropped when an action named a later one, or on overflow).
    pub frames_unpaired: u64,
    /// Actions whose frame never arrived.
    pub actions_unpaired: u64,
    /// Frames older than the newest one paired (late, or the source's clock going back a
    /// little).
    pub frames_stale: u64,
    /// Frames stamped as one already here or already paired: a lockstep camera sends a frame
    /// again while its command is late (the first copy wins).
    pub frames_repeated: u64,
    /// Times the pairing started over: the clock went back, or a new episode's actions were
    /// older than the newest pair.
    pub restarts: u64,
}

/// Why a frame is refused before it is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OldFrame {
    /// Older than the newest frame paired.
    Stale,
    /// One already here, or the newest frame paired, again.
    Repeated,
}

pub struct Pairer<F> {
    frames: VecDeque<(Time, F)>,
    actions: VecDeque<CartPoleAction>,
    /// Stamp of the newest frame used, and its action's episode; anything at or before it is
    /// stale.
    last_paired: Option<(Time, u32)>,
    pub counts: PairingCounts,
}

impl<F> Default for Pairer<F> {
    fn default() -> Self {
        Self {
            frames: VecDeque::new(),
            actions: VecDeque::new(),
            last_paired: None,
            counts: PairingCounts::default(),
        }
    }
}

impl<F> Pairer<F> {
    /// Adds a frame; returns the pairs it completes, oldest first.
    pub fn push_frame(&mut self, stamp: Time, frame: F) -> Vec<(Time, F, CartPoleAction)> {
        if self.refuse_old(stamp).is_some() {
            return Vec::new();
        }
        // Keep the queue sorted by stamp (refuse_old turned a stamp already here away).
        let i = self.frames.partition_point(|(t, _)| *t < stamp);
        self.frames.insert(i, (stamp, frame));
        if self.frames.len() > MAX_PENDING {
            self.frames.pop_front();
            self.counts.frames_unpaired += 1;
        }
        self.drain()
    }

    /// Adds an applied action; returns the pairs it completes, oldest first.
    pub fn push_action(&mut self, action: CartPoleAction) -> Vec<(Time, F, CartPoleAction)> {
        self.actions.push_back(action);
        if self.actions.len() > MAX_PENDING {
            self.actions.pop_front();
            self.counts.actions_unpaired += 1;
        }
        self.drain()
    }

    /// The oldest frame no action has named yet, i.e. the one after the last pair; None while an
    /// action waits for its frame (the stream has moved past the frames that are here).
    pub fn next_unpaired_frame(&self) -> Option<&(Time, F)> {
        if self.actions.is_empty() {
            self.frames.front()
        } else {
            None
        }
    }

    /// Whether a frame stamped `stamp` is refused, and why (counted if so): older than the
    /// newest pair, or a stamp already here; a frame from far in the past starts the pairing
    /// over instead. Callers may ask before decoding the frame.
    pub fn refuse_old(&mut self, stamp: Time) -> Option<OldFrame> {
        let refused = match self.last_paired {
            Some((t, _)) if stamp == t => Some(OldFrame::Repeated),
            Some((t, _)) if stamp < t => {
                if stamp.seconds_until(t) > CLOCK_JUMP_S {
                    tracing::warn!(
                        "a frame {:.3} s older than the newest paired one: the clock went back; \
                         pairing starts over",
                        stamp.seconds_until(t)
                    );
                    self.restart();
                    None
                } else {
                    Some(OldFrame::Stale)
                }
            }
            _ => None,
        }
        .or_else(|| {
            self.frames
                .binary_search_by_key(&stamp, |(t, _)| *t)
                .is_ok()
                .then_some(OldFrame::Repeated)
        });
        match refused {
            Some(OldFrame::Stale) => self.counts.frames_stale += 1,
            Some(OldFrame::Repeated) => self.counts.frames_repeated += 1,
            None => {}
        }
        refused
    }

    fn restart(&mut self) {
        self.clear();
        self.counts.restarts += 1;
    }

    /// Forgets everything pending (a new episode, or a restart of the source).
    pub fn clear(&mut self) {
        self.counts.frames_unpaired += self.frames.len() as u64;
        self.counts.actions_unpaired += self.actions.len() as u64;
        self.frames.clear();
        self.actions.clear();
        self.last_paired = None;
    }

    fn drain(&mut self) -> Vec<(Time, F, CartPoleAction)> {
        let mut out = Vec::new();
        while let Some(action) = self.actions.front() {
            let t = action.header.stamp;
            if let Some((p, episode)) = self.last_paired
                && t < p
            {
                if action.episode != episode {
                    // A new episode from the past: the source restarted with its clock behind
                    // (or ours had been pushed ahead); start over, this action included.
                    let action = self.actions.pop_front().expect("front exists");
                    self.restart();
                    self.actions.push_back(action);
                    continue;
                }
                // Its frame is older than one already used: it cannot pair any more.
                self.actions.pop_front();
                self.counts.actions_unpaired += 1;
                continue;
            }
            let exact = self.frames.iter().position(|(s, _)| *s == t);
            let later_seen = self.frames.back().is_some_and(|(s, _)| *s > t);
            let pick = match exact {
                Some(i) => Some(i),
                // No frame carries its stamp and a later frame exists: the newest earlier frame
                // is the one it followed (or none is left).
                None if later_seen => self.frames.iter().rposition(|(s, _)| *s < t),
                None => break,
            };
            let action = self.actions.pop_front().expect("front exists");
            match pick {
                Some(i) => {
                    self.counts.frames_unpaired += i as u64;
                    self.frames.drain(..i);
                    let (stamp, frame) = self.frames.pop_front().expect("picked frame");
                    self.last_paired = Some((stamp, action.episode));
                    self.counts.pairs += 1;
                    out.push((stamp, frame, action));
                }
                None => self.counts.actions_unpaired += 1,
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::Header;

    fn t(ms: u32) -> Time {
        Time {
            sec: 0,
            nanosec: ms * 1_000_000,
        }
    }

    fn act(ms: u32, step: u64) -> CartPoleAction {
        CartPoleAction {
            header: Header::new(t(ms)),
            step,
            episode: 0,
            action: (step % 2) as u8,
        }
    }

    #[test]
    fn pairs_by_stamp_in_either_order() {
        let mut p = Pairer::default();
        assert!(p.push_frame(t(0), "f0").is_empty());
        let out = p.push_action(act(0, 0));
        assert_eq!(out.len(), 1);
        assert_eq!((out[0].1, out[0].2.step), ("f0", 0));
        // The action overtakes its frame.
        assert!(p.push_action(act(33, 1)).is_empty());
        let out = p.push_frame(t(33), "f1");
        assert_eq!((out[0].1, out[0].2.step), ("f1", 1));
        assert_eq!(p.counts.pairs, 2);
        assert_eq!(p.counts.frames_unpaired + p.counts.actions_unpaired, 0);
    }

    #[test]
    fn a_lost_frame_drops_its_action_only() {
        let mut p = Pairer::default();
        p.push_frame(t(0), 0);
        p.push_action(act(0, 0));
        assert!(p.push_action(act(33, 1)).is_empty()); // frame 33 is lost
        assert!(p.push_action(act(66, 2)).is_empty());
        let out = p.push_frame(t(66), 2);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].2.step, 2);
        assert_eq!(p.counts.actions_unpaired, 1);
    }

    #[test]
    fn an_action_without_frame_stamp_takes_the_newest_earlier_frame() {
        let mut p = Pairer::default();
        p.push_frame(t(0), 0);
        p.push_frame(t(33), 1);
        // A driver stamps when it acted, 5 ms after frame 33; the next frame proves it complete.
        assert!(p.push_action(act(38, 0)).is_empty());
        let out = p.push_frame(t(66), 2);
        assert_eq!(out[0].1, 1);
        assert_eq!(p.counts.frames_unpaired, 1); // frame 0 was never acted on
    }

    #[test]
    fn repeated_frames_and_late_ones_are_refused_apart() {
        let mut p = Pairer::default();
        p.push_frame(t(33), 1);
        assert_eq!(p.refuse_old(t(33)), Some(OldFrame::Repeated)); // waiting for its action
        p.push_frame(t(33), 9);
        let out = p.push_action(act(33, 1));
        assert_eq!(out[0].1, 1, "the first copy wins");
        p.push_frame(t(33), 9); // the newest pair's frame again
        p.push_frame(t(0), 0); // late
        assert_eq!(p.counts.frames_repeated, 3);
        assert_eq!(p.counts.frames_stale, 1);
        assert_eq!(p.counts.pairs, 1);
        assert_eq!(p.counts.frames_unpaired, 0);
    }

    #[test]
    fn the_next_unpaired_frame_follows_the_last_pair() {
        let mut p = Pairer::default();
        p.push_frame(t(0), 0);
        assert_eq!(p.next_unpaired_frame().map(|f| f.1), Some(0));
        p.push_action(act(0, 0));
        assert!(p.next_unpaired_frame().is_none());
        p.push_frame(t(33), 1);
        assert_eq!(p.next_unpaired_frame().map(|f| f.1), Some(1));
        // An action waiting for a frame that is not here: the stream has moved on.
        p.push_action(act(66, 2));
        assert!(p.next_unpaired_frame().is_none());
    }

    fn at(sec: i32) -> Time {
        Time { sec, nanosec: 0 }
    }

    fn act_at(stamp: Time, episode: u32, step: u64) -> CartPoleAction {
        CartPoleAction {
            header: Header::new(stamp),
            step,
            episode,
            action: 0,
        }
    }

    #[test]
    fn a_pair_at_the_end_of_time_does_not_stall_the_pairing() {
        let mut p = Pairer::default();
        p.push_frame(at(i32::MAX), 0);
        assert_eq!(p.push_action(act_at(at(i32::MAX), 0, 0)).len(), 1);
        // Real frames again: far older than the poisoned pair, so the pairing starts over.
        assert!(p.push_frame(at(100), 1).is_empty());
        assert_eq!(p.push_action(act_at(at(100), 0, 1)).len(), 1);
        assert_eq!(p.push_action(act_at(at(101), 0, 2)).len(), 0);
        assert_eq!(p.push_frame(at(101), 2).len(), 1);
        assert_eq!(p.counts.restarts, 1);
        assert_eq!(p.counts.pairs, 3);
    }

    #[test]
    fn a_new_episode_with_an_older_clock_restarts_the_pairing() {
        let mut p = Pairer::default();
        let ms = |n: u32| Time {
            sec: 50,
            nanosec: n * 1_000_000,
        };
        p.push_frame(ms(500), 0);
        p.push_action(act_at(ms(500), 3, 10));
        // The source restarted 400 ms back in time (under CLOCK_JUMP_S): its frames look stale,
        // but the first action of its new episode starts the pairing over.
        assert!(p.push_frame(ms(100), 1).is_empty());
        assert_eq!(p.counts.frames_stale, 1);
        assert!(p.push_action(act_at(ms(100), 0, 0)).is_empty());
        assert_eq!(p.counts.restarts, 1);
        assert_eq!(p.push_frame(ms(133), 2).len(), 0);
        assert_eq!(p.push_action(act_at(ms(133), 0, 1)).len(), 1);
        assert_eq!(p.counts.pairs, 2);
    }

    #[test]
    fn pending_queues_are_bounded() {
        let mut p = Pairer::default();
        for i in 0..20 {
            p.push_frame(t(i), i);
        }
        assert_eq!(p.frames.len(), MAX_PENDING);
        assert_eq!(p.counts.frames_unpaired, 12);
    }

    mod properties {
        use super::*;
        use proptest::prelude::*;

        /// Anything a wire can carry: any stamp (nanoseconds beyond a second included), step
        /// and episode, frames and actions in any order.
        fn wire_event() -> impl Strategy<Value = (bool, i32, u32, u64, u32)> {
            (
                any::<bool>(),
                any::<i32>(),
                any::<u32>(),
                any::<u64>(),
                any::<u32>(),
            )
        }

        proptest! {
            #[test]
            fn garbage_never_panics_grows_or_stalls_the_pairing(
                garbage in proptest::collection::vec(wire_event(), 0..64),
            ) {
                let mut p = Pairer::default();
                for (is_frame, sec, nanosec, step, episode) in garbage {
                    let stamp = Time { sec, nanosec };
                    if is_frame {
                        p.push_frame(stamp, ());
                    } else {
                        p.push_action(CartPoleAction {
                            header: Header::new(stamp),
                            step,
                            episode,
                            action: 0,
                        });
                    }
                    prop_assert!(p.frames.len() <= MAX_PENDING && p.actions.len() <= MAX_PENDING);
                }
                // Then a clean camera at 30 Hz: after a few seconds every step pairs again.
                let base = 1_700_000_000i64 * 1_000_000_000;
                let mut last_ok = 0;
                for k in 0..150u64 {
                    let stamp = Time::from_nanos(base + k as i64 * 33_333_333);
                    p.push_frame(stamp, ());
                    let pairs = p.push_action(CartPoleAction {
                        header: Header::new(stamp),
                        step: k,
                        episode: 7,
                        action: 0,
                    });
                    if pairs.len() == 1 && pairs[0].2.step == k {
                        last_ok += 1;
                    } else {
                        last_ok = 0;
                    }
                }
                prop_assert!(last_ok >= 50, "only the last {last_ok} clean steps paired");
            }
        }
    }
}
