//! The static wall behind the cart, learnt from a fixed camera's first frames and replaced by
//! what the reference camera shows there: white, with the track line where the calibration
//! puts it. The cart and the pole, whatever stands out from the wall, are kept as seen.
//!
//! Why: the any-camera estimator reads white walls best and structured ones worst (theta RMSE %
//! medians over 40 drawn cameras: white 1.68, solid 2.25, gradient 2.89, checker 14.18), and an
//! ablation of the checker's cell size showed the input's resolution is not the cause
//! (docs/cameras.md). A fixed camera sees a fixed wall, and every pixel shows it whenever the
//! cart and the pole are away from it; the cart's column and the track line are measured in
//! every frame ([`frame_geometry::measure`]), and where the pole can reach from there is known
//! (`HiddenRegion`). So each pixel's wall colour is its mean over the frames in which it lay
//! outside that region, and a pixel of a later frame is foreground by how far it lies from that
//! colour beyond the sensor's noise. A blurred edge is a mix of the wall and the colour of its
//! stronger neighbours, and becomes the same mix with the reference's wall.

use super::frame_geometry::FrameGeometry;
use crate::sim::render::{CART_WIDTH, CART_Y, SCREEN_HEIGHT, SCREEN_WIDTH};
use crate::vision::{RgbImage, Window};

/// Frames it learns from (10 s at 30 Hz, as the self-calibration), then holds, unless some
/// pixels were never seen bare: it then goes on for those, up to `LONGEST_LEARNING` frames.
pub const LEARNING_FRAMES: usize = 300;
/// A cart that stays near the track's middle (a balancing loop) hides the same pixels for a
/// long time; until they are seen their wall is their row's, which is right for plain and
/// vertical-gradient walls only. 100 s at 30 Hz.
const LONGEST_LEARNING: usize = 3000;
/// While it goes on past `LEARNING_FRAMES`, it fits again every this many frames.
const LATE_FIT_EVERY: usize = 100;
/// The first fit: enough samples per pixel for a mean and a noise figure.
const FIRST_FIT: usize = 16;
/// A pixel needs this many samples of the wall to be known; others take their row's
/// neighbours' colour.
const MIN_SAMPLES: u16 = 3;
/// Where the cart and the pole can be, about the cart's measured column and the track line's
/// row there, in pixels of gymnasium's canvas (y down): the cart's box reaches 14 rows above
/// the line and 16 below, 25 columns each side; the pole rises from the axle, 6.5 rows above
/// the line, 125 long and 5 wide each side, leaning up to `MAX_LEAN` either way (episodes end
/// at 0.21 rad). `HIDDEN_MARGIN` more all round for blur and a roll of 2 degrees.
const CART_HALF_WIDTH: f64 = CART_WIDTH / 2.0;
const CART_ABOVE_LINE: f64 = 14.0;
const CART_BELOW_LINE: f64 = 16.0;
const AXLE_ABOVE_LINE: f64 = 6.5;
const POLE_LENGTH: f64 = 125.0;
const POLE_HALF_WIDTH: f64 = 5.0;
const MAX_LEAN: f64 = 0.3;
const HIDDEN_MARGIN: f64 = 8.0;
/// The track line's rows on the reference canvas (gymnasium's `hline` at the cart's y, 100,
/// flipped).
const LINE_TOP_CANVAS: f64 = SCREEN_HEIGHT - CART_Y - 1.0;
/// A neighbour this much further (RGB distance) from the wall than a pixel, and `MIX_RATIO`
/// times as far, may be the colour the pixel is a mix of. Less would take a noisy pole's own
/// pixels for mixes of each other and whiten it.
const FADE: f32 = 16.0;
const MIX_RATIO: f32 = 1.3;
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
/// Rows either side of the reference's track line left out of that comparison.
const LINE_ROWS_IGNORED: usize = 2;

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
    buffers: Flattening,
    /// The known pixels' variances, kept from fit to fit.
    variances: Vec<f64>,
}

/// The buffers a frame is flattened in, kept from frame to frame.
#[derive(Debug, Clone, Default)]
struct Flattening {
    flat: Vec<u8>,
    /// Per channel: squared differences from the wall, then how much of it is wall.
    scratch: Vec<f32>,
    distance: Vec<f32>,
    /// Each pixel's largest neighbour distance within the mix radius (`neighbourhood_max`).
    reach: Vec<f32>,
    /// The row pass of `reach`.
    row_reach: Vec<f32>,
}

