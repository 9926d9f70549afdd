//! The sim's camera end to end: the renderer pointed through the lens (gymnasium's camera, a
//! fixed camera model, or one drawn per episode) and the lens's noise, turning a state into the
//! bytes of its frame.
//!
//! A frame can also be made ahead: while a lockstep step waits for its command, the frame each
//! action would lead to is rendered and developed, so that once the command comes its frame is
//! ready and the render leaves the step's chain (render, transport, estimator, controller,
//! command). A frame made ahead is byte for byte the frame made afresh: the renderer draws any
//! state the same whatever it drew before, and the lens's noise moves on from the same state.

use std::path::Path;

use anyhow::Result;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{Action, CameraModel, CameraRanges, CartPoleEnv, Renderer, State};

/// The camera the sim looks through: gymnasium's, a fixed model, or one drawn per episode.
pub struct Lens {
    fixed: Option<CameraModel>,
    ranges: Option<CameraRanges>,
    current: Option<CameraModel>,
    rng: ChaCha8Rng,
}

impl Lens {
    /// A fixed camera model (`camera`), a range to draw one from per episode (`randomize`), or
    /// gymnasium's camera when neither is given.
    pub fn load(camera: Option<&Path>, randomize: Option<&Path>, seed: u64) -> Result<Self> {
        Ok(Self {
            fixed: camera.map(CameraModel::load).transpose()?,
            ranges: randomize.map(CameraRanges::load).transpose()?,
            current: None,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The renderer's pinhole through this camera's pose: zoom scales the focal lengths, the
    /// shift moves the principal point (roll is left out of K).
    fn k(&self, renderer: &Renderer) -> [f64; 9] {
        let mut k = renderer.pinhole_k();
        if let Some(m) = &self.current {
            let p = &m.pose;
            let (sx, sy) = (
                renderer.width() as f64 / 600.0,
                renderer.height() as f64 / 400.0,
            );
            k[0] *= p.zoom;
            k[4] *= p.zoom;
            k[2] += p.offset_x_px * sx;
            k[5] += p.offset_y_px * sy;
        }
        k
    }

    /// Points the renderer for an episode (a new draw from the ranges, seeded by its seed).
    fn start_episode(&mut self, renderer: &mut Renderer, episode_seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(episode_seed ^ 0xCA_3E_7A);
        self.current = match (&self.fixed, &self.ranges) {
            (Some(m), _) => Some(m.clone()),
            (None, Some(r)) => Some(r.sample(&mut self.rng)),
            (None, None) => None,
        };
        CameraModel::configure(
            self.current.as_ref().unwrap_or(&CameraModel::default()),
            renderer,
        );
    }

    /// Develops a rendered frame with the noise generator in state `noise`; returns the
    /// generator's state after it. What it draws does not depend on the frame's bytes.
    fn develop_from(
        &self,
        frame: &mut [u8],
        width: usize,
        height: usize,
        noise: &ChaCha8Rng,
    ) -> ChaCha8Rng {
        let mut rng = noise.clone();
        if let Some(m) = &self.current {
            m.develop(frame, width, height, &mut rng);
        }
        rng
    }
}

/// One frame's bytes and the noise it was developed with (for [`Shutter::expose_again`]).
pub struct Exposure {
    pub frame: Vec<u8>,
    pub noise: ChaCha8Rng,
}

/// A frame made ahead: the state it shows, its exposure, and the noise generator after it.
struct Ahead {
    state: State,
    exposure: Exposure,
    after: ChaCha8Rng,
}

/// The renderer and the lens, with the frames made ahead for the next step.
pub struct Shutter {
    renderer: Renderer,
    lens: Lens,
    ahead: Vec<Ahead>,
    taken_ahead: u64,
}

impl Shutter {
    pub fn new(renderer: Renderer, lens: Lens) -> Self {
        Self {
            renderer,
            lens,
            ahead: Vec::with_capacity(Action::ALL.len()),
            taken_ahead: 0,
        }
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// The renderer's pinhole through the lens's pose: what `sensor_msgs/CameraInfo` carries.
    pub fn k(&self) -> [f64; 9] {
        self.lens.k(&self.renderer)
    }

    /// A new episode: the lens's camera and noise for it; frames made ahead are dropped.
    pub fn start_episode(&mut self, episode_seed: u64) {
        self.ahead.clear();
        self.lens.start_episode(&mut self.renderer, episode_seed);
    }

    /// The frame of `state`: the one made ahead if there is one, else rendered and developed
    /// now. Either way the noise moves on as developing it now would have moved it.
    pub fn expose(&mut self, state: &State) -> Exposure {
        let made_ahead = self.ahead.drain(..).find(|a| a.state == *state);
        if let Some(a) = made_ahead {
            self.lens.rng = a.after;
            self.taken_ahead += 1;
            return a.exposure;
        }
        let noise = self.lens.rng.clone();
        let (frame, after) = self.make(state, &noise);
        self.lens.rng = after;
        Exposure { frame, noise }
    }

    /// The frame [`Shutter::expose`] gave for `state` with `noise`, made again byte for byte
    /// (a lockstep resend keeps no copy of the frame it sent).
    pub fn expose_again(&mut self, state: &State, noise: &ChaCha8Rng) -> Vec<u8> {
        self.make(state, noise).0
    }

    /// Makes ahead the frame that `action` would lead to from `env`'s state, unless that step
    /// ends the episode (the next frame is then a new episode's first).
    pub fn expose_ahead(&mut self, env: &CartPoleEnv, action: Action) {
        let mut next = env.clone();
        let out = next.step(action);
        if out.done() {
            return;
        }
        let noise = self.lens.rng.clone();
        let (frame, after) = self.make(&out.state, &noise);
        self.ahead.push(Ahead {
            state: out.state,
            exposure: Exposure { frame, noise },
            after,
        });
    }

    /// Frames made ahead that became the next frame.
    pub fn taken_ahead(&self) -> u64 {
        self.taken_ahead
    }

    /// Renders `state` and develops it with the noise generator in state `noise`; returns the
    /// frame and the generator's state after it.
    fn make(&mut self, state: &State, noise: &ChaCha8Rng) -> (Vec<u8>, ChaCha8Rng) {
        let mut frame = self.renderer.render(state).data;
        let (w, h) = (self.renderer.width(), self.renderer.height());
        let after = self.lens.develop_from(&mut frame, w, h, noise);
        (frame, after)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    /// A camera file from the repository: a fixed model, or with `randomize` a range.
    fn shutter(camera: Option<&str>, w: usize, h: usize) -> Shutter {
        let path = camera.map(|c| Path::new(env!("CARGO_MANIFEST_DIR")).join(c));
        let lens = match path {
            Some(p) if p.ends_with("randomize.toml") => Lens::load(None, Some(&p), 3),
            p => Lens::load(p.as_deref(), None, 3),
        }
        .expect("camera file");
        Shutter::new(Renderer::new(w, h).expect("renderer"), lens)
    }

    /// Plays `steps` random steps over episodes, one shutter exposing each frame afresh and the
    /// other from frames made ahead for both actions; returns how many were taken ahead.
    fn play_both_ways(camera: Option<&str>, w: usize, h: usize, steps: usize) -> u64 {
        let (mut fresh, mut ahead) = (shutter(camera, w, h), shutter(camera, w, h));
        let mut policy = ChaCha8Rng::seed_from_u64(11);
        let mut episode = 0u64;
        let mut env = CartPoleEnv::new(episode).with_max_steps(40);
        fresh.start_episode(episode);
        ahead.start_episode(episode);
        for step in 0..steps {
            let state = env.state();
            let (a, b) = (fresh.expose(&state), ahead.expose(&state));
            assert!(
                a.frame == b.frame,
                "step {step}: the frame made ahead differs"
            );
            if step % 7 == 3 {
                let again = ahead.expose_again(&state, &b.noise);
                assert!(
                    again == a.frame,
                    "step {step}: the frame made again differs"
                );
            }
            for action in Action::ALL {
                ahead.expose_ahead(&env, action);
            }
            let action = Action::ALL[policy.random_range(0..2)];
            if env.step(action).done() {
                episode += 1;
                env = CartPoleEnv::new(episode).with_max_steps(40);
                fresh.start_episode(episode);
                ahead.start_episode(episode);
            }
        }
        assert_eq!(fresh.taken_ahead(), 0);
        ahead.taken_ahead()
    }

    #[test]
    fn a_frame_made_ahead_is_the_frame_made_afresh() {
        // Gymnasium's camera (the frame drawn over the last one), a camera model with light,
        // blur, noise and JPEG, one with its view moved (the whole frame drawn), and a camera
        // drawn per episode.
        for (camera, w, h) in [
            (None, 600, 400),
            (None, 97, 61),
            (Some("docs/cameras/rig_like.toml"), 160, 120),
            (Some("docs/cameras/shift_right_6px.toml"), 128, 128),
            (Some("docs/cameras/randomize.toml"), 96, 64),
        ] {
            let steps = 120;
            let taken = play_both_ways(camera, w, h, steps);
            // Every frame but an episode's first was made ahead.
            assert!(
                taken as usize >= steps - steps / 8,
                "{camera:?}: {taken} of {steps} frames taken ahead"
            );
        }
    }
}
