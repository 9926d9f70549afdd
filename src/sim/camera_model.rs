//! A camera model for the simulated world: where the camera sits (pose), what is behind the
//! cart (background), the light, the optics (blur), the sensor (noise) and the link (JPEG). It
//! is defined on gymnasium's 600x400 canvas (pixel figures are canvas pixels; other image sizes
//! scale them), read from TOML (`cartpole render --camera FILE.toml`, `camera_sim --camera`),
//! and drawn per episode from ranges (`--camera-randomize FILE.toml`, [`CameraRanges`]).

use std::path::Path;

use anyhow::{Context, Result, bail};
use rand::Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::render::{Backdrop, Renderer};
use crate::vision::{Codec, decode_compressed, encode_compressed};

/// Where the camera looks from, relative to gymnasium's view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Pose {
    /// The image moves this many canvas pixels right (the camera moved left).
    pub offset_x_px: f64,
    /// The image moves this many canvas pixels down.
    pub offset_y_px: f64,
    /// Magnification about the image centre (> 1: closer).
    pub zoom: f64,
    /// Counter-clockwise roll of the image, degrees.
    pub roll_deg: f64,
}

impl Default for Pose {
    fn default() -> Self {
        Self {
            offset_x_px: 0.0,
            offset_y_px: 0.0,
            zoom: 1.0,
            roll_deg: 0.0,
        }
    }
}

/// What is behind the cart.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum Background {
    Solid {
        rgb: [u8; 3],
    },
    /// Top row to bottom row.
    Gradient {
        top: [u8; 3],
        bottom: [u8; 3],
    },
    /// A checkerboard of `cell_px`-wide squares.
    Texture {
        a: [u8; 3],
        b: [u8; 3],
        cell_px: f64,
    },
}

impl Default for Background {
    fn default() -> Self {
        Background::Solid {
            rgb: [255, 255, 255],
        }
    }
}

impl Background {
    fn colours(&self) -> Vec<[u8; 3]> {
        match self {
            Background::Solid { rgb } => vec![*rgb],
            Background::Gradient { top, bottom } => vec![*top, *bottom],
            Background::Texture { a, b, .. } => vec![*a, *b],
        }
    }

    fn backdrop(&self) -> Backdrop {
        match self {
            Background::Solid { rgb } => Backdrop::Solid(*rgb),
            Background::Gradient { top, bottom } => Backdrop::Gradient(*top, *bottom),
            Background::Texture { a, b, cell_px } => Backdrop::Checker(*a, *b, cell_px.max(1.0)),
        }
    }
}

/// Light: out = gain x balance[c] x in + offset, per channel, clamped to 0..=255.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Light {
    pub gain: f64,
    /// 8-bit levels added after the gain.
    pub offset: f64,
    /// Per-channel factors (R, G, B), white balance.
    pub balance: [f64; 3],
}

impl Default for Light {
    fn default() -> Self {
        Self {
            gain: 1.0,
            offset: 0.0,
            balance: [1.0; 3],
        }
    }
}

/// Colours of the scene the background must stand apart from.
const SCENE_RGB: [[u8; 3]; 2] = [[0, 0, 0], [202, 152, 101]];

/// The smallest distance (in RGB, 0..=441) a background colour keeps from the cart and pole.
pub const CONTRAST_FLOOR: f64 = 60.0;

fn rgb_distance(a: [u8; 3], b: [u8; 3]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y as f64).powi(2))
        .sum::<f64>()
        .sqrt()
}

/// A random colour at least [`CONTRAST_FLOOR`] from the cart and the pole.
fn contrasting_colour(rng: &mut impl Rng) -> [u8; 3] {
    loop {
        let c: [u8; 3] = [rng.random(), rng.random(), rng.random()];
        if SCENE_RGB
            .iter()
            .all(|s| rgb_distance(c, *s) >= CONTRAST_FLOOR)
        {
            return c;
        }
    }
}

/// One camera.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraModel {
    pub pose: Pose,
    pub background: Background,
    pub light: Light,
    /// Gaussian blur, sigma in canvas pixels (0: sharp).
    pub blur_sigma_px: f64,
    /// Gaussian sensor noise, sigma in 8-bit levels.
    pub noise_sigma: f64,
    /// JPEG quality of the link (absent: uncompressed).
    pub jpeg_quality: Option<u8>,
    /// What `cartpole calibrate` found for this camera (perception reads it; the world
    /// ignores it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calibration: Option<toml::Table>,
}

