//! The static wall behind the cart, learnt from a fixed camera's first frames and replaced by
//! what the reference camera shows there: white, with the track line where the calibration
//! puts it. The cart and the pole, whatever stands out from the wall, are kept as seen.
//!
//! Why: the any-camera estimator reads white walls best and structured ones worst (theta RMSE %
//! medians over 40 drawn cameras: white 1.68, solid 2.25, gradient 2.89, checker 14.18), and an
//! ablation of the checker's cell size showed the input's resolution is not the cause
//! (docs/cameras.md). A fixed camera sees a fixed wall, and every pixel shows it whenever the
//! cart and the pole are away from its column; the cart's column is measured in every frame
//! ([`frame_geometry::measure`]). So each pixel's wall colour is its mean over the frames in
//! which the cart stood far enough away, and a pixel of a later frame is foreground by how far
//! it lies from that colour beyond the sensor's noise.

use super::frame_geometry::FrameGeometry;
use crate::sim::render::{SCREEN_HEIGHT, SCREEN_WIDTH};
use crate::vision::{RgbImage, Window};

/// Frames it learns from (10 s at 30 Hz, as the self-calibration), then holds.
pub const LEARNING_FRAMES: usize = 300;
/// The first fit: enough samples per pixel for a mean and a noise figure.
const FIRST_FIT: usize = 16;
/// A pixel needs this many samples of the wall to be known; others take their row's
/// neighbours' colour.
const MIN_SAMPLES: u16 = 3;
/// How far from the cart's centre the cart and the pole can reach, in pixels of gymnasium's
/// 600-wide canvas: half the cart (25), the pole's 125 px at 0.3 rad (37), and blur.
const REACH_CANVAS_PX: f64 = 25.0 + 37.0 + 10.0;
/// The track line's rows on the reference canvas (gymnasium's `hline` at y = 100, flipped).
const LINE_TOP_CANVAS: f64 = SCREEN_HEIGHT - 100.0 - 1.0;
/// A neighbour this much further (RGB distance) from the wall than a pixel may be the colour
/// the pixel is a mix of.
const FADE: f32 = 16.0;
/// Beyond the noise, a pixel this far from its wall colour is wholly foreground where no
/// stronger neighbour explains it as a mix; from 0 to this it fades in. The contrast floor
/// between the wall and the cart is 60, 42 under the darkest light.
const FADE_ALONE: f32 = 36.0;
/// Noise standard deviations (of the RGB distance) that still count as wall.
const NOISE_SIGMAS: f32 = 2.0;
/// The least distance that counts as foreground: a JPEG'd wall is the same in every frame
/// (no noise to measure), but its blocks around the moving cart are not.
const MIN_NOISE_FLOOR: f32 = 6.0;
/// How far a blurred edge reaches, in canvas pixels: blur up to sigma 1.5, twice over.
const MIX_RADIUS_CANVAS_PX: f64 = 4.0;
/// How far off the line from the wall to a neighbour's colour a mix of the two may lie, as a
/// share of its distance from the wall (JPEG and noise bend it).
const MIX_TOLERANCE: f32 = 0.2;
/// A wall closer than this (RGB distance) to the reference's on all but `SAME_SHARE` of its
/// pixels is the reference's own: frames then pass untouched, bit for bit.
const SAME_DISTANCE: f32 = 12.0;
const SAME_SHARE: f64 = 0.005;

/// What the learnt wall is, for reports and `/diagnostics`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WallFit {
    /// Frames learnt from (those in which the cart was found).
    pub frames: usize,
    /// The share of pixels with enough samples of the wall.
    pub known_share: f64,
    /// The noise of a wall pixel, RGB distance (the root of its three channels' variances,
    /// median over the known pixels).
    pub noise: f64,
    /// Whether frames are flattened (false: the wall is the reference's own).
    pub flattening: bool,
}