#[derive(Debug, Clone)]
struct Wall {
    /// Per pixel its colour, three channels; 0 where `has_colour` is false (no sample of it and
    /// none in its row).
    colour: Vec<f32>,
    has_colour: Vec<bool>,
    /// Per channel, what the reference shows there less this wall's colour (0 where it has
    /// none): a bare wall pixel flattens to its level plus this.
    offset: Vec<f32>,
    fit: WallFit,
    /// What the reference shows in each pixel (grey level), for `target_window`.
    target: Vec<u8>,
    target_window: Option<Option<Window>>,
}

impl WallFlattener {
    /// Whether it still learns from frames of this size (a new size: yes, it starts over):
    /// while it does, give it each frame's geometry.
    pub fn learning(&self, size: (usize, usize)) -> bool {
        self.size != size || !self.counts.is_empty()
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
        if self.counts.is_empty() {
            return;
        }
        let hidden = HiddenRegion::of(seen, w, window);
        // Past the first 10 s only the pixels still unknown learn.
        let late = self.frames >= LEARNING_FRAMES;
        for y in 0..h {
            let (left, right) = hidden.columns(y as f64 + 0.5);
            // The columns left and right of the hidden span (pixel centres outside the open
            // interval), each learnt as one run: branch-free, so the adds vectorise.
            let first_hidden = ((left - 0.5).floor() + 1.0).clamp(0.0, w as f64) as usize;
            let past_hidden = ((right - 0.5).ceil()).clamp(first_hidden as f64, w as f64) as usize;
            let (first_hidden, past_hidden) = if right > left {
                (first_hidden, past_hidden)
            } else {
                (w, w)
            };
            for (from, to) in [(0, first_hidden), (past_hidden, w)] {
                let (a, b) = (y * w + from, y * w + to);
                if late {
                    // Only the pixels still unknown learn, one at a time.
                    for i in a..b {
                        if self.counts[i] < MIN_SAMPLES {
                            self.learn_pixel(img, i);
                        }
                    }
                    continue;
                }
                for n in &mut self.counts[a..b] {
                    *n = n.saturating_add(1);
                }
                let px = &img.data[a * 3..b * 3];
                for ((sum, square), &v) in self.sums[a * 3..b * 3]
                    .iter_mut()
                    .zip(&mut self.squares[a * 3..b * 3])
                    .zip(px)
                {
                    let v = v as u32;
                    *sum += v;
                    *square += v * v;
                }
            }
        }
        self.frames += 1;
        let due = if late {
            self.frames.is_multiple_of(LATE_FIT_EVERY)
        } else {
            self.frames >= self.next_fit
        };
        if due {
            self.next_fit = (self.next_fit * 2).min(LEARNING_FRAMES);
            self.fit(window);
            let all_known = self.counts.iter().all(|&n| n >= MIN_SAMPLES);
            // The reference's own wall (our camera) is not flattened: the pixels a centred
            // cart hides need no learning either.
            let own = self.wall.as_ref().is_some_and(|w| !w.fit.flattening);
            if self.frames >= LONGEST_LEARNING
                || (self.frames >= LEARNING_FRAMES && (all_known || own))
            {
                // Held from now on: the sums are not needed any more.
                self.sums = Vec::new();
                self.squares = Vec::new();
                self.counts = Vec::new();
            }
        }
    }

    fn learn_pixel(&mut self, img: &RgbImage, i: usize) {
        self.counts[i] = self.counts[i].saturating_add(1);
        for c in 0..3 {
            let v = img.data[i * 3 + c] as u32;
            self.sums[i * 3 + c] += v;
            self.squares[i * 3 + c] += v * v;
        }
    }

    fn fit(&mut self, window: Option<&Window>) {
        let (w, h) = self.size;
        // The last fit's buffers are filled again: fresh ones would fault in ~8 MB a fit.
        let mut old = self.wall.take();
        let (mut colour, mut has_colour, offset) =
            old.as_mut().map_or_else(Default::default, |o| {
                (
                    std::mem::take(&mut o.colour),
                    std::mem::take(&mut o.has_colour),
                    std::mem::take(&mut o.offset),
                )
            });
        let variances = &mut self.variances;
        pixel_means(
            (&self.counts, &self.sums, &self.squares),
            &mut colour,
            &mut has_colour,
            variances,
        );
        let known = variances.len();
        if known == 0 {
            // Nothing to fit yet: the last fit stays.
            self.wall = old.map(|o| Wall {
                colour,
                has_colour,
                offset,
                ..o
            });
            return;
        }
        let noise = variances
            .select_nth_unstable_by(known / 2, f64::total_cmp)
            .1
            .sqrt();
        // A pixel the cart never left takes its row's wall: the nearer known neighbour's
        // colour, interpolated between the two (exact for solid and vertical-gradient walls).
        for (row, has) in colour
            .chunks_exact_mut(3 * w)
            .zip(has_colour.chunks_exact_mut(w))
        {
            fill_row(row, has);
        }
        let mut wall = Wall {
            colour,
            has_colour,
            offset,
            fit: WallFit {
                frames: self.frames,
                known_share: known as f64 / (w * h) as f64,
                noise,
                flattening: true,
            },
            target: Vec::new(),
            target_window: None,
        };
        // The reference through the same window is the same: a refit keeps it (drawing it is
        // a large share of a fit).
        match old {
            Some(old) if old.target_window == Some(window.copied()) => {
                wall.target = old.target;
                wall.target_window = old.target_window;
                wall.compare(w);
            }
            _ => wall.look_through(w, h, window),
        }
        self.wall = Some(wall);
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
        wall.look_through(img.width, img.height, window);
        if !wall.fit.flattening {
            return FlatFrame::Seen(img);
        }
        self.buffers.run(img, wall);
        FlatFrame::Flat(RgbImage {
            width: img.width,
            height: img.height,
            data: std::mem::take(&mut self.buffers.flat),
        })
    }

