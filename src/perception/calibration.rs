//! Camera calibration: where the track lies in a camera's image and how many pixels make a
//! metre. No frame can tell a camera moved sideways from a cart moved the other way, nor a zoom
//! from a longer track, so these come from frames with known cart positions (a recording with
//! measured states). The result is a [`Window`]: the region of the camera's image that shows
//! what the reference camera (our renderer, which the estimator learned on) shows, which the
//! preprocessor then cuts and resizes instead of the whole image.

use serde::{Deserialize, Serialize};

use super::frame_geometry::{self, FrameGeometry};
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
    /// ([`Calibration::from_frames`]); false in files written before.
    #[serde(default)]
    pub from_frames: bool,
    /// From frames alone: how many episode starts agreed on where x = 0 lies; 0 where it was
    /// taken at the image's centre instead (no three starts agreed, or they agreed with the
    /// centre within their spread).
    #[serde(default)]
    pub home_starts: usize,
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
        home_starts: 0,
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

/// How far inside the image a cart's end must lie to count as in view, canvas pixels: the reach
/// of a blur of sigma 1.5 (four sigmas). Nearer, its blurred end meets the image's edge, and a
/// window reaching past the image repeats that edge across its margin.
const IN_VIEW_MARGIN_CANVAS_PX: f64 = 6.0;

/// Whether the cart at `x` metres lies wholly inside a `width` x `height` camera image seen
/// through `window` (None: the image is the reference's own view): both ends of its base, on
/// the track line, `IN_VIEW_MARGIN_CANVAS_PX` inside the image. Where they are not, no frame
/// tells where the cart is: a zoomed-in camera (or one moved sideways) does not see the ends
/// of the track.
pub fn cart_in_view(x: f64, window: Option<&Window>, (width, height): (usize, usize)) -> bool {
    use crate::sim::render::{CART_WIDTH, CART_Y, SCALE, SCREEN_HEIGHT, SCREEN_WIDTH};
    let (w, h) = (width as f64, height as f64);
    let (sx, sy) = (w / SCREEN_WIDTH, h / SCREEN_HEIGHT);
    // In the reference's pixels: the cart's ends and the track line's row.
    let centre = (SCREEN_WIDTH / 2.0 + x * SCALE) * sx;
    let half = (CART_WIDTH / 2.0 + IN_VIEW_MARGIN_CANVAS_PX) * sx;
    let row = (SCREEN_HEIGHT - CART_Y) * sy;
    [centre - half, centre + half].into_iter().all(|c| {
        let (u, v) = window.map_or((c, row), |win| {
            win.point(c * win.width / w, row * win.height / h)
        });
        (0.0..=w).contains(&u) && (0.0..=h).contains(&v)
    })
}

/// The region of a `width` x `height` camera image that shows what the reference camera's whole
/// image shows (same track centre, scale, cart row and roll).
pub fn window(camera: &TrackFit, width: usize, height: usize) -> Window {
    window_against(camera, &reference(width, height), width, height)
}

/// [`window`] against a reference already measured (`r`, [`reference`] at this size): it
/// renders 17 frames, which a caller that fits again and again (the self-calibration, on the
/// estimator's frame path) should not pay each time.
fn window_against(camera: &TrackFit, r: &TrackFit, width: usize, height: usize) -> Window {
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

/// Between two frames the cart's centre moves at most ~0.1 m (3 m/s at 30 Hz): a jump of more
/// than this is a reset, a new episode's first frame.
const RESET_JUMP_M: f64 = 0.25;
/// CartPole's reset puts the cart within 0.05 m of the track's middle (a rig's homing, at its
/// home): episode starts within this distance of each other count as one home.
const HOME_RADIUS_M: f64 = 0.1;
/// Episode starts that must agree on a home for it to stand for x = 0.
const MIN_HOME_STARTS: usize = 3;
/// The standard deviation of CartPole's reset position (uniform over +-0.05 m).
const RESET_SIGMA_M: f64 = 0.05 / 1.732_050_8;
/// Under [`HomeRule::UnlessNearCentre`], a home within this many standard errors of its mean
/// from the image's centre leaves x = 0 at the centre.
const HOME_SIGNIFICANCE: f64 = 2.0;

/// Where x = 0 goes when the episode starts agree on a home.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomeRule {
    /// At the home (`cartpole calibrate`: the user asked for this camera's geometry).
    Home,
    /// At the home only where it lies clearly off the image's centre (`HOME_SIGNIFICANCE`):
    /// a camera aimed at the middle, ours included, keeps its exact centre rather than the
    /// mean of a few random resets (7 starts: 0.011 m of error). The self-calibration's rule.
    UnlessNearCentre,
}

