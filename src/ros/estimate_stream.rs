//! Frames and applied actions as they come off a wire or out of a bag, into perception: pairs
//! each frame with the action applied after it by stamp (in either arrival order), keys the
//! pair by the action's (episode, step), and, for a model of the current target, hands on the
//! frame after the newest pair as the next step's. The estimator node and `cartpole estimate
//! --bag` both go through this, so a bag is estimated exactly as the node estimates it live.

use super::msgs::{CartPoleAction, Time};
use super::pairing::{OldFrame, Pairer, PairingCounts};
use crate::perception::{Estimate, EstimateTarget, Features, Perception, StepKey};
use crate::sim::Action;

/// An estimate perception made due, with the stamp of the newest frame it used.
#[derive(Debug, Clone)]
pub struct Due {
    pub estimate: Estimate,
    pub stamp: Time,
}

pub struct EstimateStream {
    pub perception: Perception,
    pairer: Pairer<Features>,
    /// The step of the newest frame-and-action pair given to perception.
    newest_pair: Option<StepKey>,
}

impl EstimateStream {
    pub fn new(perception: Perception) -> Self {
        Self {
            perception,
            pairer: Pairer::default(),
            newest_pair: None,
        }
    }

    pub fn pairing_counts(&self) -> PairingCounts {
        self.pairer.counts
    }

    /// Whether a frame stamped `stamp` is refused, late or repeated (counted either way): asked
    /// before the frame is decoded and encoded, so such frames cost nothing.
    pub fn refuse_old_frame(&mut self, stamp: Time) -> Option<OldFrame> {
        self.pairer.refuse_old(stamp)
    }

    /// A frame (already through the CNN) captured at `stamp`.
    pub fn frame(&mut self, stamp: Time, features: Features) -> Vec<Due> {
        let pairs = self.pairer.push_frame(stamp, features);
        self.after(pairs)
    }

    /// An applied action; `None` when its action index is not a push (the caller rejects it).
    pub fn action(&mut self, applied: CartPoleAction) -> Option<Vec<Due>> {
        Action::from_index(applied.action)?;
        let pairs = self.pairer.push_action(applied);
        Some(self.after(pairs))
    }

    fn after(&mut self, pairs: Vec<(Time, Features, CartPoleAction)>) -> Vec<Due> {
        let mut due = Vec::new();
        for (stamp, features, applied) in pairs {
            let key = StepKey::new(applied.episode, applied.step);
            let action = Action::from_index(applied.action).expect("checked on arrival");
            let at_frame = self.perception.frame_features(key, features);
            let at_action = self.perception.action(key, action);
            due.extend(
                [at_frame, at_action]
                    .into_iter()
                    .flatten()
                    .map(|estimate| Due { estimate, stamp }),
            );
            self.newest_pair = Some(key);
        }
        // The current target: the frame after the newest pair stands for the next step; with
        // the pairs before it, it gives that step's state as soon as it is here.
        if self.perception.target() == EstimateTarget::Current
            && let Some(newest) = self.newest_pair
            && let Some(next) = newest.step.checked_add(1)
            && let Some((stamp, features)) = self.pairer.next_unpaired_frame()
        {
            let (stamp, features) = (*stamp, features.clone());
            let key = StepKey::new(newest.episode, next);
            if let Some(estimate) = self.perception.frame_features(key, features) {
                due.push(Due { estimate, stamp });
            }
        }
        due
    }
}
