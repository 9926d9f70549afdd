//! gymnasium's CartPole `rgb_array` frame as a pure function of the state, at any size.
//!
//! gymnasium draws on a 600x400 pygame surface with y up, then flips it: a white canvas, a black
//! 50x30 cart whose top is 100 px above the bottom, a 10x125 px pole in (202, 152, 101) rotated by
//! -theta about an axle 7.5 px below the cart's top, an axle disc of radius 5 in (129, 132, 203),
//! and a black track line at y = 100. pygame's `gfxdraw` truncates every vertex to whole pixels,
//! fills rounded scanline spans and draws an anti-aliased one-pixel outline; the result is close
//! to the integer polygon grown by [`POLYGON_GROW`], which is what we rasterise (with tiny-skia's
//! anti-aliasing). Other sizes scale that 600x400 geometry, so rendering at 64x64
//! directly approximates rendering at 600x400 and area-resizing.

use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Rect, Transform};

use super::dynamics::{HALF_POLE_LENGTH, State, X_THRESHOLD};
pub use crate::vision::RgbImage;

/// gymnasium's canvas.
pub const SCREEN_WIDTH: f64 = 600.0;
pub const SCREEN_HEIGHT: f64 = 400.0;
/// Pixels per metre: the 4.8 m wide world spans the canvas.
pub const SCALE: f64 = SCREEN_WIDTH / (X_THRESHOLD * 2.0);
const POLE_WIDTH: f64 = 10.0;
const POLE_LEN: f64 = SCALE * (2.0 * HALF_POLE_LENGTH);
pub const CART_WIDTH: f64 = 50.0;
const CART_HEIGHT: f64 = 30.0;
const AXLE_OFFSET: f64 = CART_HEIGHT / 4.0;
/// Height of the cart's top above the canvas bottom.
pub const CART_Y: f64 = 100.0;
const AXLE_RADIUS: f64 = POLE_WIDTH / 2.0;
/// How far gfxdraw's shape reaches beyond the integer polygon through the pixel centres. Its
/// scanline fill takes every pixel whose centre is within about half a pixel of an edge, and its
/// anti-aliased outline adds partial pixels beyond that; pixels cut near half by an edge mostly
/// end up as background. 0.4 gave the best pole and cart IoU against gymnasium's frames
/// (`tests/gym_fidelity.rs`; 0.5 put those near-half pixels on the wrong side).
const POLYGON_GROW: f64 = 0.4;

const CART_RGB: [u8; 3] = [0, 0, 0];
const POLE_RGB: [u8; 3] = [202, 152, 101];
const AXLE_RGB: [u8; 3] = [129, 132, 203];
const TRACK_RGB: [u8; 3] = [0, 0, 0];

/// A reusable renderer for one output size (keeps its canvas between frames).
pub struct Renderer {
    pixmap: Pixmap,
    sx: f32,
    sy: f32,
    /// Where the camera looks from (identity: gymnasium's view).
    view: Transform,
    /// What is behind the cart (gymnasium's white by default).
    background: Backdrop,
    /// The last frame, kept for the next one from gymnasium's view (see [`Still`]).
    still: Option<Still>,
}

/// From gymnasium's view only the cart and pole move over a still backdrop, so a frame is the
/// last one with the box its shapes covered, and this frame's box, painted again: the backdrop
/// copied back, the shapes and the track drawn as a whole frame draws them. 600x400 is 960 kB
/// of canvas filled and 240,000 pixels converted a frame; the boxes are a fraction of that.
struct Still {
    /// The canvas with only the backdrop on it.
    backdrop: Pixmap,
    /// The last frame as RGB8.
    rgb: Vec<u8>,
    /// The pixels the last frame's shapes may have touched.
    drawn: PixelBox,
}