    /// Hands the buffer of a flattened frame back for the next one.
    pub fn recycle(&mut self, frame: FlatFrame<'_>) {
        if let FlatFrame::Flat(img) = frame {
            self.buffers.flat = img.data;
        }
    }

    /// The latest fit, once one is made.
    pub fn fit_report(&self) -> Option<WallFit> {
        self.wall.as_ref().map(|w| w.fit)
    }
}

impl Flattening {
    /// `img` flattened against `wall` into `flat`. Compiled twice: for AVX2 where the CPU has
    /// it (8 lanes to baseline x86-64's 4), else for the baseline. Neither fuses a multiply and
    /// an add, so both give the same bits.
    fn run(&mut self, img: &RgbImage, wall: &Wall) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has the feature the function is compiled for.
            return unsafe { self.run_avx2(img, wall) };
        }
        self.passes(img, wall)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&mut self, img: &RgbImage, wall: &Wall) {
        self.passes(img, wall)
    }

    /// The flattening itself, inlined into both of the above.
    #[inline(always)]
    fn passes(&mut self, img: &RgbImage, wall: &Wall) {
        // In passes over whole buffers where it can (they vectorise); only the pixels that
        // stand out from the wall take the per-pixel path.
        let (w, h) = (img.width, img.height);
        let lo = (NOISE_SIGMAS * wall.fit.noise as f32).max(MIN_NOISE_FLOOR);
        // Each pixel's distance from its wall colour (0 where its wall is unknown), from the
        // squared differences of its channels.
        self.scratch.clear();
        self.scratch.extend(
            img.data
                .iter()
                .zip(&wall.colour)
                .map(|(&v, &k)| (v as f32 - k).powi(2)),
        );
        self.distance.clear();
        self.distance
            .extend(
                self.scratch
                    .chunks_exact(3)
                    .zip(&wall.has_colour)
                    .map(|(sq, &has)| {
                        if has {
                            (sq[0] + sq[1] + sq[2]).sqrt()
                        } else {
                            0.0
                        }
                    }),
            );
        let r = (MIX_RADIUS_CANVAS_PX * w as f64 / SCREEN_WIDTH)
            .ceil()
            .max(1.0) as usize;
        neighbourhood_max(&self.distance, w, r, &mut self.row_reach, &mut self.reach);
        // How much of each channel is wall: 1 on the bare wall (and where the wall is unknown,
        // whose offset is 0).
        let keep = &mut self.scratch;
        keep.clear();
        keep.resize(img.data.len(), 1.0);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let d = self.distance[i];
                if d <= lo {
                    continue;
                }
                let px = &img.data[i * 3..][..3];
                let known = &wall.colour[i * 3..][..3];
                // How much of the pixel is foreground: a blurred edge is a mix of the wall and
                // a colour a neighbour shows wholly, so its share is its projection on the line
                // from the wall to that neighbour, the smallest such share near it.
                let v: [f32; 3] = std::array::from_fn(|c| px[c] as f32 - known[c]);
                let mut share = ((d - lo) / FADE_ALONE).min(1.0);
                let stronger = (d * MIX_RATIO).max(d + FADE);
                // No neighbour that far out: nothing to search (most candidates on a noisy
                // wall).
                let rows = if self.reach[i] < stronger {
                    0..0
                } else {
                    y.saturating_sub(r)..(y + r + 1).min(h)
                };
                for yy in rows {
                    for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                        let j = yy * w + xx;
                        if self.distance[j] < stronger {
                            continue;
                        }
                        // The neighbour's colour against this pixel's wall: is this pixel on
                        // the line from the wall to it?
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
                keep[i * 3..][..3].fill(1.0 - share.clamp(0.0, 1.0));
            }
        }
        // The mix of foreground and wall becomes the same mix of foreground and the reference's
        // wall.
        self.flat.clear();
        self.flat.extend(
            img.data
                .iter()
                .zip(keep.iter())
                .zip(&wall.offset)
                .map(|((&v, &keep), &offset)| to_level(v as f32 + keep * offset)),
        );
    }
}