/// The cart's column at the densest cluster of episode starts (`HOME_RADIUS_M` at this scale)
/// and how many starts it holds: None with fewer than `MIN_HOME_STARTS`. A start is a frame
/// whose cart lies more than `RESET_JUMP_M` from the previous frame's; half of the gymnasium
/// bags' episodes start anywhere on the track, which is why one start is not enough.
fn home_column(columns: &[Option<f64>], px_per_m: f64) -> Option<(f64, usize)> {
    let mut previous = None;
    let mut starts = Vec::new();
    for c in columns.iter().flatten() {
        if previous.is_some_and(|p: f64| (c - p).abs() > RESET_JUMP_M * px_per_m) {
            starts.push(*c);
        }
        previous = Some(*c);
    }
    let radius = HOME_RADIUS_M * px_per_m;
    let near = |s: f64| starts.iter().filter(move |t| (*t - s).abs() <= radius);
    let densest = starts.iter().copied().max_by_key(|s| near(*s).count())?;
    let members: Vec<f64> = near(densest).copied().collect();
    (members.len() >= MIN_HOME_STARTS).then(|| {
        (
            members.iter().sum::<f64>() / members.len() as f64,
            members.len(),
        )
    })
}

/// Our renderer's frame of the cart at x = 0, measured by the frame detectors, beside its
/// calibration (`reference`): the detectors' own bias cancels out.
#[derive(Debug, Clone, Copy)]
pub struct FrameReference {
    geometry: FrameGeometry,
    fit: TrackFit,
}

impl FrameReference {
    pub fn new(width: usize, height: usize) -> Option<Self> {
        let mut renderer = Renderer::new(width, height).ok()?;
        Some(Self {
            geometry: frame_geometry::measure(&renderer.render(&State::new(0.0, 0.0, 0.0, 0.0)))?,
            fit: reference(width, height),
        })
    }
}

impl Calibration {
    /// From frames alone, without measured states ([`Calibration::from_measurements`]), x = 0
    /// at the home where the episode starts agree on one.
    pub fn from_frames(frames: &[RgbImage]) -> Option<Self> {
        let (width, height) = frames.first().map(|f| (f.width, f.height))?;
        let seen: Vec<_> = frames.iter().map(frame_geometry::measure).collect();
        Self::from_measurements(
            &seen,
            &FrameReference::new(width, height)?,
            width,
            height,
            HomeRule::Home,
        )
    }