impl CameraModel {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the camera file {}", path.display()))?;
        let cam: CameraModel = toml::from_str(&text)
            .with_context(|| format!("{} is not a camera file", path.display()))?;
        cam.validate()
            .with_context(|| format!("camera file {}", path.display()))?;
        Ok(cam)
    }

    pub fn validate(&self) -> Result<()> {
        let p = &self.pose;
        if !(p.zoom > 0.2 && p.zoom < 5.0) {
            bail!("pose.zoom must be in (0.2, 5), got {}", p.zoom);
        }
        if ![p.offset_x_px, p.offset_y_px, p.roll_deg]
            .iter()
            .all(|v| v.is_finite())
        {
            bail!("pose values must be finite");
        }
        if !(self.light.gain > 0.0 && self.light.balance.iter().all(|b| *b > 0.0)) {
            bail!("light.gain and light.balance must be positive");
        }
        if !(self.blur_sigma_px >= 0.0 && self.noise_sigma >= 0.0) {
            bail!("blur_sigma_px and noise_sigma must be >= 0");
        }
        if self.jpeg_quality.is_some_and(|q| !(1..=100).contains(&q)) {
            bail!("jpeg_quality must be in 1..=100");
        }
        if let Some(c) = self.background.colours().into_iter().find(|c| {
            SCENE_RGB
                .iter()
                .any(|s| rgb_distance(*c, *s) < CONTRAST_FLOOR)
        }) {
            bail!(
                "background colour {c:?} is within {CONTRAST_FLOOR} (RGB distance) of the cart or pole: \
                 they would vanish into it"
            );
        }
        Ok(())
    }

    /// Gymnasium's camera: identity pose, white, perfect light, sharp, clean.
    pub fn is_gymnasium(&self) -> bool {
        CameraModel {
            calibration: None,
            ..self.clone()
        } == CameraModel::default()
    }

    /// Points the renderer: pose and background.
    pub fn configure(&self, renderer: &mut Renderer) {
        let p = &self.pose;
        renderer.set_view(p.offset_x_px, p.offset_y_px, p.zoom, p.roll_deg);
        renderer.set_backdrop(self.background.backdrop());
    }

    /// Light, blur, noise and JPEG on a rendered `width` x `height` RGB8 frame, in that order
    /// (the order light meets a sensor and the sensor's bytes meet a link).
    pub fn develop(&self, rgb: &mut [u8], width: usize, height: usize, rng: &mut impl Rng) {
        let l = &self.light;
        if l.gain != 1.0 || l.offset != 0.0 || l.balance != [1.0; 3] {
            // One lookup table per channel: the same affine map for every byte of the channel.
            let luts: [[u8; 256]; 3] = std::array::from_fn(|c| {
                std::array::from_fn(|v| {
                    (v as f64 * l.gain * l.balance[c] + l.offset)
                        .round()
                        .clamp(0.0, 255.0) as u8
                })
            });
            for px in rgb.chunks_exact_mut(3) {
                for (v, lut) in px.iter_mut().zip(&luts) {
                    *v = lut[*v as usize];
                }
            }
        }
        // Canvas pixels to this image's pixels (the mean of the two axes' scales).
        let scale = 0.5 * (width as f64 / 600.0 + height as f64 / 400.0);
        let sigma = self.blur_sigma_px * scale;
        if sigma > 0.05 {
            gaussian_blur(rgb, width, height, sigma);
        }
        if self.noise_sigma > 0.0 {
            add_noise(rgb, self.noise_sigma, rng);
        }
        if let Some(q) = self.jpeg_quality
            && let Ok(jpeg) = encode_compressed(Codec::Jpeg, q, width as u32, height as u32, rgb)
            && let Ok(back) = decode_compressed("jpeg", &jpeg)
        {
            rgb.copy_from_slice(&back.data);
        }
    }
}

/// Gaussian sensor noise of `sigma` levels, rounded. The pixel is an integer, so
/// round(v + n) = v + round(n): the noise is drawn as rounded deviates from a table of 4096
/// (redrawn per frame from `rng`), indexed by ChaCha8 seeded from it. A frame has
/// hundreds of thousands of bytes; a full-precision normal draw per byte was most of the cost.
fn add_noise(rgb: &mut [u8], sigma: f64, rng: &mut impl Rng) {
    use rand::SeedableRng;
    let n = Normal::new(0.0, sigma).expect("sigma > 0");
    let table: Vec<i16> = (0..4096)
        .map(|_| n.sample(rng).round().clamp(-255.0, 255.0) as i16)
        .collect();
    let mut fast = rand_chacha::ChaCha8Rng::seed_from_u64(rng.random());
    for chunk in rgb.chunks_mut(5) {
        // Five 12-bit indices from one 64-bit draw.
        let mut bits: u64 = fast.random();
        for v in chunk {
            let d = table[(bits & 0xfff) as usize];
            bits >>= 12;
            *v = (*v as i16 + d).clamp(0, 255) as u8;
        }
    }
}

