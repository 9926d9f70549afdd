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

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct PairingCounts {
    pub pairs: u64,
    /// Frames no action ever named (dropped when an action named a later one, or on overflow).
    pub frames_unpaired: u64,
    /// Actions whose frame never arrived.
    pub actions_unpaired: u64,
    /// Frames older than one already paired (late or duplicate stamps).
    pub frames_stale: u64,
}

pub struct Pairer<F> {
    frames: VecDeque<(Time, F)>,
    actions: VecDeque<CartPoleAction>,
    /// Stamp of the newest frame used; anything at or before it is stale.
    last_paired: Option<Time>,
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
        if self.last_paired.is_some_and(|t| stamp <= t) {
            self.counts.frames_stale += 1;
            return Vec::new();
        }
        // Keep the queue sorted by stamp; a duplicate stamp replaces nothing (first one wins).
        match self.frames.binary_search_by_key(&stamp, |(t, _)| *t) {
            Ok(_) => {
                self.counts.frames_stale += 1;
                return Vec::new();
            }
            Err(i) => self.frames.insert(i, (stamp, frame)),
        }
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
            if self.last_paired.is_some_and(|p| t < p) {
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
                    self.last_paired = Some(stamp);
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
    fn duplicate_and_late_frames_are_stale() {
        let mut p = Pairer::default();
        p.push_frame(t(33), 1);
        p.push_frame(t(33), 9);
        p.push_action(act(33, 1));
        p.push_frame(t(0), 0);
        assert_eq!(p.counts.frames_stale, 2);
        assert_eq!(p.counts.pairs, 1);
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

    #[test]
    fn pending_queues_are_bounded() {
        let mut p = Pairer::default();
        for i in 0..20 {
            p.push_frame(t(i), i);
        }
        assert_eq!(p.frames.len(), MAX_PENDING);
        assert_eq!(p.counts.frames_unpaired, 12);
    }
}