/// A half-open box of pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PixelBox {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl PixelBox {
    const EMPTY: Self = Self {
        x0: usize::MAX,
        y0: usize::MAX,
        x1: 0,
        y1: 0,
    };

    /// The pixels a shape within `r` may touch: anti-aliasing reaches into the pixel beyond
    /// each edge; one more is margin.
    fn around(r: Rect, width: usize, height: usize) -> Self {
        let clamp = |v: f32, max: usize| (v.max(0.0) as usize).min(max);
        Self {
            x0: clamp(r.left().floor() - 2.0, width),
            y0: clamp(r.top().floor() - 2.0, height),
            x1: clamp(r.right().ceil() + 2.0, width),
            y1: clamp(r.bottom().ceil() + 2.0, height),
        }
    }

    fn union(self, o: Self) -> Self {
        Self {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// What the renderer paints before the scene, in 600x400 canvas units.
#[derive(Debug, Clone, PartialEq)]
pub enum Backdrop {
    Solid([u8; 3]),
    /// Top row to bottom row.
    Gradient([u8; 3], [u8; 3]),
    /// A checkerboard of square cells `cell` canvas pixels wide.
    Checker([u8; 3], [u8; 3], f64),
}

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("render size {width}x{height} is invalid: each side must be 1..=8192 pixels")]
    BadSize { width: usize, height: usize },
}

impl Renderer {
    pub fn new(width: usize, height: usize) -> Result<Self, RenderError> {
        let bad = || RenderError::BadSize { width, height };
        if !(1..=8192).contains(&width) || !(1..=8192).contains(&height) {
            return Err(bad());
        }
        let pixmap = Pixmap::new(width as u32, height as u32).ok_or_else(bad)?;
        Ok(Self {
            pixmap,
            sx: (width as f64 / SCREEN_WIDTH) as f32,
            sy: (height as f64 / SCREEN_HEIGHT) as f32,
            view: Transform::identity(),
            background: Backdrop::Solid([255, 255, 255]),
            still: None,
        })
    }

    /// Moves the camera: zoom and roll (degrees, counter-clockwise) about the image centre,
    /// then a shift of the image by `dx`, `dy` canvas pixels (right, down). Identity for
    /// (0, 0, 1, 0).
    pub fn set_view(&mut self, dx: f64, dy: f64, zoom: f64, roll_deg: f64) {
        let (w, h) = (self.width() as f32, self.height() as f32);
        self.view =
            Transform::from_translate(w / 2.0 + dx as f32 * self.sx, h / 2.0 + dy as f32 * self.sy)
                .pre_rotate(-roll_deg as f32)
                .pre_scale(zoom as f32, zoom as f32)
                .pre_translate(-w / 2.0, -h / 2.0);
        self.still = None;
    }

    pub fn set_backdrop(&mut self, backdrop: Backdrop) {
        self.background = backdrop;
        self.still = None;
    }

    pub fn width(&self) -> usize {
        self.pixmap.width() as usize
    }

    pub fn height(&self) -> usize {
        self.pixmap.height() as usize
    }

    /// The renderer as a pinhole camera (OpenCV convention: x right, y down, z forward), row-
    /// major K (3x3). The scene is planar, so a distortion-free pinhole looking straight at the
    /// plane of motion from a distance Z images it exactly as drawn: u = fx X / Z + cx, with fx =
    /// pixels per metre times Z. We take Z = 1 m, so fx and fy are pixels per metre along each
    /// axis (125 at 600x400; other sizes scale each axis), and the principal point is the image
    /// centre, where the optical axis meets the plane (x = 0, the height of the image's middle).
    pub fn pinhole_k(&self) -> [f64; 9] {
        let fx = SCALE * self.sx as f64;
        let fy = SCALE * self.sy as f64;
        let (cx, cy) = (self.width() as f64 / 2.0, self.height() as f64 / 2.0);
        [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]
    }

    pub fn render(&mut self, state: &State) -> RgbImage {
        let data = if self.view.is_identity() {
            // Copied from the kept frame: no zero-filled buffer first.
            self.draw_over_last(state).to_vec()
        } else {
            let mut data = vec![0; self.width() * self.height() * 3];
            self.render_into(state, &mut data);
            data
        };
        RgbImage::new(self.width(), self.height(), data)
    }