/// Learns the wall and flattens frames against it.
#[derive(Debug, Clone, Default)]
pub struct WallFlattener {
    size: (usize, usize),
    sums: Vec<u32>,
    squares: Vec<u32>,
    counts: Vec<u16>,
    frames: usize,
    next_fit: usize,
    wall: Option<Wall>,
    flat: Vec<u8>,
    distance: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Wall {
    /// Per pixel its colour, or None where no sample of it and none in its row.
    rgb: Vec<Option<[f32; 3]>>,
    noise: f32,
    fit: WallFit,
    /// What the reference shows in each pixel (grey level), for `target_window`.
    target: Vec<u8>,
    target_window: Option<Option<Window>>,
}

impl WallFlattener {
    /// Frames it still learns from: while this is true, give it each frame's geometry.
    pub fn learning(&self, img: &RgbImage) -> bool {
        self.size != (img.width, img.height) || self.frames < LEARNING_FRAMES
    }

    /// Learns from `img`, in which the cart was measured as `seen` (nothing is learnt from a
    /// frame without it), seen through `window` (None: the whole frame). A new size starts over.
    pub fn observe(
        &mut self,
        img: &RgbImage,
        seen: Option<&FrameGeometry>,
        window: Option<&Window>,
    ) {
        let (w, h) = (img.width, img.height);
        if self.size != (w, h) {
            *self = Self {
                size: (w, h),
                sums: vec![0; w * h * 3],
                squares: vec![0; w * h * 3],
                counts: vec![0; w * h],
                next_fit: FIRST_FIT,
                ..Self::default()
            };
        }
        let Some(seen) = seen else { return };
        if self.frames >= LEARNING_FRAMES {
            return;
        }
        // Source pixels per pixel of the reference image: the window's zoom.
        let zoom = window.map_or(1.0, |win| win.width / w as f64);
        let reach = REACH_CANVAS_PX * w as f64 / SCREEN_WIDTH * zoom;
        let centre = seen.cart.centre();
        for y in 0..h {
            // The cart's column at this row: along the track's tilt (a rolled camera leans the
            // pole's column with it, which `reach` covers).
            for x in 0..w {
                if (x as f64 + 0.5 - centre).abs() < reach {
                    continue;
                }
                let i = y * w + x;
                self.counts[i] = self.counts[i].saturating_add(1);
                for c in 0..3 {
                    let v = img.data[i * 3 + c] as u32;
                    self.sums[i * 3 + c] += v;
                    self.squares[i * 3 + c] += v * v;
                }
            }
        }
        self.frames += 1;
        if self.frames >= self.next_fit {
            self.next_fit = (self.next_fit * 2).min(LEARNING_FRAMES);
            self.fit();
            if self.frames >= LEARNING_FRAMES {
                // Held from now on: the sums are not needed any more.
                self.sums = Vec::new();
                self.squares = Vec::new();
                self.counts = Vec::new();
            }
        }
    }

    fn fit(&mut self) {
        let (w, h) = self.size;
        let mut rgb: Vec<Option<[f32; 3]>> = vec![None; w * h];
        let mut variances = Vec::new();
        for (i, px) in rgb.iter_mut().enumerate() {
            let n = self.counts[i];
            if n < MIN_SAMPLES {
                continue;
            }
            let n = n as f64;
            let mut mean = [0f32; 3];
            let mut var = 0.0;
            for c in 0..3 {
                let m = self.sums[i * 3 + c] as f64 / n;
                mean[c] = m as f32;
                var += (self.squares[i * 3 + c] as f64 / n - m * m).max(0.0);
            }
            variances.push(var);
            *px = Some(mean);
        }
        let known = variances.len();
        if known == 0 {
            return;
        }
        variances.sort_by(f64::total_cmp);
        let noise = variances[known / 2].sqrt();
        // A pixel the cart never left takes its row's wall: the nearer known neighbour's
        // colour, interpolated between the two (exact for solid and vertical-gradient walls).
        for row in rgb.chunks_exact_mut(w) {
            fill_row(row);
        }
        self.wall = Some(Wall {
            rgb,
            noise: noise as f32,
            fit: WallFit {
                frames: self.frames,
                known_share: known as f64 / (w * h) as f64,
                noise,
                flattening: true,
            },
            target: Vec::new(),
            target_window: None,
        });
    }

