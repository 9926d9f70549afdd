//! Camera calibration: where the track lies in a camera's image and how many pixels make a
//! metre. No frame can tell a camera moved sideways from a cart moved the other way, nor a zoom
//! from a longer track, so these come from frames with known cart positions (a recording with
//! measured states). The result is a [`Window`]: the region of the camera's image that shows
//! what the reference camera (our renderer, which the estimator learned on) shows, which the
//! preprocessor then cuts and resizes instead of the whole image.

use serde::{Deserialize, Serialize};

use super::frame_geometry;
use crate::sim::{Renderer, State};
use crate::vision::{RgbImage, Window};

/// Pixels count as the (black) cart when no channel exceeds this.
const DARK: u8 = 50;

/// The share of the image width the cart's centre must span for the fit to measure a roll.
/// The detected centre's row wobbles by ~0.05 px from frame to frame with the pixels JPEG and
/// the wall leave at the cart's edges, and a 0.1° roll rises 0.1 px over 57 px: over a shorter
/// span the wobble is the slope. A balancing loop's 10 s kept the cart within 7 px (a checker
/// wall, JPEG 90: a 0.43° roll out of a level camera, which turned the window and cost theta).
pub const MIN_ROLL_SPAN: f64 = 0.1;

/// Centre of the cart in the image, `(column, row)` in pixel-centre coordinates: the mean of
/// the dark pixels whose neighbours a few rows above and below are dark too (the cart is a
/// solid block; the track line is a pixel or two thick, at any roll). None without a cart.
pub fn cart_centre(img: &RgbImage) -> Option<(f64, f64)> {
    let (w, h) = (img.width, img.height);
    let d = ((3.0 * h as f64 / 400.0).round() as usize).max(1);
    let dark = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        img.data[i].max(img.data[i + 1]).max(img.data[i + 2]) <= DARK
    };
    let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
    for y in d..h.saturating_sub(d) {
        for x in 0..w {
            if dark(x, y) && dark(x, y - d) && dark(x, y + d) {
                sx += x as f64 + 0.5;
                sy += y as f64 + 0.5;
                n += 1;
            }
        }
    }
    // Fewer pixels than a tenth of the cart at this size: not a cart.
    let min = (50.0 * 30.0 * (w * h) as f64 / (600.0 * 400.0) / 10.0).max(4.0) as usize;
    (n >= min).then(|| (sx / n as f64, sy / n as f64))
}

/// A camera's track geometry: the image point of x = 0 (column, and the cart centre's row
/// there), pixels per metre along the track, and the track's roll in the image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TrackFit {
    pub centre_px: f64,
    pub px_per_m: f64,
    pub cart_row_px: f64,
    /// Counter-clockwise (as seen) tilt of the track; 0 where it was not measured.
    #[serde(default)]
    pub roll_deg: f64,
    /// Whether the cart moved far enough along the image to measure the roll (else level is
    /// assumed: `MIN_ROLL_SPAN`); false in files written before the roll was fitted.
    #[serde(default)]
    pub roll_measured: bool,
    /// How far the cart's centre moved along the image, pixels (0 in older files).
    #[serde(default)]
    pub span_px: f64,
    /// Whether this came from frames alone, without measured states
    /// ([`Calibration::from_frames`]): x = 0 was then taken at the image's centre, so x and
    /// x_dot are relative to it; false in files written before.
    #[serde(default)]
    pub from_frames: bool,
    /// Frames the fit used.
    pub frames: usize,
    /// RMS distance of the cart's centre from the fitted track, pixels (from frames alone: the
    /// median distance of a frame's track line from the median line, at the image's centre).
    pub residual_px: f64,
}