    /// Renders into an RGB8 (HWC) buffer of exactly width x height x 3 bytes.
    pub fn render_into(&mut self, state: &State, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            self.width() * self.height() * 3,
            "output buffer size"
        );
        if self.view.is_identity() {
            out.copy_from_slice(self.draw_over_last(state));
            return;
        }
        self.paint_backdrop();
        for (path, rgb) in self.scene(state) {
            self.fill(&path, rgb);
        }
        self.fill_track();
        to_rgb(&self.pixmap, self.whole(), out);
    }

    /// This frame from gymnasium's view, drawn over the last one ([`Still`]); its RGB8.
    fn draw_over_last(&mut self, state: &State) -> &[u8] {
        let scene = self.scene(state);
        let (w, h) = (self.width(), self.height());
        let drawn = scene
            .iter()
            .map(|(path, _)| PixelBox::around(path.bounds(), w, h))
            .fold(PixelBox::EMPTY, PixelBox::union);
        let (paint, mut still) = match self.still.take() {
            Some(still) => (still.drawn.union(drawn), still),
            None => {
                self.paint_backdrop();
                let still = Still {
                    backdrop: self.pixmap.clone(),
                    rgb: vec![0; w * h * 3],
                    drawn,
                };
                (self.whole(), still)
            }
        };
        // Inside the box the canvas is what a fresh frame's would be; outside it, where the
        // track gets a second coat, it is never read (only the box goes to RGB, and the box is
        // copied back from the backdrop before anything is drawn on it).
        copy_box(&still.backdrop, &mut self.pixmap, paint);
        for (path, rgb) in &scene {
            self.fill(path, *rgb);
        }
        self.fill_track();
        to_rgb(&self.pixmap, paint, &mut still.rgb);
        still.drawn = drawn;
        &self.still.insert(still).rgb
    }

    fn whole(&self) -> PixelBox {
        PixelBox {
            x0: 0,
            y0: 0,
            x1: self.width(),
            y1: self.height(),
        }
    }

    fn paint_backdrop(&mut self) {
        let (w, h) = (self.width(), self.height());
        let (sx, sy) = (self.sx as f64, self.sy as f64);
        let colour_at: Box<dyn Fn(usize, usize) -> [u8; 3]> = match self.background.clone() {
            Backdrop::Solid(c) => {
                self.pixmap.fill(Color::from_rgba8(c[0], c[1], c[2], 255));
                return;
            }
            Backdrop::Gradient(top, bottom) => Box::new(move |_, y| {
                let t = y as f64 / (h.max(2) - 1) as f64;
                std::array::from_fn(|i| {
                    (top[i] as f64 * (1.0 - t) + bottom[i] as f64 * t).round() as u8
                })
            }),
            Backdrop::Checker(a, b, cell) => Box::new(move |x, y| {
                let (i, j) = (
                    (x as f64 / (cell * sx)) as usize,
                    (y as f64 / (cell * sy)) as usize,
                );
                if (i + j) % 2 == 0 { a } else { b }
            }),
        };
        for (i, px) in self.pixmap.data_mut().chunks_exact_mut(4).enumerate() {
            let c = colour_at(i % w, i / w);
            px.copy_from_slice(&[c[0], c[1], c[2], 255]);
        }
    }

    /// The cart, the pole and the axle, in drawing order, with their colours.
    fn scene(&self, state: &State) -> Vec<(tiny_skia::Path, [u8; 3])> {
        let mut scene = Vec::with_capacity(3);
        let cart_x = state.x * SCALE + SCREEN_WIDTH / 2.0;

        let (l, r, t, b) = (
            -CART_WIDTH / 2.0,
            CART_WIDTH / 2.0,
            CART_HEIGHT / 2.0,
            -CART_HEIGHT / 2.0,
        );
        let cart = [(l, b), (l, t), (r, t), (r, b)].map(|(px, py)| (px + cart_x, py + CART_Y));
        scene.extend(self.gfxdraw_polygon(&cart).map(|p| (p, CART_RGB)));

        let (l, r, t, b) = (
            -POLE_WIDTH / 2.0,
            POLE_WIDTH / 2.0,
            POLE_LEN - POLE_WIDTH / 2.0,
            -POLE_WIDTH / 2.0,
        );
        // pygame's Vector2.rotate_rad(-theta): counter-clockwise by -theta in y-up coordinates.
        let (sin, cos) = (-state.theta).sin_cos();
        let pole = [(l, b), (l, t), (r, t), (r, b)].map(|(px, py)| {
            (
                px * cos - py * sin + cart_x,
                px * sin + py * cos + CART_Y + AXLE_OFFSET,
            )
        });
        scene.extend(self.gfxdraw_polygon(&pole).map(|p| (p, POLE_RGB)));

        // gfxdraw's filled_circle + aacircle at integer centre: a disc of radius r + 1/2 around
        // the centre pixel's middle.
        let (cx, cy) = to_canvas(trunc(cart_x), trunc(CART_Y + AXLE_OFFSET));
        let rad = AXLE_RADIUS + 0.5;
        if let Some(oval) = Rect::from_ltrb(
            ((cx - rad) as f32) * self.sx,
            ((cy - rad) as f32) * self.sy,
            ((cx + rad) as f32) * self.sx,
            ((cy + rad) as f32) * self.sy,
        ) {
            let mut pb = PathBuilder::new();
            pb.push_oval(oval);
            scene.extend(pb.finish().map(|p| (p, AXLE_RGB)));
        }
        scene
    }

    /// gfxdraw.hline(0, 600, 100): one pixel row, which the flip puts at row 299, drawn over
    /// the shapes. A moved camera sees the track go on past gymnasium's canvas.
    fn fill_track(&mut self) {
        let row = SCREEN_HEIGHT - CART_Y - 1.0;
        let (left, right) = if self.view.is_identity() {
            (0.0, SCREEN_WIDTH)
        } else {
            (-SCREEN_WIDTH, 2.0 * SCREEN_WIDTH)
        };
        if let Some(rect) = Rect::from_ltrb(
            left as f32 * self.sx,
            row as f32 * self.sy,
            right as f32 * self.sx,
            (row + 1.0) as f32 * self.sy,
        ) {
            self.fill(&PathBuilder::from_rect(rect), TRACK_RGB);
        }
    }

    /// gfxdraw's filled + anti-aliased polygon: vertices truncated to pixels, taken at pixel
    /// centres, and the convex polygon grown by half a pixel.
    fn gfxdraw_polygon(&self, pts: &[(f64, f64); 4]) -> Option<tiny_skia::Path> {
        let centres = pts.map(|(x, y)| to_canvas(trunc(x), trunc(y)));
        let grown = grow_convex(&centres, POLYGON_GROW);
        let mut pb = PathBuilder::new();
        for (i, &(x, y)) in grown.iter().enumerate() {
            let (x, y) = (x as f32 * self.sx, y as f32 * self.sy);
            if i == 0 {
                pb.move_to(x, y)
            } else {
                pb.line_to(x, y)
            }
        }
        pb.close();
        pb.finish()
    }

    fn fill(&mut self, path: &tiny_skia::Path, rgb: [u8; 3]) {
        let mut paint = Paint::default();
        paint.set_color_rgba8(rgb[0], rgb[1], rgb[2], 255);
        paint.anti_alias = true;
        self.pixmap
            .fill_path(path, &paint, FillRule::Winding, self.view, None);
    }
}

