//! A camera's pose read from its frames alone, without measured states: the track line's tilt
//! and row, and the cart's width along it (the cart is 0.5 m wide, so its width in pixels is the
//! scale), and where the cart lies along it. What no single frame can tell, where x = 0 lies
//! along the track, `Calibration::from_measurements` takes from where the episodes start (the
//! cart's column after each reset), else the image's centre.
//!
//! Why: the estimator learnt one camera's geometry. A camera rolled by 1.5° or zoomed by 8 %
//! doubles its theta error as it is (docs/cameras.md, "What limits 'as it is'"), and at 64x64
//! the tilt is a faint line rising 2 px across the frame; at full resolution it rises 15 px.

use crate::vision::RgbImage;

/// A frame's track line: its row at column `x` is `row_at_centre + slope (x - width / 2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackLine {
    pub slope: f64,
    pub row_at_centre: f64,
}

impl TrackLine {
    pub fn row_at(&self, x: f64, width: usize) -> f64 {
        self.row_at_centre + self.slope * (x - width as f64 / 2.0)
    }

    /// Counter-clockwise tilt as seen (rows grow downward, so a line rising to the right).
    pub fn roll_deg(&self) -> f64 {
        (-self.slope).atan().to_degrees()
    }
}

/// Columns summed per bin: the line's response adds up along it, pixel noise does not.
const BIN_COLUMNS: usize = 8;
/// The share of bins that must lie on the fitted line for it to count as the track.
const MIN_INLIER_SHARE: f64 = 0.4;
/// A bin lies on the line within this many rows.
const INLIER_ROWS: f64 = 1.5;

/// A frame's mean of its three channels, once for both detectors.
struct Luminance {
    width: usize,
    height: usize,
    values: Vec<f32>,
}

impl Luminance {
    fn of(img: &RgbImage) -> Self {
        // The sums first, the division in a pass of its own: over a plain slice it vectorises,
        // and it was a fifth of a learning frame's time done pixel by pixel (`perf`). The sums
        // of three levels are exact in f32, so the values are the same bit for bit.
        let mut values: Vec<f32> = img
            .data
            .chunks_exact(3)
            .map(|p| (p[0] as u16 + p[1] as u16 + p[2] as u16) as f32)
            .collect();
        for v in &mut values {
            *v /= 3.0;
        }
        Self {
            width: img.width,
            height: img.height,
            values,
        }
    }
}

/// What one frame tells of the camera: the track line and the cart along it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameGeometry {
    pub line: TrackLine,
    pub cart: CartSpan,
}

/// None where the frame shows no track line or not the whole cart.
pub fn measure(img: &RgbImage) -> Option<FrameGeometry> {
    let lum = Luminance::of(img);
    let line = track_line_in(&lum)?;
    Some(FrameGeometry {
        line,
        cart: cart_span_in(&lum, &line)?,
    })
}

/// The track line: in each bin of columns, the row of the strongest thin dark ridge (how much
/// darker a row is than the darker of the rows `d` above and below it: a step edge, a wall's or
/// the cart's, gives nothing, a line blurred over a few pixels still does), then a robust line
/// through the bins (Theil-Sen, refined by least squares on the bins within `INLIER_ROWS`).
/// None where too few bins agree.
pub fn track_line(img: &RgbImage) -> Option<TrackLine> {
    track_line_in(&Luminance::of(img))
}

