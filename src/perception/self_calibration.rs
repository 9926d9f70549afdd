//! A camera without a calibration file calibrates itself from its own first seconds of frames,
//! as `cartpole calibrate` does without states ([`Calibration::from_measurements`]): the roll,
//! the cart's row and the scale from the track line and the cart's width, x = 0 where the
//! episodes start if that is clearly off the image's centre (`HomeRule::UnlessNearCentre`).
//! So a camera as it is comes, after its first frames, to be seen through the window the
//! estimator learnt, and the operator does nothing.
//!
//! Why: the any-camera estimator is trained on calibrated windows; seen as it is, a camera
//! rolled by 1.5° doubled its theta error (docs/cameras.md, "What limits 'as it is'"). The fit
//! runs after 1, 2, 4, ... frames, so the window settles within the first second, and stops
//! after `LEARNING_FRAMES`: a fixed camera's geometry does not change, and a window that kept
//! moving would move the estimates with it.

use super::calibration::{Calibration, FrameReference, HomeRule};
use super::frame_geometry::{self, FrameGeometry};
use super::wall::{WallFit, WallFlattener};
use crate::vision::{Crop, Frame64, ImageError, Preprocessor, RgbImage, Window};

/// Frames it learns from, then holds: 10 s at 30 Hz, what `cartpole calibrate` reads.
pub const LEARNING_FRAMES: usize = 300;
/// A learnt window closer than this to the whole frame (pixels at the corners, degrees) is the
/// whole frame: our own camera then keeps the exact resize the estimator was trained on, not
/// a resampling that differs from it only by the fit's noise.
const SAME_AS_FRAME_PX: f64 = 0.5;
const SAME_AS_FRAME_DEG: f64 = 0.05;

/// The smallest frame it calibrates: the detectors' rows and bins were set at 600x400; at
/// 128x128 the track line is one faint pixel and the cart 11 px wide.
const MIN_WIDTH: usize = 300;
const MIN_HEIGHT: usize = 200;

fn large_enough(w: usize, h: usize) -> bool {
    w >= MIN_WIDTH && h >= MIN_HEIGHT
}

#[derive(Debug, Clone, Default)]
pub struct SelfCalibration {
    size: Option<(usize, usize)>,
    reference: Option<FrameReference>,
    seen: Vec<Option<FrameGeometry>>,
    next_fit: usize,
    calibration: Option<Calibration>,
}

impl SelfCalibration {
    /// Learns from `img`: the new calibration where this frame brought one. A frame of
    /// another size is another camera: it starts over. (The camera front measures each frame
    /// once for this and the wall, and calls [`learn`](Self::learn).)
    #[cfg(test)]
    pub fn observe(&mut self, img: &RgbImage) -> Option<Calibration> {
        let size = (img.width, img.height);
        let seen = self.learning(size).then(|| frame_geometry::measure(img));
        self.learn(size, seen.flatten())
    }

    /// Whether it still learns from frames of this size (a new size: yes, it starts over).
    pub fn learning(&self, (w, h): (usize, usize)) -> bool {
        large_enough(w, h) && (self.size != Some((w, h)) || self.seen.len() < LEARNING_FRAMES)
    }

    /// [`observe`](Self::observe) of a frame of `size` already measured as `seen`.
    pub fn learn(
        &mut self,
        size: (usize, usize),
        seen: Option<FrameGeometry>,
    ) -> Option<Calibration> {
        if self.size != Some(size) {
            *self = Self {
                size: Some(size),
                reference: large_enough(size.0, size.1)
                    .then(|| FrameReference::new(size.0, size.1))
                    .flatten(),
                next_fit: 1,
                ..Self::default()
            };
        }
        let reference = self.reference.as_ref()?;
        if self.seen.len() >= LEARNING_FRAMES {
            return None;
        }
        self.seen.push(seen);
        if self.seen.len() < self.next_fit {
            return None;
        }
        self.next_fit = (self.next_fit * 2).min(LEARNING_FRAMES);
        let fit = Calibration::from_measurements(
            &self.seen,
            reference,
            size.0,
            size.1,
            HomeRule::UnlessNearCentre,
        )?;
        self.calibration = Some(fit);
        Some(fit)
    }