/// Separable Gaussian blur (kernel to 3 sigma), edges clamped. f32 with an unclamped interior:
/// the blur runs on every 600x400 frame of a randomised collection.
fn gaussian_blur(rgb: &mut [u8], w: usize, h: usize, sigma: f64) {
    let r = (3.0 * sigma).ceil() as usize;
    let k: Vec<f32> = (-(r as isize)..=r as isize)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let sum: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|v| v / sum).collect();
    let src: Vec<f32> = rgb.iter().map(|&v| v as f32).collect();
    let mut tmp = vec![0f32; rgb.len()];
    // Horizontal: each row padded by r clamped pixels, so the taps need no bounds logic.
    let mut row = vec![0f32; (w + 2 * r) * 3];
    for y in 0..h {
        let line = &src[y * w * 3..(y + 1) * w * 3];
        for x in 0..w + 2 * r {
            let sx = x.saturating_sub(r).min(w - 1);
            row[x * 3..x * 3 + 3].copy_from_slice(&line[sx * 3..sx * 3 + 3]);
        }
        let out = &mut tmp[y * w * 3..(y + 1) * w * 3];
        for (j, &kv) in k.iter().enumerate() {
            for (o, &v) in out.iter_mut().zip(&row[j * 3..j * 3 + w * 3]) {
                *o += kv * v;
            }
        }
    }
    // Vertical: whole rows at a time, the clamped row index per tap.
    let mut acc = vec![0f32; w * 3];
    for y in 0..h {
        acc.iter_mut().for_each(|a| *a = 0.0);
        for (j, &kv) in k.iter().enumerate() {
            let sy = (y + j).saturating_sub(r).min(h - 1);
            for (a, &v) in acc.iter_mut().zip(&tmp[sy * w * 3..(sy + 1) * w * 3]) {
                *a += kv * v;
            }
        }
        for (o, &a) in rgb[y * w * 3..(y + 1) * w * 3].iter_mut().zip(&acc) {
            // Non-negative, so adding a half and truncating rounds (no libm call).
            *o = (a + 0.5).min(255.0) as u8;
        }
    }
}

/// What a calibration leaves of a camera's pose: through its calibrated window a camera shows
/// the track where the reference camera (our renderer) does, up to these errors (standard
/// deviations). `cartpole calibrate` from 5-10 s of a moving cart measured centre within ~0.3
/// px, scale within 0.7 % and roll within 0.02 deg (docs/cameras.md): draws of that order.
pub const CALIBRATION_RESIDUAL: Pose = Pose {
    offset_x_px: 0.4,
    offset_y_px: 0.4,
    zoom: 0.005,
    roll_deg: 0.1,
};

impl CameraModel {
    /// The camera as seen through its calibrated window: everything but the pose kept, the pose
    /// replaced by a draw of what a calibration leaves ([`CALIBRATION_RESIDUAL`]). Rendered so
    /// rather than cut from the posed image: at 64x64 the two differ by resampling, under 2/255
    /// on average (`perception::calibration`'s tests).
    pub fn calibrated_view(&self, rng: &mut impl Rng) -> CameraModel {
        let r = CALIBRATION_RESIDUAL;
        let mut n =
            |sigma: f64| sigma * Distribution::<f64>::sample(&rand_distr::StandardNormal, rng);
        CameraModel {
            pose: Pose {
                offset_x_px: n(r.offset_x_px),
                offset_y_px: n(r.offset_y_px),
                zoom: 1.0 + n(r.zoom),
                roll_deg: n(r.roll_deg),
            },
            calibration: None,
            ..self.clone()
        }
    }
}