fn track_line_in(lum: &Luminance) -> Option<TrackLine> {
    let (w, h) = (lum.width, lum.height);
    let d = ((3.0 * h as f64 / 400.0).round() as usize).max(2);
    if w < 4 * BIN_COLUMNS || h < 4 * d {
        return None;
    }
    let lum = &lum.values;
    let bins = w / BIN_COLUMNS;
    let mut points = Vec::with_capacity(bins);
    // Row by row (the image's own order), each bin's ridge response summed over its columns:
    // `responses[bin * h + y]`.
    let mut responses = vec![0f32; bins * h];
    for y in d..h - d {
        let (above, row, below) = (&lum[(y - d) * w..], &lum[y * w..], &lum[(y + d) * w..]);
        for bin in 0..bins {
            let cols = bin * BIN_COLUMNS..(bin + 1) * BIN_COLUMNS;
            responses[bin * h + y] = above[cols.clone()]
                .iter()
                .zip(&below[cols.clone()])
                .zip(&row[cols])
                .map(|((a, b), v)| (a.min(*b) - v).max(0.0))
                .sum();
        }
    }
    for (bin, response) in responses.chunks_exact(h).enumerate() {
        let (best, &peak) = response
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .expect("rows");
        if peak <= 0.0 {
            continue;
        }
        // Sub-row: the parabola through the peak and its neighbours.
        let (a, c) = (response[best - 1] as f64, response[best + 1] as f64);
        let denom = a - 2.0 * peak as f64 + c;
        let offset = if denom < 0.0 {
            (0.5 * (a - c) / denom).clamp(-0.5, 0.5)
        } else {
            0.0
        };
        let x = (bin as f64 + 0.5) * BIN_COLUMNS as f64;
        points.push((x - w as f64 / 2.0, best as f64 + 0.5 + offset));
    }
    if (points.len() as f64) < MIN_INLIER_SHARE * bins as f64 {
        return None;
    }
    let mut slopes = Vec::with_capacity(points.len() * points.len() / 2);
    for (i, p) in points.iter().enumerate() {
        for q in &points[i + 1..] {
            slopes.push((q.1 - p.1) / (q.0 - p.0));
        }
    }
    let slope = median(&mut slopes)?;
    let mut intercepts: Vec<f64> = points.iter().map(|p| p.1 - slope * p.0).collect();
    let intercept = median(&mut intercepts)?;
    let inliers: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|p| (p.1 - (intercept + slope * p.0)).abs() <= INLIER_ROWS)
        .collect();
    if (inliers.len() as f64) < MIN_INLIER_SHARE * bins as f64 {
        return None;
    }
    let (slope, row_at_centre) = least_squares(&inliers)?;
    Some(TrackLine {
        slope,
        row_at_centre,
    })
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// The line y = a x + b through `points`, as (a, b).
fn least_squares(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    if sxx <= 0.0 {
        return None;
    }
    let a = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx;
    Some((a, my - a * mx))
}

/// Rows below the track line at which the cart is measured, at 400 rows: gymnasium's cart
/// reaches 15 px below the line and its axle sits above it, so this row is cart from side to
/// side at zooms 0.6-1.6.
const CART_ROW_BELOW_LINE: f64 = 7.0;

/// Where the cart lies along a row just below the track line: its two ends, columns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CartSpan {
    pub left: f64,
    pub right: f64,
}

impl CartSpan {
    /// Its width along `line` (not along the row), pixels.
    pub fn width(&self, line: &TrackLine) -> f64 {
        (self.right - self.left) * line.slope.hypot(1.0)
    }

    pub fn centre(&self) -> f64 {
        (self.left + self.right) / 2.0
    }
}

/// The cart along the row `CART_ROW_BELOW_LINE` below `line`: the dark run around that row's
/// darkest stretch, its ends where the luminance crosses halfway between the cart's and the
/// wall's just beyond that end. None where no run stands out or it touches the image's side
/// (the cart partly out of view).
pub fn cart_span(img: &RgbImage, line: &TrackLine) -> Option<CartSpan> {
    cart_span_in(&Luminance::of(img), line)
}