    /// The latest fit, if any frame has shown the track line and the whole cart.
    pub fn calibration(&self) -> Option<&Calibration> {
        self.calibration.as_ref()
    }

    /// Frames learnt from so far (of this size).
    pub fn frames(&self) -> usize {
        self.seen.len()
    }
}

/// A camera's frames to the estimator's 64x64 input: through its calibration file's window, a
/// crop, or, with neither, the window it learns itself ([`SelfCalibration`]); and, unless
/// cropped, with the wall behind the cart learnt and flattened ([`WallFlattener`]).
pub struct CameraFront {
    pre: Preprocessor,
    learner: Option<SelfCalibration>,
    wall: Option<WallFlattener>,
    /// The window it looks through now (None: the whole frame, or the crop).
    window: Option<Window>,
    /// Whether the window or the flattened wall changed since `take_view_change`.
    view_changed: bool,
}

impl crate::vision::FrameFront for CameraFront {
    fn to_frame64_into(&mut self, img: &RgbImage, out: &mut Frame64) -> Result<(), ImageError> {
        CameraFront::to_frame64_into(self, img, out)
    }

    fn take_view_change(&mut self) -> bool {
        CameraFront::take_view_change(self)
    }
}

impl CameraFront {
    /// Through `window` (a camera file's), else `crop`, else, with `self_calibrate`, the
    /// window it learns; else the whole frame. With `flatten_wall` and no crop, frames of
    /// 300x200 and more have their wall flattened once it is learnt.
    pub fn new(
        crop: Option<Crop>,
        window: Option<Window>,
        self_calibrate: bool,
        flatten_wall: bool,
    ) -> Self {
        let learns = crop.is_none() && window.is_none() && self_calibrate;
        Self {
            pre: Preprocessor::new(crop).with_window(window),
            learner: learns.then(SelfCalibration::default),
            wall: (crop.is_none() && flatten_wall).then(WallFlattener::default),
            window,
            view_changed: false,
        }
    }

    /// With no camera file: it calibrates itself and flattens the wall.
    pub fn self_calibrating() -> Self {
        Self::new(None, None, true, true)
    }

    pub fn to_frame64_into(&mut self, img: &RgbImage, out: &mut Frame64) -> Result<(), ImageError> {
        let size = (img.width, img.height);
        let large = large_enough(size.0, size.1);
        let wants = self.learner.as_ref().is_some_and(|l| l.learning(size))
            || (large && self.wall.as_ref().is_some_and(|w| w.learning(size)));
        let seen = wants.then(|| frame_geometry::measure(img)).flatten();
        if let Some(cal) = self.learner.as_mut().and_then(|l| l.learn(size, seen)) {
            let whole = (cal.window.x.abs().max(cal.window.y.abs()) < SAME_AS_FRAME_PX)
                && (cal.window.width - img.width as f64).abs() < SAME_AS_FRAME_PX
                && (cal.window.height - img.height as f64).abs() < SAME_AS_FRAME_PX
                && cal.window.roll_deg.abs() < SAME_AS_FRAME_DEG;
            let window = (!whole).then_some(cal.window);
            self.view_changed |= window != self.window;
            self.window = window;
            self.pre.set_window(self.window);
        }
        let Some(wall) = self.wall.as_mut().filter(|_| large) else {
            return self.pre.to_frame64_into(img, out);
        };
        let before = wall.fit_report();
        wall.observe(img, seen.as_ref(), self.window.as_ref());
        let frame = wall.flatten(img, self.window.as_ref());
        // A new fit (each is made at a later frame count, so its report differs) changes the
        // frames it flattens, or starts or stops flattening them.
        let after = wall.fit_report();
        let flattens = |f: Option<WallFit>| f.is_some_and(|f| f.flattening);
        self.view_changed |= after != before && (flattens(before) || flattens(after));
        let done = self.pre.to_frame64_into(frame.image(), out);
        wall.recycle(frame);
        done
    }

    /// Whether its window or its flattened wall changed since the last call: the frames made
    /// before were made another way ([`crate::perception::Perception::view_changed`]).
    pub fn take_view_change(&mut self) -> bool {
        std::mem::take(&mut self.view_changed)
    }

    /// The window it looks through now (None: the whole frame, or the crop).
    pub fn window(&self) -> Option<&Window> {
        self.window.as_ref()
    }