/// Copies the pixels in `b` from one canvas to another of the same size.
fn copy_box(from: &Pixmap, to: &mut Pixmap, b: PixelBox) {
    let w = from.width() as usize * 4;
    let (src, dst) = (from.data(), to.data_mut());
    for y in b.y0..b.y1 {
        let (x0, x1) = (y * w + b.x0 * 4, y * w + b.x1 * 4);
        dst[x0..x1].copy_from_slice(&src[x0..x1]);
    }
}

/// The canvas's pixels in `b` as RGB8 into `out` (the whole frame's layout). Every colour is
/// opaque, so the premultiplied RGBA is plain RGB.
fn to_rgb(canvas: &Pixmap, b: PixelBox, out: &mut [u8]) {
    let w = canvas.width() as usize;
    for y in b.y0..b.y1 {
        let src = &canvas.data()[(y * w + b.x0) * 4..(y * w + b.x1) * 4];
        let dst = &mut out[(y * w + b.x0) * 3..(y * w + b.x1) * 3];
        for (d, s) in dst.chunks_exact_mut(3).zip(src.chunks_exact(4)) {
            d.copy_from_slice(&s[..3]);
        }
    }
}

fn trunc(v: f64) -> f64 {
    // pygame converts coordinates with int(): towards zero.
    v.trunc()
}

/// From gymnasium's y-up pixel index to the flipped canvas, at the pixel's centre.
fn to_canvas(px: f64, py: f64) -> (f64, f64) {
    (px + 0.5, SCREEN_HEIGHT - (py + 0.5))
}