/// Ranges a camera is drawn from, per episode (`--camera-randomize FILE.toml`). Each `[lo, hi]`
/// is uniform; `jpeg_quality` `[0, 0]` means no JPEG.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraRanges {
    pub offset_x_px: [f64; 2],
    pub offset_y_px: [f64; 2],
    pub zoom: [f64; 2],
    pub roll_deg: [f64; 2],
    pub gain: [f64; 2],
    /// Each channel's factor is 1 +- this.
    pub balance: f64,
    pub light_offset: [f64; 2],
    /// Share of episodes with a random solid, gradient or textured background (else white).
    pub random_background: f64,
    pub blur_sigma_px: [f64; 2],
    pub noise_sigma: [f64; 2],
    /// Share of episodes whose frames go through JPEG, at a quality drawn from `jpeg_quality`.
    pub jpeg_share: f64,
    pub jpeg_quality: [u8; 2],
}

/// The ranges: +-24 px, zoom 0.9-1.1, roll +-2 deg, gain 0.7-1.3 with +-10 % balance,
/// any background over the contrast floor, blur to 1.5 px, noise to 8 levels, JPEG >= 50.
impl Default for CameraRanges {
    fn default() -> Self {
        Self {
            offset_x_px: [-24.0, 24.0],
            offset_y_px: [-24.0, 24.0],
            zoom: [0.9, 1.1],
            roll_deg: [-2.0, 2.0],
            gain: [0.7, 1.3],
            balance: 0.1,
            light_offset: [-10.0, 10.0],
            random_background: 0.8,
            blur_sigma_px: [0.0, 1.5],
            noise_sigma: [0.0, 8.0],
            jpeg_share: 0.5,
            jpeg_quality: [50, 95],
        }
    }
}

