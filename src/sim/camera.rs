//! The simulated camera: how a state becomes the 64x64 frame the estimator sees, along one of
//! two render paths (straight at 64x64, or gymnasium's 600x400 frame area-resized as a real
//! camera's image would be).

use serde::{Deserialize, Serialize};

use super::{Renderer, State};
use crate::vision::{FRAME_BYTES, FRAME_SIDE, Preprocessor};

/// How 64x64 frames are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
pub enum RenderPath {
    /// Render the scaled geometry straight at 64x64 (fast; see `cartpole bench sim` for how close
    /// it is to the resized frame).
    Direct64,
    /// Render gymnasium's 600x400 frame, then area-resize: what the camera pipeline does.
    Resize600x400,
}

impl RenderPath {
    pub fn name(self) -> &'static str {
        match self {
            RenderPath::Direct64 => "direct64",
            RenderPath::Resize600x400 => "resize600x400",
        }
    }
}

/// Makes 64x64 frames from states along one render path.
pub struct FrameMaker {
    path: RenderPath,
    renderer: Renderer,
    pre: Preprocessor,
}

impl FrameMaker {
    pub fn new(path: RenderPath) -> Self {
        let (w, h) = match path {
            RenderPath::Direct64 => (FRAME_SIDE, FRAME_SIDE),
            RenderPath::Resize600x400 => (600, 400),
        };
        Self {
            path,
            renderer: Renderer::new(w, h).expect("valid size"),
            pre: Preprocessor::new(None),
        }
    }

    /// Writes the 64x64 RGB8 frame of `state` into `out` (64 x 64 x 3 bytes).
    pub fn make_into(&mut self, state: &State, out: &mut [u8]) {
        let out: &mut [u8; FRAME_BYTES] = out.try_into().expect("a 64x64x3 slot");
        match self.path {
            RenderPath::Direct64 => self.renderer.render_into(state, out),
            RenderPath::Resize600x400 => {
                let img = self.renderer.render(state);
                self.pre
                    .to_frame64_into(&img, out)
                    .expect("rendered frames are valid");
            }
        }
    }
}