/// The part of a frame where the cart and the pole may hide the wall: a box around the cart
/// and a wedge above its axle, wide enough for any lean.
struct HiddenRegion {
    centre: f64,
    line_row: f64,
    /// Image pixels per canvas pixel.
    scale: f64,
}

impl HiddenRegion {
    fn of(seen: &FrameGeometry, w: usize, window: Option<&Window>) -> Self {
        let centre = seen.cart.centre();
        // Image pixels per pixel of the reference image (the window's zoom), times the
        // reference's pixels per canvas pixel.
        let zoom = window.map_or(1.0, |win| win.width / w as f64);
        Self {
            centre,
            line_row: seen.line.row_at(centre, w),
            scale: zoom * w as f64 / SCREEN_WIDTH,
        }
    }

    /// The columns of row `y` (a pixel centre) it spans, open; (0, 0) where it spans none.
    fn columns(&self, y: f64) -> (f64, f64) {
        let up = (self.line_row - y) / self.scale;
        let m = HIDDEN_MARGIN;
        let mut half: f64 = 0.0;
        if up <= CART_ABOVE_LINE + m && up >= -(CART_BELOW_LINE + m) {
            half = CART_HALF_WIDTH + m;
        }
        let above_axle = up - AXLE_ABOVE_LINE;
        if above_axle >= -m && above_axle <= POLE_LENGTH + m {
            half = half.max(POLE_HALF_WIDTH + m + above_axle.max(0.0) * MAX_LEAN.tan());
        }
        if half == 0.0 {
            return (0.0, 0.0);
        }
        let half = half * self.scale;
        (self.centre - half, self.centre + half)
    }
}

impl Wall {
    /// What the reference shows through `window`, and whether this wall differs from it.
    fn look_through(&mut self, w: usize, h: usize, window: Option<&Window>) {
        if self.target_window != Some(window.copied()) {
            self.target = reference_wall(w, h, window);
            self.target_window = Some(window.copied());
            self.compare(w);
        }
    }

