//! The simulator and renderer against gymnasium 1.x fixtures (made by
//! `scripts/make_gym_fixtures.py`): physics bit for bit, frames within a pixel-error and IoU bound.

use std::path::Path;

use cartpole::sim::{Action, Renderer, RgbImage, State, dynamics};
use cartpole::vision::Preprocessor;
use serde::Deserialize;

#[derive(Deserialize)]
struct Trajectories {
    gymnasium: String,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    initial_state: [u64; 4],
    actions: Vec<u8>,
    states: Vec<[u64; 4]>,
    terminated: Vec<bool>,
}

fn fixtures() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"))
}

#[test]
fn physics_is_bit_identical_to_gymnasium() {
    let text = std::fs::read_to_string(fixtures().join("trajectories.json")).unwrap();
    let t: Trajectories = serde_json::from_str(&text).unwrap();
    assert!(
        t.gymnasium.starts_with("1."),
        "fixture made with gymnasium {}",
        t.gymnasium
    );
    let mut steps = 0;
    for (ci, case) in t.cases.iter().enumerate() {
        let mut s = State::from_array(case.initial_state.map(f64::from_bits));
        for (k, (&a, want)) in case.actions.iter().zip(&case.states).enumerate() {
            s = dynamics::step(s, Action::from_index(a).unwrap());
            let got = s.to_array().map(f64::to_bits);
            assert_eq!(
                got,
                *want,
                "case {ci} step {k}: {:?} vs {:?}",
                s,
                want.map(f64::from_bits)
            );
            assert_eq!(
                s.is_terminal(),
                case.terminated[k],
                "case {ci} step {k} termination"
            );
            steps += 1;
        }
    }
    assert!(steps > 5_000, "fixture too small: {steps} steps");
}

#[derive(Deserialize)]
struct RenderFixtures {
    frames: Vec<RenderFrame>,
}

#[derive(Deserialize)]
struct RenderFrame {
    file: String,
    state: [f64; 4],
}

/// Mean absolute error per channel in [0, 255].
fn mean_abs_error(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).abs())
        .sum::<f64>()
        / a.len() as f64
}

/// gymnasium's palette: background, cart and track, pole, axle.
const PALETTE: [[u8; 3]; 4] = [[255, 255, 255], [0, 0, 0], [202, 152, 101], [129, 132, 203]];

/// Segments a frame by nearest palette colour: an anti-aliased edge pixel belongs to a shape
/// when it is more than half covered by it.
fn segment(img: &RgbImage) -> Vec<usize> {
    img.data
        .chunks_exact(3)
        .map(|p| {
            let d = |c: &[u8; 3]| {
                p.iter()
                    .zip(c)
                    .map(|(&a, &b)| (a as i32 - b as i32).pow(2))
                    .sum::<i32>()
            };
            (0..PALETTE.len()).min_by_key(|&i| d(&PALETTE[i])).unwrap()
        })
        .collect()
}

/// IoU of the pixels labelled `class` in two segmentations.
fn mask_iou(a: &[usize], b: &[usize], class: usize) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&la, &lb) in a.iter().zip(b) {
        inter += (la == class && lb == class) as usize;
        union += (la == class || lb == class) as usize;
    }
    inter as f64 / union.max(1) as f64
}

#[test]
fn renderer_matches_gymnasium_frames() {
    let dir = fixtures().join("render");
    let meta: RenderFixtures =
        serde_json::from_str(&std::fs::read_to_string(dir.join("states.json")).unwrap()).unwrap();
    let mut renderer = Renderer::new(600, 400).unwrap();
    let mut small = Renderer::new(64, 64).unwrap();
    let mut pre = Preprocessor::new(None);
    let (mut worst_mae, mut worst_cart, mut worst_pole, mut worst_small) = (0f64, 1f64, 1f64, 0f64);
    for f in &meta.frames {
        let want = RgbImage::load_png(&dir.join(&f.file)).unwrap();
        let state = State::from_array(f.state);
        let got = renderer.render(&state);
        assert_eq!((got.width, got.height), (want.width, want.height));
        let mae = mean_abs_error(&got.data, &want.data);
        let (seg_got, seg_want) = (segment(&got), segment(&want));
        let cart = mask_iou(&seg_got, &seg_want, 1);
        let pole = mask_iou(&seg_got, &seg_want, 2);
        eprintln!(
            "{}: mae {mae:.4}/255, cart IoU {cart:.4}, pole IoU {pole:.4}",
            f.file
        );
        worst_mae = worst_mae.max(mae);
        worst_cart = worst_cart.min(cart);
        worst_pole = worst_pole.min(pole);
        // The direct 64x64 render against gymnasium's frame area-resized to 64x64.
        let want64 = pre.to_frame64(&want).unwrap();
        let got64 = small.render(&state);
        worst_small = worst_small.max(mean_abs_error(&got64.data, &want64));
    }
    eprintln!(
        "worst: mae {worst_mae:.4}, cart IoU {worst_cart:.4}, pole IoU {worst_pole:.4}, 64x64 direct mae {worst_small:.4}"
    );
    assert!(worst_mae <= 1.0, "mean abs error {worst_mae} > 1/255");
    assert!(worst_cart >= 0.98, "cart IoU {worst_cart}");
    assert!(worst_pole >= 0.98, "pole IoU {worst_pole}");
    assert!(
        worst_small <= 2.0,
        "direct 64x64 render differs from resized gymnasium by {worst_small}/255"
    );
}