    /// `img` with its wall replaced by the reference's (as seen through `window`), or `img` itself
    /// where nothing is learnt yet or the wall is the reference's own.
    pub fn flatten<'a>(&mut self, img: &'a RgbImage, window: Option<&Window>) -> FlatFrame<'a> {
        let Some(wall) = self
            .wall
            .as_mut()
            .filter(|_| self.size == (img.width, img.height))
        else {
            return FlatFrame::Seen(img);
        };
        if wall.target_window != Some(window.copied()) {
            wall.target = reference_wall(img.width, img.height, window);
            wall.target_window = Some(window.copied());
            wall.fit.flattening = !same_as_reference(&wall.rgb, &wall.target, wall.noise);
        }
        if !wall.fit.flattening {
            return FlatFrame::Seen(img);
        }
        let (w, h) = (img.width, img.height);
        let lo = (NOISE_SIGMAS * wall.noise).max(MIN_NOISE_FLOOR);
        // Each pixel's distance from its wall colour (0 where its wall is unknown).
        self.distance.clear();
        self.distance
            .extend(img.data.chunks_exact(3).zip(&wall.rgb).map(|(px, known)| {
                known.map_or(0.0, |k| {
                    (0..3)
                        .map(|c| (px[c] as f32 - k[c]).powi(2))
                        .sum::<f32>()
                        .sqrt()
                })
            }));
        let r = (MIX_RADIUS_CANVAS_PX * w as f64 / SCREEN_WIDTH)
            .ceil()
            .max(1.0) as usize;
        self.flat.resize(img.data.len(), 0);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let px = &img.data[i * 3..][..3];
                let out = &mut self.flat[i * 3..][..3];
                let Some(known) = wall.rgb[i] else {
                    out.copy_from_slice(px);
                    continue;
                };
                let d = self.distance[i];
                // How much of the pixel is foreground: a blurred edge is a mix of the wall and
                // the colour its neighbours show wholly, so its share is its distance against
                // the strongest one near it.
                let alpha = if d <= lo {
                    0.0
                } else {
                    let v: [f32; 3] = std::array::from_fn(|c| px[c] as f32 - known[c]);
                    let mut share = ((d - lo) / FADE_ALONE).min(1.0);
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            let j = yy * w + xx;
                            if self.distance[j] < d + FADE {
                                continue;
                            }
                            // The neighbour's colour against this pixel's wall: is this pixel
                            // on the line from the wall to it?
                            let n = &img.data[j * 3..][..3];
                            let u: [f32; 3] = std::array::from_fn(|c| n[c] as f32 - known[c]);
                            let uu: f32 = u.iter().map(|a| a * a).sum();
                            let a = (0..3).map(|c| v[c] * u[c]).sum::<f32>() / uu;
                            let off: f32 = (0..3)
                                .map(|c| (v[c] - a * u[c]).powi(2))
                                .sum::<f32>()
                                .sqrt();
                            if a > 0.0 && off <= lo + MIX_TOLERANCE * d {
                                share = share.min(a);
                            }
                        }
                    }
                    share.clamp(0.0, 1.0)
                };
                // The mix of foreground and wall becomes the same mix of foreground and the
                // reference's wall.
                let t = wall.target[i] as f32;
                for c in 0..3 {
                    out[c] = (px[c] as f32 + (1.0 - alpha) * (t - known[c]))
                        .round()
                        .clamp(0.0, 255.0) as u8;
                }
            }
        }
        FlatFrame::Flat(RgbImage {
            width: img.width,
            height: img.height,
            data: std::mem::take(&mut self.flat),
        })
    }

    /// Hands the buffer of a flattened frame back for the next one.
    pub fn recycle(&mut self, frame: FlatFrame<'_>) {
        if let FlatFrame::Flat(img) = frame {
            self.flat = img.data;
        }
    }

    /// The latest fit, once one is made.
    pub fn fit_report(&self) -> Option<WallFit> {
        self.wall.as_ref().map(|w| w.fit)
    }
}