    /// Whether this wall (`w` pixels a row) differs from the reference's `target`, and if so,
    /// by how much in each channel.
    fn compare(&mut self, w: usize) {
        let noise = self.fit.noise as f32;
        self.fit.flattening =
            !same_as_reference(&self.colour, &self.has_colour, &self.target, noise, w);
        self.offset.clear();
        if self.fit.flattening {
            self.offset.extend(
                self.colour
                    .chunks_exact(3)
                    .zip(&self.has_colour)
                    .zip(&self.target)
                    .flat_map(|((k, &has), &t)| {
                        let t = t as f32;
                        std::array::from_fn::<f32, 3, _>(|c| if has { t - k[c] } else { 0.0 })
                    }),
            );
        }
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

/// `v.round().clamp(0.0, 255.0) as u8`, bit for bit, without `f32::round`: on baseline x86-64
/// that is a libm call, three per pixel, 12 % of a foreign camera's front end (`perf`). The
/// truncation is an instruction, and `v - trunc` is exact for |v| < 2^23; a NaN gives 0, as
/// the cast does. The rounding's direction is added as comparisons, not taken as branches: a
/// noisy frame's fractions are random, and mispredicted branches were most of the flattening's
/// time (`perf annotate`).
#[inline(always)]
fn to_level(v: f32) -> u8 {
    // Every level below -1 or above 256 ends as 0 or 255 anyway, and inside that range the
    // sums below cannot overflow, so the pass over a frame vectorises. A NaN stays a NaN.
    let v = v.clamp(-1.0, 256.0);
    let t = v as i32;
    let frac = v - t as f32;
    let rounded = t + (frac >= 0.5) as i32 - (frac <= -0.5) as i32;
    rounded.clamp(0, 255) as u8
}

/// `out[i]`: the largest of `values` (rows of `w`) within `r` rows and `r` columns of pixel `i`,
/// the image's edges cut off; `rows` holds the row pass. Both passes are maxima of whole
/// shifted slices, which vectorise.
#[inline(always)]
fn neighbourhood_max(values: &[f32], w: usize, r: usize, rows: &mut Vec<f32>, out: &mut Vec<f32>) {
    rows.clear();
    rows.extend_from_slice(values);
    for (row, from) in rows.chunks_exact_mut(w).zip(values.chunks_exact(w)) {
        for k in 1..=r.min(w - 1) {
            for (m, &v) in row[..w - k].iter_mut().zip(&from[k..]) {
                *m = m.max(v);
            }
            for (m, &v) in row[k..].iter_mut().zip(&from[..w - k]) {
                *m = m.max(v);
            }
        }
    }
    out.clear();
    out.extend_from_slice(rows);
    let h = values.len() / w;
    for y in 0..h {
        let near = y.saturating_sub(r)..(y + r + 1).min(h);
        for yy in near.filter(|&yy| yy != y) {
            let (src, dst) = (&rows[yy * w..][..w], &mut out[y * w..][..w]);
            for (m, &v) in dst.iter_mut().zip(src) {
                *m = m.max(v);
            }
        }
    }
}

/// Each pixel's mean colour over its samples (`colour`, three channels; 0 and `has_colour` false
/// where it has fewer than `MIN_SAMPLES`), and the known pixels' variances, summed over the
/// channels, in pixel order. Worked out in blocks, in passes without branches (but for the
/// unknown pixels, which are few), so that the divisions vectorise.
fn pixel_means(
    (counts, sums, squares): (&[u16], &[u32], &[u32]),
    colour: &mut Vec<f32>,
    has_colour: &mut Vec<bool>,
    variances: &mut Vec<f64>,
) {
    const BLOCK: usize = 256;
    colour.resize(sums.len(), 0.0);
    has_colour.resize(counts.len(), false);
    variances.resize(counts.len(), 0.0);
    let mut known = 0;
    let (mut samples, mut mean, mut spread) =
        ([0f64; 3 * BLOCK], [0f64; 3 * BLOCK], [0f64; 3 * BLOCK]);
    let mut pixel_spread = [0f64; BLOCK];
    for (b, counts) in counts.chunks(BLOCK).enumerate() {
        let (first, len) = (b * BLOCK, 3 * counts.len());
        let channels = 3 * first..3 * first + len;
        for (n3, &n) in samples[..len].chunks_exact_mut(3).zip(counts) {
            n3.fill(n as f64);
        }
        for (((m, v), (&sum, &square)), &n) in mean[..len]
            .iter_mut()
            .zip(&mut spread[..len])
            .zip(
                sums[channels.clone()]
                    .iter()
                    .zip(&squares[channels.clone()]),
            )
            .zip(&samples[..len])
        {
            *m = sum as f64 / n;
            *v = (square as f64 / n - *m * *m).max(0.0);
        }
        for (dst, &m) in colour[channels].iter_mut().zip(&mean[..len]) {
            *dst = m as f32;
        }
        for (v, s) in pixel_spread.iter_mut().zip(spread[..len].chunks_exact(3)) {
            *v = 0.0 + s[0] + s[1] + s[2];
        }
        // The known pixels' variances packed to the front.
        for ((has, &n), &v) in has_colour[first..first + counts.len()]
            .iter_mut()
            .zip(counts)
            .zip(&pixel_spread)
        {
            *has = n >= MIN_SAMPLES;
            variances[known] = v;
            known += *has as usize;
        }
        for (p, _) in counts.iter().enumerate().filter(|(_, n)| **n < MIN_SAMPLES) {
            colour[3 * (first + p)..3 * (first + p + 1)].fill(0.0);
        }
    }
    variances.truncate(known);
}

/// Fills a row's unknown pixels (`colour`, three channels a pixel; `has` whether it is known)
/// from its known ones: between two, interpolated; beyond the last, the nearest. A row with
/// none stays unknown.
fn fill_row(colour: &mut [f32], has: &mut [bool]) {
    if has.iter().all(|&k| k) {
        return;
    }
    let known: Vec<usize> = (0..has.len()).filter(|&i| has[i]).collect();
    let (Some(&first), Some(&last)) = (known.first(), known.last()) else {
        return;
    };
    let px = |colour: &[f32], i: usize| -> [f32; 3] { std::array::from_fn(|c| colour[3 * i + c]) };
    let (head, tail) = (px(colour, first), px(colour, last));
    for dst in colour[..3 * first].chunks_exact_mut(3) {
        dst.copy_from_slice(&head);
    }
    for dst in colour[3 * (last + 1)..].chunks_exact_mut(3) {
        dst.copy_from_slice(&tail);
    }
    for pair in known.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        let (ca, cb) = (px(colour, a), px(colour, b));
        for (k, dst) in colour[3 * (a + 1)..3 * b].chunks_exact_mut(3).enumerate() {
            let t = (k + 1) as f32 / (b - a) as f32;
            for (c, v) in dst.iter_mut().enumerate() {
                *v = ca[c] * (1.0 - t) + cb[c] * t;
            }
        }
    }
    has.fill(true);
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

/// Whether the learnt wall (`w` pixels a row) is the reference's own, up to its noise. The
/// track line's pixels and the rows next to them do not count: where a moved camera's line
/// falls, and how its edges blend, is the calibration's business, not the wall's.
fn same_as_reference(
    colour: &[f32],
    has_colour: &[bool],
    target: &[u8],
    noise: f32,
    w: usize,
) -> bool {
    let limit = SAME_DISTANCE + NOISE_SIGMAS * noise;
    // The pixels within `LINE_ROWS_IGNORED` rows of a line pixel in their column, marked from
    // the line's few pixels (asking each pixel about its column was most of a refit's time).
    let mut near_line = vec![false; target.len()];
    for j in (0..target.len()).filter(|&j| target[j] < 255) {
        let (row, column) = (j / w, j % w);
        let rows = row.saturating_sub(LINE_ROWS_IGNORED)..=row + LINE_ROWS_IGNORED;
        for i in rows.map(|r| r * w + column).filter(|&i| i < target.len()) {
            near_line[i] = true;
        }
    }
    // Counted without branches: most pixels count, and the far ones are few.
    let (mut known, mut off) = (0usize, 0usize);
    for (((px, &has), &t), &near) in colour
        .chunks_exact(3)
        .zip(has_colour)
        .zip(target)
        .zip(&near_line)
    {
        let counts = has & (t == 255) & !near;
        let d2: f32 = px.iter().map(|v| (v - t as f32).powi(2)).sum();
        known += counts as usize;
        off += (counts & (d2.sqrt() > limit)) as usize;
    }
    known > 0 && (off as f64) < SAME_SHARE * known as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::frame_geometry;
    use crate::sim::camera_model::Background;
    use crate::sim::{CameraModel, Renderer, State};
    use crate::vision::{FRAME_BYTES, Preprocessor};

    /// States that take the cart along the track and lean the pole both ways.
    fn sweep(i: usize) -> State {
        let t = i as f64 * 0.37;
        State::new(1.6 * t.sin(), 0.0, 0.15 * (1.7 * t).cos(), 0.0)
    }

    const SIZE: (usize, usize) = (600, 400);

    /// Our renderer at 600x400 in front of `background`.
    fn renderer_with(background: Background) -> Renderer {
        let mut r = Renderer::new(SIZE.0, SIZE.1).unwrap();
        CameraModel {
            background,
            ..Default::default()
        }
        .configure(&mut r);
        r
    }

    /// One frame learnt from, measured as the camera front measures it.
    fn learn(flattener: &mut WallFlattener, img: &RgbImage) {
        flattener.observe(img, frame_geometry::measure(img).as_ref(), None);
    }

    /// The fast rounding is `round`, `clamp` and the cast, on every value a flattened level
    /// can take and on the edges between them.
    #[test]
    fn levels_round_as_f32_round_does() {
        let reference = |v: f32| v.round().clamp(0.0, 255.0) as u8;
        let mut v = -300.0f32;
        while v < 600.0 {
            for x in [
                v,
                v.next_up(),
                v.next_down(),
                v + 0.5,
                (v + 0.5).next_down(),
            ] {
                assert_eq!(to_level(x), reference(x), "{x}");
            }
            v += 0.25;
        }
        for x in [
            f32::NAN,
            0.49999997,
            -0.5,
            -0.49999997,
            254.5,
            255.49998,
            1e9,
            -1e9,
        ] {
            assert_eq!(to_level(x), reference(x), "{x}");
        }
    }

    /// The two-pass maximum is the maximum over each pixel's clipped square, at the edges and
    /// on images narrower or shorter than the square.
    #[test]
    fn the_neighbourhood_maximum_is_the_squares() {
        for (w, h, r) in [(7usize, 5usize, 2usize), (3, 9, 4), (1, 4, 1), (12, 1, 3)] {
            let values: Vec<f32> = (0..w * h).map(|i| ((i * 7919) % 31) as f32 * 0.5).collect();
            let (mut rows, mut out) = (Vec::new(), Vec::new());
            neighbourhood_max(&values, w, r, &mut rows, &mut out);
            for y in 0..h {
                for x in 0..w {
                    let mut m = f32::MIN;
                    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                        for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                            m = m.max(values[yy * w + xx]);
                        }
                    }
                    assert_eq!(out[y * w + x], m, "{w}x{h} r {r} at ({x}, {y})");
                }
            }
        }
    }

