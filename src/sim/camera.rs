//! The simulated camera: how a state becomes the 64x64 frame the estimator sees, along one of
//! two render paths (straight at 64x64, or gymnasium's 600x400 frame area-resized as a real
//! camera's image would be).

use serde::{Deserialize, Serialize};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::{CameraModel, Renderer, State};
use crate::vision::{FRAME_BYTES, FRAME_SIDE, FrameFront, Preprocessor, Window};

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

/// Makes 64x64 frames from states along one render path, or through a camera model.
pub struct FrameMaker {
    path: RenderPath,
    renderer: Renderer,
    pre: Preprocessor,
    /// What a camera model's 600x400 frames go through to 64x64.
    front: Box<dyn FrameFront>,
    /// A camera other than gymnasium's: frames are rendered at 600x400 through it, developed
    /// (light, blur, noise, JPEG) and area-resized, whatever the path.
    camera: Option<Camera>,
}

struct Camera {
    model: CameraModel,
    renderer: Renderer,
    rng: ChaCha8Rng,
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
            front: Box::new(Preprocessor::new(None)),
            camera: None,
        }
    }

    /// Looks through `model` from now on (None or gymnasium's camera: the plain path); `seed`
    /// drives its sensor noise.
    pub fn set_camera(&mut self, model: Option<CameraModel>, seed: u64) {
        self.set_camera_through(model, None, seed);
    }

    /// As [`set_camera`](Self::set_camera), the frames then cut through a calibrated window
    /// (see `perception::calibration`) before the resize.
    pub fn set_camera_through(
        &mut self,
        model: Option<CameraModel>,
        window: Option<Window>,
        seed: u64,
    ) {
        let front = Box::new(Preprocessor::new(None).with_window(window));
        self.set_camera_front(model, window, front, seed);
    }

    /// As [`set_camera_through`](Self::set_camera_through), a camera model's frames then going
    /// through `front` (which may learn from them, as a node's front end does); the plain path
    /// cuts through `window` alone.
    pub fn set_camera_front(
        &mut self,
        model: Option<CameraModel>,
        window: Option<Window>,
        front: Box<dyn FrameFront>,
        seed: u64,
    ) {
        self.pre = Preprocessor::new(None).with_window(window);
        self.front = front;
        self.camera = model.filter(|m| !m.is_gymnasium()).map(|model| {
            let mut renderer = Renderer::new(600, 400).expect("valid size");
            model.configure(&mut renderer);
            Camera {
                model,
                renderer,
                rng: ChaCha8Rng::seed_from_u64(seed ^ 0xCA_3E_7A),
            }
        });
    }

    /// Whether the camera front's view changed since the last call ([`FrameFront`]).
    pub fn take_view_change(&mut self) -> bool {
        self.camera.is_some() && self.front.take_view_change()
    }

    /// Writes the 64x64 RGB8 frame of `state` into `out` (64 x 64 x 3 bytes).
    pub fn make_into(&mut self, state: &State, out: &mut [u8]) {
        let out: &mut [u8; FRAME_BYTES] = out.try_into().expect("a 64x64x3 slot");
        if let Some(cam) = &mut self.camera {
            let mut img = cam.renderer.render(state);
            cam.model
                .develop(&mut img.data, img.width, img.height, &mut cam.rng);
            self.front
                .to_frame64_into(&img, out)
                .expect("rendered frames are valid");
            return;
        }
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