/// A frame as the estimator gets it: as seen, or with its wall flattened.
pub enum FlatFrame<'a> {
    Seen(&'a RgbImage),
    Flat(RgbImage),
}

impl FlatFrame<'_> {
    pub fn image(&self) -> &RgbImage {
        match self {
            FlatFrame::Seen(img) => img,
            FlatFrame::Flat(img) => img,
        }
    }
}

/// Fills a row's unknown pixels from its known ones: between two, interpolated; beyond the
/// last, the nearest. A row with none stays unknown.
fn fill_row(row: &mut [Option<[f32; 3]>]) {
    let known: Vec<usize> = (0..row.len()).filter(|&i| row[i].is_some()).collect();
    let (Some(&first), Some(&last)) = (known.first(), known.last()) else {
        return;
    };
    for i in 0..first {
        row[i] = row[first];
    }
    for i in last + 1..row.len() {
        row[i] = row[last];
    }
    for pair in known.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let (ca, cb) = (row[a].unwrap(), row[b].unwrap());
        for i in a + 1..b {
            let t = (i - a) as f32 / (b - a) as f32;
            row[i] = Some(std::array::from_fn(|c| ca[c] * (1.0 - t) + cb[c] * t));
        }
    }
}

/// What the reference camera shows behind the cart, in each pixel of a `w` x `h` image seen
/// through `window`: white, and the track line's one canvas row, each pixel darkened by the
/// share of its footprint the line covers.
fn reference_wall(w: usize, h: usize, window: Option<&Window>) -> Vec<u8> {
    let whole = Window {
        x: 0.0,
        y: 0.0,
        width: w as f64,
        height: h as f64,
        roll_deg: 0.0,
    };
    let win = window.unwrap_or(&whole);
    let (sin, cos) = win.roll_deg.to_radians().sin_cos();
    // Reference pixels per image pixel, down the window.
    let k = h as f64 / win.height;
    let rows_per_canvas = h as f64 / SCREEN_HEIGHT;
    let (top, bottom) = (
        LINE_TOP_CANVAS * rows_per_canvas,
        (LINE_TOP_CANVAS + 1.0) * rows_per_canvas,
    );
    let mut out = vec![255u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (dx, dy) = (x as f64 + 0.5 - win.x, y as f64 + 0.5 - win.y);
            // Window coordinates (inverse of `Window::point`), then the reference's rows.
            let v = (dx * sin + dy * cos) * k;
            let covered = ((v + k / 2.0).min(bottom) - (v - k / 2.0).max(top)).max(0.0) / k;
            if covered > 0.0 {
                out[y * w + x] = (255.0 * (1.0 - covered.min(1.0))).round() as u8;
            }
        }
    }
    out
}

/// Whether the learnt wall is the reference's own, up to its noise.
fn same_as_reference(rgb: &[Option<[f32; 3]>], target: &[u8], noise: f32) -> bool {
    let limit = SAME_DISTANCE + NOISE_SIGMAS * noise;
    let (mut known, mut off) = (0usize, 0usize);
    for (px, &t) in rgb.iter().zip(target) {
        let Some(px) = px else { continue };
        known += 1;
        let d2: f32 = px.iter().map(|v| (v - t as f32).powi(2)).sum();
        if d2.sqrt() > limit {
            off += 1;
        }
    }
    known > 0 && (off as f64) < SAME_SHARE * known as f64
}