    fn mean_difference(a: &[u8], b: &[u8]) -> f64 {
        a.iter()
            .zip(b)
            .map(|(&x, &y)| (x as f64 - y as f64).abs())
            .sum::<f64>()
            / a.len() as f64
    }

    /// A strong checker wall (the estimator's worst, docs/cameras.md) behind our renderer's
    /// cart: once learnt, the frames the estimator gets are the white-walled camera's, up to
    /// the anti-aliased edges.
    #[test]
    fn a_checker_wall_is_flattened_to_the_reference_wall() {
        let mut checker = renderer_with(Background::Texture {
            a: [230, 40, 40],
            b: [40, 200, 230],
            cell_px: 23.0,
        });
        let mut white = Renderer::new(SIZE.0, SIZE.1).unwrap();
        let mut flattener = WallFlattener::default();
        for i in 0..LEARNING_FRAMES {
            assert!(flattener.learning(SIZE));
            learn(&mut flattener, &checker.render(&sweep(i)));
        }
        let fit = flattener.fit_report().unwrap();
        assert_eq!(fit.frames, LEARNING_FRAMES);
        assert_eq!(fit.known_share, 1.0, "{fit:?}");
        assert!(fit.noise < 0.5, "{fit:?}");
        let mut pre = Preprocessor::new(None);
        for (i, state) in [
            State::new(0.0, 0.0, 0.0, 0.0),
            State::new(-0.7, 0.0, -0.1, 0.0),
        ]
        .iter()
        .enumerate()
        {
            let seen = checker.render(state);
            let flat = flattener.flatten(&seen, None);
            assert!(flat.image() != &seen, "flattened");
            let want = white.render(state);
            // At full size only the cart's and the pole's edges differ (their anti-aliasing
            // mixes in the checker's colour there, and the mix is undone from a neighbour).
            let full = mean_difference(&flat.image().data, &want.data);
            let raw = mean_difference(&seen.data, &want.data);
            assert!(full < 0.5, "state {i}: {full:.3} against {raw:.1} as seen");
            let mut got = [0u8; FRAME_BYTES];
            pre.to_frame64_into(flat.image(), &mut got).unwrap();
            let want64 = pre.to_frame64(&want).unwrap();
            let worst = got
                .iter()
                .zip(&want64)
                .map(|(&a, &b)| a.abs_diff(b))
                .max()
                .unwrap();
            assert!(worst <= 40, "state {i}: a 64x64 value {worst} off");
            assert!(mean_difference(&got, &want64) < 0.3);
            flattener.recycle(flat);
        }
    }