fn cart_span_in(lum: &Luminance, line: &TrackLine) -> Option<CartSpan> {
    let (w, h) = (lum.width, lum.height);
    let below = CART_ROW_BELOW_LINE * h as f64 / 400.0;
    let lum = &lum.values;
    let sample = |x: f64, y: f64| -> Option<f32> {
        let (x0, y0) = (x.floor(), y.floor());
        if x0 < 0.0 || y0 < 0.0 || x0 + 1.0 >= w as f64 || y0 + 1.0 >= h as f64 {
            return None;
        }
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let i = y0 as usize * w + x0 as usize;
        let top = lum[i] * (1.0 - fx) + lum[i + 1] * fx;
        let bottom = lum[i + w] * (1.0 - fx) + lum[i + w + 1] * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    };
    // The profile along the line (pixel centres), one sample per column.
    let profile: Vec<f32> = (0..w)
        .map(|x| {
            let xc = x as f64 + 0.5;
            sample(xc - 0.5, line.row_at(xc, w) + below - 0.5).unwrap_or(f32::NAN)
        })
        .collect();
    let valid: Vec<f32> = profile.iter().copied().filter(|v| v.is_finite()).collect();
    if valid.len() < w / 2 {
        return None;
    }
    let mut sorted = valid.clone();
    sorted.sort_by(f32::total_cmp);
    let wall = sorted[sorted.len() / 2];
    let darkest = profile
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .min_by(|a, b| a.1.total_cmp(b.1))?
        .0;
    let cart = profile[darkest];
    if wall - cart < 30.0 {
        return None;
    }
    // The first pass, with the row's median wall; then each end again against the wall just
    // beyond it (a checker or gradient wall differs from side to side).
    let end = |threshold: f32, step: isize| -> Option<f64> {
        let mut x = darkest as isize;
        loop {
            let next = x + step;
            if next < 0 || next >= w as isize {
                return None;
            }
            let v = profile[next as usize];
            if !v.is_finite() {
                return None;
            }
            if v > threshold {
                // Between x and next, where the profile crosses the threshold.
                let u = profile[x as usize];
                let t = ((threshold - u) / (v - u)) as f64;
                return Some(x as f64 + 0.5 + step as f64 * t);
            }
            x = next;
        }
    };
    let half = (cart + wall) / 2.0;
    let (mut left, mut right) = (end(half, -1)?, end(half, 1)?);
    // The cart's level as the median of its inside, not its darkest sample: under sensor noise
    // that sits a few sigma below, and the halfway crossings would move inwards.
    let mut inside: Vec<f32> = profile
        [(left + 3.0).ceil() as usize..(right - 3.0).floor().max(0.0) as usize]
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .collect();
    inside.sort_by(f32::total_cmp);
    let cart = inside.get(inside.len() / 2).copied().unwrap_or(cart);
    let beyond = |from: f64, step: f64| -> Option<f32> {
        let mut v: Vec<f32> = (4..14)
            .filter_map(|k| {
                let x = (from + step * k as f64).floor();
                (x >= 0.0 && x < w as f64)
                    .then(|| profile[x as usize])
                    .filter(|v| v.is_finite())
            })
            .collect();
        v.sort_by(f32::total_cmp);
        v.get(v.len() / 2).copied()
    };
    if let (Some(wl), Some(wr)) = (beyond(left, -1.0), beyond(right, 1.0)) {
        left = end((cart + wl) / 2.0, -1)?;
        right = end((cart + wr) / 2.0, 1)?;
    }
    Some(CartSpan { left, right })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera_model::Pose;
    use crate::sim::{CameraModel, Renderer, State};

    fn frame(pose: Pose, state: State) -> RgbImage {
        let cam = CameraModel {
            pose,
            ..Default::default()
        };
        let mut r = Renderer::new(600, 400).unwrap();
        cam.configure(&mut r);
        r.render(&state)
    }

    #[test]
    fn the_track_lines_tilt_and_the_carts_width_are_read_from_a_frame() {
        let level = frame(Pose::default(), State::new(0.3, 0.0, 0.05, 0.0));
        let line = track_line(&level).unwrap();
        assert!(line.roll_deg().abs() < 0.05, "{line:?}");
        // gymnasium's line is pixel row 299.
        assert!((line.row_at_centre - 299.5).abs() < 0.5, "{line:?}");
        let span = cart_span(&level, &line).unwrap();
        let width = span.width(&line);
        assert!((width - 50.0).abs() < 1.5, "{width}");
        // x = 0.3 m lies 0.3 * 600 / 4.8 = 37.5 px right of the centre.
        assert!((span.centre() - 337.5).abs() < 0.5, "{span:?}");
        for (roll, zoom) in [(1.6, 1.0), (-1.9, 1.08), (0.7, 0.92)] {
            let pose = Pose {
                offset_x_px: 14.0,
                offset_y_px: -20.0,
                zoom,
                roll_deg: roll,
            };
            let img = frame(pose, State::new(-0.4, 0.0, -0.08, 0.0));
            let line = track_line(&img).unwrap();
            assert!(
                (line.roll_deg() - roll).abs() < 0.1,
                "roll {roll}: {line:?}"
            );
            let w = cart_span(&img, &line).unwrap().width(&line) / width;
            assert!((w / zoom - 1.0).abs() < 0.02, "zoom {zoom}: {w}");
        }
    }

    #[test]
    fn no_track_no_line() {
        let blank = RgbImage {
            width: 600,
            height: 400,
            data: vec![200; 600 * 400 * 3],
        };
        assert_eq!(track_line(&blank), None);
    }
}