    /// The self-calibration, where it runs.
    pub fn learner(&self) -> Option<&SelfCalibration> {
        self.learner.as_ref()
    }

    /// The learnt wall, once fitted.
    pub fn wall(&self) -> Option<WallFit> {
        self.wall.as_ref().and_then(WallFlattener::fit_report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera_model::Pose;
    use crate::sim::{CameraModel, Renderer, State};

    /// A rolled, zoomed, lowered camera: after its first frames the front end sees it through
    /// the window a calibration from frames finds, and the 64x64 frame is the reference
    /// camera's within what the calibration's own test allows.
    #[test]
    fn a_camera_calibrates_itself_from_its_first_frames() {
        let cam = CameraModel {
            pose: Pose {
                offset_x_px: 0.0,
                offset_y_px: 14.0,
                zoom: 1.06,
                roll_deg: 1.3,
            },
            ..Default::default()
        };
        let mut r = Renderer::new(600, 400).unwrap();
        cam.configure(&mut r);
        let frames: Vec<_> = (0..40)
            .map(|i| r.render(&State::new(0.2 * (i as f64 * 0.3).sin(), 0.0, 0.04, 0.0)))
            .collect();
        let mut front = CameraFront::self_calibrating();
        let mut out = [0u8; crate::vision::FRAME_BYTES];
        // Frames after which the view changed (a window learnt, a wall fitted to flatten).
        let mut changed = Vec::new();
        for (i, f) in frames.iter().enumerate() {
            front.to_frame64_into(f, &mut out).unwrap();
            if front.take_view_change() {
                changed.push(i + 1);
            }
        }
        // The white wall is the reference's own: only the window changes what frames become,
        // at each of the learner's fits (after 1, 2, 4, ... frames).
        assert_eq!(changed, [1, 2, 4, 8, 16, 32], "view changes");
        let learnt = *front.learner().unwrap().calibration().unwrap();
        assert_eq!(front.learner().unwrap().frames(), 40);
        // Its fits are the calibration's from frames alone over the frames seen (here no
        // episode starts: x = 0 at the image's centre under either rule).
        assert_eq!(Some(learnt), Calibration::from_frames(&frames[..32]));
        assert!((learnt.track.roll_deg - 1.3).abs() < 0.1, "{learnt:?}");

        crate::perception::calibration::assert_seen_as_the_reference_sees(&mut r, |img| {
            front.to_frame64_into(img, &mut out).unwrap();
            out
        });
    }

    /// Our own camera learns the whole frame: its 64x64 frames stay exactly as they were.
    #[test]
    fn our_own_camera_keeps_its_frames_exactly() {
        let mut r = Renderer::new(600, 400).unwrap();
        let mut front = CameraFront::self_calibrating();
        let mut plain = Preprocessor::new(None);
        let mut out = [0u8; crate::vision::FRAME_BYTES];
        for i in 0..20 {
            let img = r.render(&State::new(0.3 * (i as f64 * 0.4).sin(), 0.0, 0.05, 0.1));
            front.to_frame64_into(&img, &mut out).unwrap();
            assert_eq!(out, plain.to_frame64(&img).unwrap(), "frame {i}");
            assert!(!front.take_view_change(), "frame {i}: nothing changed");
        }
        assert!(front.learner().unwrap().calibration().is_some());
    }

    /// Small frames (a 128x128 sim) are left as they are, and a new size starts over.
    #[test]
    fn small_frames_are_not_calibrated_and_a_new_size_starts_over() {
        let mut learner = SelfCalibration::default();
        let small = Renderer::new(128, 128)
            .unwrap()
            .render(&State::new(0.0, 0.0, 0.0, 0.0));
        assert_eq!(learner.observe(&small), None);
        assert_eq!(learner.frames(), 0);
        let large = Renderer::new(600, 400)
            .unwrap()
            .render(&State::new(0.1, 0.0, 0.0, 0.0));
        let fit = learner.observe(&large).expect("a fit from the first frame");
        assert!(fit.track.roll_deg.abs() < 0.05, "{fit:?}");
        assert_eq!(learner.frames(), 1);
        assert_eq!(learner.observe(&small), None);
        assert_eq!(learner.frames(), 0);
    }
}