    /// Our own camera's wall is the reference's: frames pass as they are, and after the first
    /// 10 s it stops learning even though a centred cart hid some pixels all along.
    #[test]
    fn the_reference_wall_is_left_alone() {
        let mut r = Renderer::new(SIZE.0, SIZE.1).unwrap();
        let mut flattener = WallFlattener::default();
        let centred = |i: usize| State::new(0.05 * (i as f64).sin(), 0.0, 0.02, 0.0);
        for i in 0..LEARNING_FRAMES {
            assert!(flattener.learning(SIZE), "frame {i}");
            learn(&mut flattener, &r.render(&centred(i)));
            if i + 1 == FIRST_FIT {
                assert!(!flattener.fit_report().unwrap().flattening);
            }
        }
        let fit = flattener.fit_report().unwrap();
        assert!(fit.known_share < 1.0 && !fit.flattening, "{fit:?}");
        assert!(!flattener.learning(SIZE));
        let img = r.render(&sweep(99));
        let flat = flattener.flatten(&img, None);
        assert!(matches!(flat, FlatFrame::Seen(_)));
    }

    /// A cart that never leaves the middle leaves its columns unknown: they take their row's
    /// wall, and the flattener keeps learning them after the first 10 s until they are seen.
    #[test]
    fn columns_the_cart_hides_are_filled_then_learnt_late() {
        let mut r = renderer_with(Background::Gradient {
            top: [20, 60, 160],
            bottom: [160, 220, 90],
        });
        let mut flattener = WallFlattener::default();
        let centred = |i: usize| State::new(0.1 * (i as f64).sin(), 0.0, 0.05, 0.0);
        for i in 0..LEARNING_FRAMES {
            learn(&mut flattener, &r.render(&centred(i)));
        }
        let fit = flattener.fit_report().unwrap();
        assert!(fit.known_share < 0.99, "{fit:?}");
        // The hidden columns' colour came from their row: a vertical gradient is flat already.
        let img = r.render(&State::new(1.5, 0.0, 0.0, 0.0));
        let flat = flattener.flatten(&img, None);
        let white = Renderer::new(SIZE.0, SIZE.1)
            .unwrap()
            .render(&State::new(1.5, 0.0, 0.0, 0.0));
        assert!(mean_difference(&flat.image().data, &white.data) < 0.5);
        flattener.recycle(flat);
        assert!(flattener.learning(SIZE));
        for i in 0..LATE_FIT_EVERY {
            let x = if i % 2 == 0 { 1.5 } else { -1.5 };
            learn(&mut flattener, &r.render(&State::new(x, 0.0, 0.0, 0.0)));
        }
        assert_eq!(flattener.fit_report().unwrap().known_share, 1.0);
        assert!(!flattener.learning(SIZE), "held once every pixel is known");
    }