    /// From frames alone (`seen`, each frame's geometry in recording order): the roll and the
    /// cart's row from the track line, the scale from the cart's width (each the median over
    /// the frames that show both, against `reference`). x = 0 is where the episodes start
    /// (`home_column`, under `rule`), else the image's centre, as a camera aimed at the
    /// track's middle sees it. None where no frame shows the track line and the whole cart.
    pub fn from_measurements(
        seen: &[Option<FrameGeometry>],
        reference: &FrameReference,
        width: usize,
        height: usize,
        rule: HomeRule,
    ) -> Option<Self> {
        let mut lines: Vec<_> = seen
            .iter()
            .flatten()
            .map(|g| (g.line, g.cart.width(&g.line)))
            .collect();
        if lines.is_empty() {
            return None;
        }
        let (r_line, r_span, r) = (
            reference.geometry.line,
            reference.geometry.cart,
            reference.fit,
        );
        let mut pick = |f: fn(&(frame_geometry::TrackLine, f64)) -> f64| {
            lines.sort_by(|a, b| f(a).total_cmp(&f(b)));
            f(&lines[lines.len() / 2])
        };
        let slope = pick(|l| l.0.slope);
        let row = pick(|l| l.0.row_at_centre);
        let k = pick(|l| l.1) / r_span.width(&r_line);
        let line = frame_geometry::TrackLine {
            slope,
            row_at_centre: row,
        };
        let px_per_m = r.px_per_m * k;
        let columns: Vec<Option<f64>> = seen.iter().map(|g| g.map(|g| g.cart.centre())).collect();
        let centre = width as f64 / 2.0;
        let image_centre = centre + (r.centre_px - centre) * k;
        let (centre_px, home_starts) = match home_column(&columns, px_per_m) {
            // The reference's x = 0 lies where it does from its own cart's span, scaled.
            Some((column, n)) => {
                let home = column + (r.centre_px - r_span.centre()) * k;
                let standard_error = RESET_SIGMA_M * px_per_m / (n as f64).sqrt();
                if rule == HomeRule::Home
                    || (home - image_centre).abs() > HOME_SIGNIFICANCE * standard_error
                {
                    (home, n)
                } else {
                    (image_centre, 0)
                }
            }
            None => (image_centre, 0),
        };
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
            px_per_m,
            cart_row_px,
            roll_deg: r.roll_deg + line.roll_deg() - r_line.roll_deg(),
            roll_measured: true,
            span_px: 0.0,
            from_frames: true,
            home_starts,
            frames: lines.len(),
            residual_px,
        };
        Some(Self {
            image_width: width,
            image_height: height,
            track,
            window: window_against(&track, &r, width, height),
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

/// For tests of a calibration from frames: the pole leaning at 0.06 rad, rendered through the
/// camera of `camera` and taken to 64x64 by `through`, is within 2.5/255 on average of our
/// reference camera's frame, and less than half as far as the camera's raw frame.
#[cfg(test)]
pub(crate) fn assert_seen_as_the_reference_sees(
    camera: &mut Renderer,
    mut through: impl FnMut(&RgbImage) -> crate::vision::Frame64,
) {
    let s = State::new(0.0, 0.0, 0.06, 0.0);
    let plain = |img: &RgbImage| {
        crate::vision::Preprocessor::new(None)
            .to_frame64(img)
            .unwrap()
    };
    let reference = plain(&Renderer::new(600, 400).unwrap().render(&s));
    let img = camera.render(&s);
    let diff = |f: &[u8]| {
        f.iter()
            .zip(&reference)
            .map(|(a, b)| a.abs_diff(*b) as f64)
            .sum::<f64>()
            / f.len() as f64
    };
    let (seen, raw) = (diff(&through(&img)), diff(&plain(&img)));
    assert!(seen < 2.5, "mean |diff| {seen}");
    assert!(raw > 2.0 * seen, "{raw} vs {seen}");
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::CameraModel;
    use crate::sim::camera_model::Pose;

    /// A camera zoomed in by 10 % does not see the ends of the track: its calibrated window
    /// reaches past the image, and a cart near an end leaves it. Through the whole frame the
    /// cart is out of view only past 2.4 - (25 + 6) / 125 = 2.152 m.
    #[test]
    fn a_cart_near_the_track_end_is_out_of_a_zoomed_cameras_view() {
        let (cal, _, _) = calibrate_and_compare(Pose {
            zoom: 1.1,
            ..Default::default()
        });
        let window = cal.window;
        assert!(window.x < 0.0 && window.width > 600.0, "{window:?}");
        let size = (600, 400);
        for x in [0.0, -1.5, 1.5, 1.9, -1.9] {
            assert!(cart_in_view(x, Some(&window), size), "x = {x}");
        }
        // 300 + 1.1 (2.0 * 125 + 31) = 609 > 600.
        for x in [2.0, -2.0, 2.3] {
            assert!(!cart_in_view(x, Some(&window), size), "x = {x}");
            assert!(cart_in_view(x.clamp(-2.15, 2.15), None, size), "x = {x}");
        }
        assert!(!cart_in_view(2.16, None, size));
        // Scaled with the image.
        assert!(cart_in_view(2.1, None, (300, 200)) && !cart_in_view(2.2, None, (300, 200)));
    }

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
        let mut pre = crate::vision::Preprocessor::new(None).with_window(Some(cal.window));
        assert_seen_as_the_reference_sees(&mut r, |img| pre.to_frame64(img).unwrap());
    }

    /// Random-action episodes, every other one started far from the middle (as the gymnasium
    /// bags' are), through a camera moved 21 px to the right: x = 0 is found where the
    /// episodes from CartPole's own reset start, as exactly as a calibration with states finds it.
    #[test]
    fn the_track_centre_is_found_where_the_episodes_start() {
        use crate::sim::{Action, CartPoleEnv};
        use rand::Rng;
        let cam = CameraModel {
            pose: Pose {
                offset_x_px: 21.0,
                offset_y_px: -8.0,
                zoom: 0.95,
                roll_deg: 0.9,
            },
            ..Default::default()
        };
        let mut r = Renderer::new(600, 400).unwrap();
        cam.configure(&mut r);
        let mut env = CartPoleEnv::new(3);
        let mut frames = Vec::new();
        let mut samples = Vec::new();
        let far = [1.4, -1.1, 0.8, -0.6, 1.2, -1.3, 0.7, -0.9];
        for episode in 0..16 {
            let mut s = env.reset();
            if episode % 2 == 1 {
                s = env.reset_to(State::new(far[episode / 2], 0.0, 0.0, 0.0));
            }
            for _ in 0..25 {
                let img = r.render(&s);
                if let Some(c) = cart_centre(&img) {
                    samples.push((s.x, c));
                }
                frames.push(img);
                let a = Action::from_index(env.rng().random_range(0..2)).unwrap();
                let out = env.step(a);
                if out.done() {
                    break;
                }
                s = out.state;
            }
        }
        let cal = Calibration::from_frames(&frames).unwrap();
        let with_states = Calibration::from_samples(&samples, 600, 400).unwrap();
        assert!(cal.track.home_starts >= 5, "{cal:?}");
        // Resets land within 0.05 m (6 px) of the middle; their mean within about 2.
        assert!(
            (cal.track.centre_px - with_states.track.centre_px).abs() < 2.5,
            "{:?} vs {:?}",
            cal.track,
            with_states.track
        );
        // Starts that agree on no home leave x = 0 at the image's centre.
        let scattered: Vec<_> = [-1.2, 0.3, 1.1]
            .iter()
            .flat_map(|x| {
                [
                    State::new(*x, 0.0, 0.0, 0.0),
                    State::new(x + 0.6, 0.0, 0.0, 0.0),
                ]
            })
            .map(|s| r.render(&s))
            .collect();
        let cal = Calibration::from_frames(&scattered).unwrap();
        assert_eq!(cal.track.home_starts, 0, "{cal:?}");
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