/// Least squares of the cart's centre on its position x: column and row each a line in x,
/// (u, v) = (u0, v0) + x px_per_m (cos roll, -sin roll). Needs at least 2 frames spread along
/// the track. Where the centres span less than `MIN_ROLL_SPAN` of `width`, the track is taken
/// as level (the row is their mean) and `roll_measured` says so.
pub fn fit(samples: &[(f64, (f64, f64))], width: usize) -> Option<TrackFit> {
    let n = samples.len() as f64;
    if samples.len() < 2 {
        return None;
    }
    let mx = samples.iter().map(|s| s.0).sum::<f64>() / n;
    let mu = samples.iter().map(|s| s.1.0).sum::<f64>() / n;
    let mv = samples.iter().map(|s| s.1.1).sum::<f64>() / n;
    let sxx: f64 = samples.iter().map(|s| (s.0 - mx).powi(2)).sum();
    if sxx < 1e-6 * n {
        return None;
    }
    let au = samples
        .iter()
        .map(|s| (s.0 - mx) * (s.1.0 - mu))
        .sum::<f64>()
        / sxx;
    let av = samples
        .iter()
        .map(|s| (s.0 - mx) * (s.1.1 - mv))
        .sum::<f64>()
        / sxx;
    let columns = samples.iter().map(|s| s.1.0);
    let span_px = columns.clone().fold(f64::MIN, f64::max) - columns.fold(f64::MAX, f64::min);
    let roll_measured = span_px >= MIN_ROLL_SPAN * width as f64;
    let av = if roll_measured { av } else { 0.0 };
    let (bu, bv) = (mu - au * mx, mv - av * mx);
    let residual = (samples
        .iter()
        .map(|s| (s.1.0 - au * s.0 - bu).powi(2) + (s.1.1 - av * s.0 - bv).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Some(TrackFit {
        centre_px: bu,
        px_per_m: au.hypot(av),
        cart_row_px: bv,
        roll_deg: (-av).atan2(au).to_degrees(),
        roll_measured,
        span_px,
        from_frames: false,
        frames: samples.len(),
        residual_px: residual,
    })
}

/// The reference camera (our renderer at this size) measured by the same detector, so that
/// the detector's own bias cancels out.
pub fn reference(width: usize, height: usize) -> TrackFit {
    let mut r = Renderer::new(width, height).expect("a valid image size");
    let samples: Vec<(f64, (f64, f64))> = (-8..=8)
        .filter_map(|i| {
            let x = i as f64 * 0.25;
            cart_centre(&r.render(&State::new(x, 0.0, 0.0, 0.0))).map(|c| (x, c))
        })
        .collect();
    fit(&samples, width).expect("our renderer shows the cart")
}

/// The region of a `width` x `height` camera image that shows what the reference camera's whole
/// image shows (same track centre, scale, cart row and roll).
pub fn window(camera: &TrackFit, width: usize, height: usize) -> Window {
    let r = reference(width, height);
    let k = camera.px_per_m / r.px_per_m;
    // An unmeasured roll means level, as level as the reference.
    let roll_deg = if camera.roll_measured {
        camera.roll_deg - r.roll_deg
    } else {
        0.0
    };
    // The window's corner lies from x = 0's point as the reference image's corner does from
    // its own, scaled and turned with the track.
    let (sin, cos) = roll_deg.to_radians().sin_cos();
    let (du, dv) = (r.centre_px * k, r.cart_row_px * k);
    Window {
        x: camera.centre_px - (du * cos + dv * sin),
        y: camera.cart_row_px - (-du * sin + dv * cos),
        width: width as f64 * k,
        height: height as f64 * k,
        roll_deg,
    }
}

/// What `cartpole calibrate` writes into a camera file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub image_width: usize,
    pub image_height: usize,
    pub track: TrackFit,
    pub window: Window,
}

impl Calibration {
    pub fn from_samples(
        samples: &[(f64, (f64, f64))],
        width: usize,
        height: usize,
    ) -> Option<Self> {
        let track = fit(samples, width)?;
        Some(Self {
            image_width: width,
            image_height: height,
            track,
            window: window(&track, width, height),
        })
    }
}

impl Calibration {
    /// From frames alone, without measured states: the roll and the cart's row from the track
    /// line, the scale from the cart's width (each the median over the frames that show both,
    /// measured against our renderer's by the same detectors); x = 0 is taken at the image's
    /// centre, as a camera aimed at the track's middle sees it. None where no frame shows the
    /// track line and the whole cart.
    pub fn from_frames(frames: &[RgbImage]) -> Option<Self> {
        let (width, height) = frames.first().map(|f| (f.width, f.height))?;
        let measure = |img: &RgbImage| {
            let line = frame_geometry::track_line(img)?;
            Some((line, frame_geometry::cart_width(img, &line)?))
        };
        let mut lines: Vec<_> = frames.iter().filter_map(measure).collect();
        if lines.is_empty() {
            return None;
        }
        let mut renderer = Renderer::new(width, height).ok()?;
        let (r_line, r_width) = measure(&renderer.render(&State::new(0.0, 0.0, 0.0, 0.0)))?;
        let r = reference(width, height);
        let mut pick = |f: fn(&(frame_geometry::TrackLine, f64)) -> f64| {
            lines.sort_by(|a, b| f(a).total_cmp(&f(b)));
            f(&lines[lines.len() / 2])
        };
        let slope = pick(|l| l.0.slope);
        let row = pick(|l| l.0.row_at_centre);
        let k = pick(|l| l.1) / r_width;
        let line = frame_geometry::TrackLine {
            slope,
            row_at_centre: row,
        };
        let centre = width as f64 / 2.0;
        let centre_px = centre + (r.centre_px - centre) * k;
        // The cart-centre detector's row sits where it does on the reference, scaled.
        let cart_row_px =
            line.row_at(centre_px, width) + (r.cart_row_px - r_line.row_at(r.centre_px, width)) * k;
        let residual_px = {
            let mut d: Vec<f64> = lines
                .iter()
                .map(|l| (l.0.row_at_centre - row).abs())
                .collect();
            d.sort_by(f64::total_cmp);
            d[d.len() / 2]
        };
        let track = TrackFit {
            centre_px,
            px_per_m: r.px_per_m * k,
            cart_row_px,
            roll_deg: r.roll_deg + line.roll_deg() - r_line.roll_deg(),
            roll_measured: true,
            span_px: 0.0,
            from_frames: true,
            frames: lines.len(),
            residual_px,
        };
        Some(Self {
            image_width: width,
            image_height: height,
            track,
            window: window(&track, width, height),
        })
    }
}

/// The calibration in a camera file (its `[calibration]` table), if it has one.
pub fn load(path: &std::path::Path) -> anyhow::Result<Option<Calibration>> {
    use anyhow::Context;
    Calibration::of_camera(&crate::sim::CameraModel::load(path)?)
        .with_context(|| format!("camera file {}", path.display()))
}

impl Calibration {
    /// The `[calibration]` of a camera model, if it has one.
    pub fn of_camera(camera: &crate::sim::CameraModel) -> anyhow::Result<Option<Self>> {
        use anyhow::Context;
        camera
            .calibration
            .clone()
            .map(|t| {
                toml::Value::Table(t)
                    .try_into::<Calibration>()
                    .context("its [calibration] is malformed")
            })
            .transpose()
    }
}

/// The calibrated window of a camera file, for the flag `--camera FILE` (None without a file);
/// a file without `[calibration]` is an error naming the command that makes one.
pub fn window_of(camera: Option<&std::path::Path>) -> anyhow::Result<Option<Window>> {
    let Some(path) = camera else { return Ok(None) };
    let cal = load(path)?.ok_or_else(|| {
        anyhow::anyhow!(
            "{} has no [calibration]: run cartpole calibrate",
            path.display()
        )
    })?;
    Ok(Some(cal.window))
}

/// A simulated camera for `--camera FILE` in the evaluations: the model the sim renders
/// through, and its calibrated window (None where the file has no `[calibration]`).
pub fn simulated_camera(
    camera: Option<&std::path::Path>,
) -> anyhow::Result<Option<(crate::sim::CameraModel, Option<Window>)>> {
    let Some(path) = camera else { return Ok(None) };
    let model = crate::sim::CameraModel::load(path)?;
    let window = Calibration::of_camera(&model)?.map(|cal| cal.window);
    Ok(Some((model, window)))
}

/// Writes `cal` as the `[calibration]` table of the camera file at `path` (created if absent;
/// its other settings are kept).
pub fn save(path: &std::path::Path, cal: &Calibration) -> anyhow::Result<()> {
    use anyhow::Context;
    let mut doc: toml::Table = match std::fs::read_to_string(path) {
        Ok(text) => {
            toml::from_str(&text).with_context(|| format!("{} is not TOML", path.display()))?
        }
        Err(_) => toml::Table::new(),
    };
    doc.insert("calibration".into(), toml::Value::try_from(cal)?);
    crate::atomic_file::write(path, toml::to_string_pretty(&doc)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::CameraModel;
    use crate::sim::camera_model::Pose;

    /// Calibrates a camera at `pose` from frames of the cart along the track and returns the
    /// calibration with the mean |difference| (of 255) between the reference camera's 64x64
    /// frame and the camera's seen through the window, and without it.
    fn calibrate_and_compare(pose: Pose) -> (Calibration, f64, f64) {
        let cam = CameraModel {
            pose,
            ..Default::default()
        };
        let mut r = Renderer::new(600, 400).unwrap();
        cam.configure(&mut r);
        let samples: Vec<_> = (-12..=12)
            .map(|i| i as f64 * 0.15)
            .filter_map(|x| cart_centre(&r.render(&State::new(x, 0.0, 0.02, 0.0))).map(|c| (x, c)))
            .collect();
        let cal = Calibration::from_samples(&samples, 600, 400).unwrap();
        let s = State::new(0.7, 0.0, 0.05, 0.0);
        let reference = crate::vision::Preprocessor::new(None)
            .to_frame64(&Renderer::new(600, 400).unwrap().render(&s))
            .unwrap();
        let mean_diff = |frame: &[u8]| {
            frame
                .iter()
                .zip(&reference)
                .map(|(a, b)| a.abs_diff(*b) as f64)
                .sum::<f64>()
                / frame.len() as f64
        };
        let mut pre = crate::vision::Preprocessor::new(None).with_window(Some(cal.window));
        let through = mean_diff(&pre.to_frame64(&r.render(&s)).unwrap());
        let raw = crate::vision::Preprocessor::new(None)
            .to_frame64(&r.render(&s))
            .unwrap();
        (cal, through, mean_diff(&raw))
    }

    #[test]
    fn a_moved_and_zoomed_camera_is_found_and_undone() {
        let (cal, through, raw) = calibrate_and_compare(Pose {
            offset_x_px: 30.0,
            offset_y_px: -12.0,
            zoom: 0.85,
            roll_deg: 0.0,
        });
        // The zoom scales the metre; the shift moves the centre.
        assert!(
            (cal.track.px_per_m / (125.0 * 0.85) - 1.0).abs() < 0.01,
            "{cal:?}"
        );
        assert!(
            (cal.track.centre_px - (300.0 + 30.0)).abs() < 1.0,
            "{cal:?}"
        );
        assert!(cal.track.roll_deg.abs() < 0.05, "{cal:?}");
        // Through the window the camera's frame resizes to the reference camera's.
        assert!(through < 2.0, "mean |diff| {through}/255 after calibration");
        assert!(raw > 3.0 * through, "{raw} vs {through}");
    }

    #[test]
    fn a_rolled_camera_is_found_and_turned_upright() {
        let (cal, through, raw) = calibrate_and_compare(Pose {
            offset_x_px: -18.0,
            offset_y_px: 10.0,
            zoom: 1.05,
            roll_deg: 1.8,
        });
        assert!((cal.track.roll_deg - 1.8).abs() < 0.05, "{cal:?}");
        assert!(
            (cal.track.px_per_m / (125.0 * 1.05) - 1.0).abs() < 0.01,
            "{cal:?}"
        );
        assert!(through < 2.0, "mean |diff| {through}/255 after calibration");
        assert!(raw > 3.0 * through, "{raw} vs {through}");
    }

    /// Without states, from frames of a balancing-like run at one spot: the roll, row and scale
    /// are found (the offset along the track is not: x = 0 is the image's centre), and through
    /// the window the pole looks as it does to the reference camera.
    #[test]
    fn a_camera_is_levelled_and_scaled_from_frames_alone() {
        let pose = Pose {
            offset_x_px: 0.0,
            offset_y_px: 16.0,
            zoom: 1.07,
            roll_deg: -1.4,
        };
        let cam = CameraModel {
            pose,
            ..Default::default()
        };
        let mut r = Renderer::new(600, 400).unwrap();
        cam.configure(&mut r);
        let frames: Vec<_> = (0..20)
            .map(|i| r.render(&State::new(0.1 * (i as f64 * 0.7).sin(), 0.0, 0.03, 0.0)))
            .collect();
        let cal = Calibration::from_frames(&frames).unwrap();
        assert!(cal.track.from_frames && cal.track.frames == 20, "{cal:?}");
        assert!((cal.track.roll_deg - -1.4).abs() < 0.1, "{cal:?}");
        assert!(
            (cal.track.px_per_m / (125.0 * 1.07) - 1.0).abs() < 0.02,
            "{cal:?}"
        );
        let with_states = {
            let samples: Vec<_> = (-12..=12)
                .map(|i| i as f64 * 0.15)
                .filter_map(|x| {
                    cart_centre(&r.render(&State::new(x, 0.0, 0.02, 0.0))).map(|c| (x, c))
                })
                .collect();
            Calibration::from_samples(&samples, 600, 400).unwrap()
        };
        assert!(
            (cal.track.cart_row_px - with_states.track.cart_row_px).abs() < 1.0,
            "{cal:?} vs {with_states:?}"
        );
        let s = State::new(0.0, 0.0, 0.06, 0.0);
        let reference = crate::vision::Preprocessor::new(None)
            .to_frame64(&Renderer::new(600, 400).unwrap().render(&s))
            .unwrap();
        let through = crate::vision::Preprocessor::new(None)
            .with_window(Some(cal.window))
            .to_frame64(&r.render(&s))
            .unwrap();
        let raw = crate::vision::Preprocessor::new(None)
            .to_frame64(&r.render(&s))
            .unwrap();
        let diff = |f: &[u8]| {
            f.iter()
                .zip(&reference)
                .map(|(a, b)| a.abs_diff(*b) as f64)
                .sum::<f64>()
                / f.len() as f64
        };
        assert!(diff(&through) < 2.5, "mean |diff| {}", diff(&through));
        assert!(
            diff(&raw) > 2.0 * diff(&through),
            "{} vs {}",
            diff(&raw),
            diff(&through)
        );
    }

    #[test]
    fn a_calibration_round_trips_through_the_camera_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cam.toml");
        std::fs::write(&path, "jpeg_quality = 80\n").unwrap();
        let samples = [(0.0, (300.0, 299.0)), (1.0, (420.0, 299.5))];
        let cal = Calibration::from_samples(&samples, 600, 400).unwrap();
        save(&path, &cal).unwrap();
        assert_eq!(load(&path).unwrap(), Some(cal));
        assert_eq!(
            crate::sim::CameraModel::load(&path).unwrap().jpeg_quality,
            Some(80)
        );
    }

    #[test]
    fn no_cart_no_centre_and_one_position_no_fit() {
        assert!(cart_centre(&RgbImage::new(60, 40, vec![255; 60 * 40 * 3])).is_none());
        assert!(fit(&[(0.0, (1.0, 1.0)), (0.0, (1.0, 1.0))], 600).is_none());
    }

    #[test]
    fn a_cart_that_barely_moves_leaves_the_track_level() {
        // 7 px of travel (a balancing loop's 10 s) with a 0.05 px row wobble that happens to
        // follow x: a 0.4° "roll" if fitted.
        // 50 cart positions from `x0` over `span` m, 100 px/m, the row drifting `slope` px/m.
        let track = |x0: f64, span: f64, slope: f64| -> Vec<(f64, (f64, f64))> {
            (0..50)
                .map(|i| {
                    let x = x0 + span * i as f64 / 49.0;
                    (x, (340.0 + 100.0 * x, 290.0 - slope * x))
                })
                .collect()
        };
        let wobbly = track(-0.03, 0.07, 0.75);
        let t = fit(&wobbly, 600).unwrap();
        assert!(!t.roll_measured);
        assert_eq!(t.roll_deg, 0.0);
        assert!((t.span_px - 7.0).abs() < 1e-9);
        assert!((t.px_per_m - 100.0).abs() < 1e-9);
        let cal = Calibration::from_samples(&wobbly, 600, 400).unwrap();
        assert_eq!(
            cal.window.roll_deg, 0.0,
            "a level window: no upright resampling"
        );
        // The same roll over 120 px of travel is measured.
        let wide = track(-0.6, 1.2, 1.5);
        let t = fit(&wide, 600).unwrap();
        assert!(t.roll_measured);
        assert!((t.roll_deg - 1.5f64.atan2(100.0).to_degrees()).abs() < 1e-9);
    }
}