impl CameraRanges {
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the camera ranges {}", path.display()))?;
        toml::from_str(&text)
            .with_context(|| format!("{} is not a camera-ranges file", path.display()))
    }

    /// One camera from the ranges; every background colour keeps the contrast floor.
    pub fn sample(&self, rng: &mut impl Rng) -> CameraModel {
        let mut u = |r: [f64; 2]| {
            if r[1] > r[0] {
                rng.random_range(r[0]..=r[1])
            } else {
                r[0]
            }
        };
        let pose = Pose {
            offset_x_px: u(self.offset_x_px),
            offset_y_px: u(self.offset_y_px),
            zoom: u(self.zoom),
            roll_deg: u(self.roll_deg),
        };
        let b = self.balance;
        let light = Light {
            gain: u(self.gain),
            offset: u(self.light_offset),
            balance: [
                u([1.0 - b, 1.0 + b]),
                u([1.0 - b, 1.0 + b]),
                u([1.0 - b, 1.0 + b]),
            ],
        };
        let blur_sigma_px = u(self.blur_sigma_px);
        let noise_sigma = u(self.noise_sigma);
        let background = if rng.random_bool(self.random_background.clamp(0.0, 1.0)) {
            match rng.random_range(0..3) {
                0 => Background::Solid {
                    rgb: contrasting_colour(rng),
                },
                1 => Background::Gradient {
                    top: contrasting_colour(rng),
                    bottom: contrasting_colour(rng),
                },
                _ => Background::Texture {
                    a: contrasting_colour(rng),
                    b: contrasting_colour(rng),
                    cell_px: rng.random_range(8.0..64.0),
                },
            }
        } else {
            Background::default()
        };
        let jpeg_quality = rng.random_bool(self.jpeg_share.clamp(0.0, 1.0)).then(|| {
            rng.random_range(self.jpeg_quality[0].max(1)..=self.jpeg_quality[1].clamp(1, 100))
        });
        CameraModel {
            pose,
            background,
            light,
            blur_sigma_px,
            noise_sigma,
            jpeg_quality,
            calibration: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::State;
    use rand::SeedableRng;

    fn cart_column(img: &[u8], w: usize, row: usize) -> f64 {
        let line = &img[row * w * 3..(row + 1) * w * 3];
        let (mut sum, mut mass) = (0.0, 0.0);
        for (x, px) in line.chunks_exact(3).enumerate() {
            let dark = 255.0 - (px[0] as f64 + px[1] as f64 + px[2] as f64) / 3.0;
            if dark > 128.0 {
                sum += dark * (x as f64 + 0.5);
                mass += dark;
            }
        }
        sum / mass
    }

    #[test]
    fn the_default_camera_is_gymnasiums() {
        let mut plain = Renderer::new(600, 400).unwrap();
        let mut cam = Renderer::new(600, 400).unwrap();
        CameraModel::default().configure(&mut cam);
        let s = State::new(0.3, 0.0, 0.05, 0.0);
        assert_eq!(plain.render(&s), cam.render(&s));
        assert!(CameraModel::default().is_gymnasium());
    }

    #[test]
    fn pose_moves_and_scales_the_image() {
        let s = State::new(0.8, 0.0, 0.0, 0.0);
        let row = 400 - 90;
        let at = |pose: Pose| {
            let mut r = Renderer::new(600, 400).unwrap();
            CameraModel {
                pose,
                ..Default::default()
            }
            .configure(&mut r);
            cart_column(&r.render(&s).data, 600, row)
        };
        let base = at(Pose::default());
        assert!((base - (300.0 + 0.8 * 125.0)).abs() < 1.0, "{base}");
        let shifted = at(Pose {
            offset_x_px: 20.0,
            ..Default::default()
        });
        assert!((shifted - base - 20.0).abs() < 1.0, "{shifted}");
        // Zoom 1.1 about the centre: the cart's distance from the centre grows by 10 %; the
        // row through the cart moves too, so take the row the zoom maps it to.
        let mut r = Renderer::new(600, 400).unwrap();
        CameraModel {
            pose: Pose {
                zoom: 1.1,
                ..Default::default()
            },
            ..Default::default()
        }
        .configure(&mut r);
        let zoomed_row = (200.0 + (row as f64 + 0.5 - 200.0) * 1.1) as usize;
        let zoomed = cart_column(&r.render(&s).data, 600, zoomed_row);
        assert!(
            (zoomed - (300.0 + 1.1 * (base - 300.0))).abs() < 1.5,
            "{zoomed}"
        );
    }

    #[test]
    fn develop_changes_light_blur_noise_and_compresses() {
        let mut r = Renderer::new(120, 80).unwrap();
        let clean = r.render(&State::new(0.0, 0.0, 0.0, 0.0)).data;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut dark = clean.clone();
        CameraModel {
            light: Light {
                gain: 0.5,
                ..Default::default()
            },
            ..Default::default()
        }
        .develop(&mut dark, 120, 80, &mut rng);
        assert_eq!(dark[0], 128); // white * 0.5, rounded
        let mut noisy = clean.clone();
        let cam = CameraModel {
            blur_sigma_px: 3.0,
            noise_sigma: 5.0,
            jpeg_quality: Some(60),
            ..Default::default()
        };
        cam.develop(&mut noisy, 120, 80, &mut rng);
        let diff = noisy.iter().zip(&clean).filter(|(a, b)| a != b).count();
        assert!(diff > clean.len() / 2, "{diff}");
    }

    #[test]
    fn a_calibrated_view_keeps_the_camera_but_its_pose() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let cam = CameraRanges::default().sample(&mut rng);
        let seen = cam.calibrated_view(&mut rng);
        assert_eq!(seen.light, cam.light);
        assert_eq!(seen.background, cam.background);
        assert_eq!(seen.jpeg_quality, cam.jpeg_quality);
        let p = seen.pose;
        assert!(
            p.offset_x_px.abs() < 2.0 && p.offset_y_px.abs() < 2.0,
            "{p:?}"
        );
        assert!(
            (p.zoom - 1.0).abs() < 0.025 && p.roll_deg.abs() < 0.5,
            "{p:?}"
        );
        assert_ne!(p, Pose::default());
    }

    #[test]
    fn camera_files_are_checked() {
        let cam: CameraModel = toml::from_str(
            "jpeg_quality = 75\n[pose]\noffset_x_px = 10\nzoom = 0.95\n[background]\nkind = \"gradient\"\ntop = [40, 60, 90]\nbottom = [120, 130, 140]\n",
        )
        .unwrap();
        cam.validate().unwrap();
        assert_eq!(cam.pose.zoom, 0.95);
        let grey_cart: CameraModel =
            toml::from_str("[background]\nkind = \"solid\"\nrgb = [10, 10, 10]\n").unwrap();
        assert!(grey_cart.validate().is_err());
        assert!(toml::from_str::<CameraModel>("[pose]\nzoon = 1.0\n").is_err());
    }

    #[test]
    fn drawn_cameras_stay_inside_the_ranges_and_over_the_contrast_floor() {
        let ranges = CameraRanges::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let cam = ranges.sample(&mut rng);
            cam.validate().unwrap();
            assert!((0.9..=1.1).contains(&cam.pose.zoom));
            assert!(cam.pose.offset_x_px.abs() <= 24.0);
            assert!(cam.jpeg_quality.is_none_or(|q| q >= 50));
        }
    }
}