    #[test]
    fn a_row_is_filled_between_and_beyond_its_known_pixels() {
        let mut colour = [0.0; 18];
        colour[3..6].copy_from_slice(&[0.0, 10.0, 20.0]);
        colour[12..15].copy_from_slice(&[30.0, 40.0, 50.0]);
        let mut has = [false, true, false, false, true, false];
        fill_row(&mut colour, &mut has);
        assert_eq!(has, [true; 6]);
        assert_eq!(colour[..3], [0.0, 10.0, 20.0]);
        assert_eq!(colour[6..9], [10.0, 20.0, 30.0]);
        assert_eq!(colour[9..12], [20.0, 30.0, 40.0]);
        assert_eq!(colour[15..], [30.0, 40.0, 50.0]);
        let (mut empty, mut none) = ([0.0; 9], [false; 3]);
        fill_row(&mut empty, &mut none);
        assert_eq!((empty, none), ([0.0; 9], [false; 3]));
    }

    /// Means and variances per pixel, with the pixels short of samples left unknown.
    #[test]
    fn pixel_means_are_each_known_pixels_samples() {
        // Pixel 0: samples (10, 20, 30) and (14, 20, 34); pixel 1: one sample only (unknown);
        // pixel 2: three samples of (255, 0, 7). 300 pixels, so that a second block is used.
        let mut counts = vec![0u16; 300];
        let (mut sums, mut squares) = (vec![0u32; 900], vec![0u32; 900]);
        let mut add = |i: usize, px: [u32; 3]| {
            counts[i] += 1;
            for c in 0..3 {
                sums[3 * i + c] += px[c];
                squares[3 * i + c] += px[c] * px[c];
            }
        };
        for i in [0, 299] {
            add(i, [10, 20, 30]);
            add(i, [14, 20, 34]);
            add(i, [12, 20, 32]);
        }
        add(1, [1, 2, 3]);
        for _ in 0..3 {
            add(2, [255, 0, 7]);
        }
        let (mut colour, mut has, mut variances) = (Vec::new(), Vec::new(), Vec::new());
        pixel_means(
            (&counts, &sums, &squares),
            &mut colour,
            &mut has,
            &mut variances,
        );
        assert_eq!(
            colour[..9],
            [12.0, 20.0, 32.0, 0.0, 0.0, 0.0, 255.0, 0.0, 7.0]
        );
        assert_eq!(colour[897..], [12.0, 20.0, 32.0]);
        assert_eq!(&has[..3], &[true, false, true]);
        assert!(has[299] && has[3..299].iter().all(|&k| !k));
        // Each channel's variance 8/3 for x and z, 0 for y: 16/3 in all.
        assert_eq!(variances.len(), 3);
        for (v, want) in variances.iter().zip([16.0 / 3.0, 0.0, 16.0 / 3.0]) {
            assert!((v - want).abs() < 1e-9, "{variances:?}");
        }
    }

    /// The reference's wall through the whole frame is our renderer's empty canvas: white and
    /// the track line's row 299; through a zoomed window the line lands where the window puts
    /// the reference's row.
    #[test]
    fn the_reference_wall_has_the_track_line_where_the_window_puts_it() {
        let whole = reference_wall(600, 400, None);
        for (y, row) in whole.chunks_exact(600).enumerate() {
            let want = if y == 299 { 0 } else { 255 };
            assert!(row.iter().all(|&v| v == want), "row {y}");
        }
        // A camera zoomed out by 2: the reference's view is the middle quarter of the image,
        // its row 299 half of image row 249.
        let win = Window {
            x: 150.0,
            y: 100.0,
            width: 300.0,
            height: 200.0,
            roll_deg: 0.0,
        };
        let zoomed = reference_wall(600, 400, Some(&win));
        let column: Vec<u8> = (247..=251).map(|y| zoomed[y * 600 + 17]).collect();
        assert_eq!(column, vec![255, 255, 128, 255, 255], "{column:?}");
    }
}