/// Offsets every edge of a convex polygon outward by `d` and re-intersects neighbouring edges
/// (a mitred dilation). Degenerate (repeated) vertices are skipped.
fn grow_convex(pts: &[(f64, f64); 4], d: f64) -> Vec<(f64, f64)> {
    let mut v: Vec<(f64, f64)> = Vec::with_capacity(4);
    for &p in pts {
        if v.last() != Some(&p) && (v.len() < 3 || v[0] != p) {
            v.push(p);
        }
    }
    if v.len() < 3 {
        // A point or segment: grow it into a box so that it still shows.
        let (x0, x1) = v
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
        let (y0, y1) = v
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
        return vec![
            (x0 - d, y0 - d),
            (x1 + d, y0 - d),
            (x1 + d, y1 + d),
            (x0 - d, y1 + d),
        ];
    }
    let n = v.len();
    let area2: f64 = (0..n)
        .map(|i| {
            let (a, b) = (v[i], v[(i + 1) % n]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum();
    let orient = if area2 >= 0.0 { 1.0 } else { -1.0 };
    // Outward offset line for each edge i (from v[i] to v[i+1]): point + normal * d.
    let lines: Vec<((f64, f64), (f64, f64))> = (0..n)
        .map(|i| {
            let (a, b) = (v[i], v[(i + 1) % n]);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len = (dx * dx + dy * dy).sqrt();
            let normal = (orient * dy / len, -orient * dx / len);
            ((a.0 + normal.0 * d, a.1 + normal.1 * d), (dx, dy))
        })
        .collect();
    (0..n)
        .map(|i| {
            let (p1, d1) = lines[(i + n - 1) % n];
            let (p2, d2) = lines[i];
            let den = d1.0 * d2.1 - d1.1 * d2.0;
            if den.abs() < 1e-12 {
                return p2;
            }
            let t = ((p2.0 - p1.0) * d2.1 - (p2.1 - p1.1) * d2.0) / den;
            (p1.0 + d1.0 * t, p1.1 + d1.1 * t)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn growing_a_square_by_half_adds_one_to_each_side() {
        let sq = [(0.0, 0.0), (0.0, 2.0), (2.0, 2.0), (2.0, 0.0)];
        let g = grow_convex(&sq, 0.5);
        let xs: Vec<f64> = g.iter().map(|p| p.0).collect();
        let ys: Vec<f64> = g.iter().map(|p| p.1).collect();
        assert_eq!(xs.iter().cloned().fold(f64::MAX, f64::min), -0.5);
        assert_eq!(xs.iter().cloned().fold(f64::MIN, f64::max), 2.5);
        assert_eq!(ys.iter().cloned().fold(f64::MAX, f64::min), -0.5);
        assert_eq!(ys.iter().cloned().fold(f64::MIN, f64::max), 2.5);
    }

    #[test]
    fn cart_is_black_and_background_white() {
        let mut r = Renderer::new(600, 400).unwrap();
        let img = r.render(&State::default());
        assert_eq!(img.pixel(0, 0), [255, 255, 255]);
        assert_eq!(img.pixel(300, 310), [0, 0, 0]);
        assert_eq!(img.pixel(300, 200), POLE_RGB);
    }

    /// Every frame drawn over the last one, box by box, is the frame a fresh renderer draws,
    /// byte for byte: at sizes whose track row and canvas edge fall between pixels, over each
    /// backdrop, with the cart running off either edge and the pole past the episode's limit.
    #[test]
    fn a_frame_drawn_over_the_last_is_the_frame_drawn_afresh() {
        let backdrops = [
            Backdrop::Solid([255, 255, 255]),
            Backdrop::Gradient([20, 40, 200], [250, 240, 10]),
            Backdrop::Checker([0, 0, 0], [255, 255, 255], 32.0),
        ];
        for (w, h) in [(600, 400), (128, 128), (64, 64), (97, 61)] {
            for backdrop in &backdrops {
                let mut kept = Renderer::new(w, h).unwrap();
                kept.set_backdrop(backdrop.clone());
                for i in 0..120 {
                    // A walk over the whole track and beyond, with jumps.
                    let f = (i as f64 * 0.618_034).fract();
                    let g = (i as f64 * 0.377_11).fract();
                    let state = State::new(-2.8 + 5.6 * f, 0.0, -0.4 + 0.8 * g, 0.0);
                    let mut fresh = Renderer::new(w, h).unwrap();
                    fresh.set_backdrop(backdrop.clone());
                    assert!(
                        kept.render(&state).data == fresh.render(&state).data,
                        "{w}x{h} {backdrop:?}, frame {i}: {state:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn rejects_bad_sizes() {
        assert!(Renderer::new(0, 10).is_err());
        assert!(Renderer::new(10, 100_000).is_err());
    }
}
