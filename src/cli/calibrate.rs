//! `cartpole calibrate`: the track's centre and scale in a camera's image, from a recording
//! with measured states (a bag: images, and `CartPoleState`s of the same instants), or without
//! states the roll, row and scale from the frames alone.

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::perception::calibration::{self, Calibration, cart_centre};
use crate::ros::bag::{BagMessage, read_messages};
use crate::ros::bag_estimate::pick;
use crate::ros::msgs::CartPoleState;
use crate::ros::types::RosType;
use crate::vision::RgbImage;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The recording (`.mcap` or rosbag2 directory).
    #[arg(long)]
    pub bag: PathBuf,
    /// Its measured states (`cartpole_msgs/CartPoleState`, e.g. from encoders). Without:
    /// the roll, the track's row and the scale are read from the frames alone (the track line's
    /// tilt, the cart's width), and x = 0 where at least three episode starts agree (CartPole
    /// resets the cart within 0.05 m of the middle), else at the image's centre.
    #[arg(long)]
    pub state_topic: Option<String>,
    /// Its images (raw or compressed); default: its only image topic.
    #[arg(long)]
    pub image_topic: Option<String>,
    /// Use the first this many seconds of frames.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// A state pairs with the frame of the same stamp, or the nearest within this (ms).
    #[arg(long, default_value_t = 15.0)]
    pub max_stamp_gap_ms: f64,
    /// The camera file to write the `[calibration]` into (created if absent, else kept and
    /// updated).
    #[arg(long)]
    pub camera: PathBuf,
}

pub fn run(args: &CalibrateArgs) -> Result<()> {
    let all = read_messages(&args.bag, &[])?;
    let image_topic = pick(
        &crate::ros::bag::topic_schemas(&args.bag)?,
        &args.image_topic,
        &[RosType::Image, RosType::CompressedImage],
        "image_raw",
        "image",
    )?;
    let Some(state_topic) = &args.state_topic else {
        return from_frames(args, &all, &image_topic);
    };
    let mut states: Vec<(i64, CartPoleState)> = all
        .iter()
        .filter(|m| m.topic == *state_topic)
        .map(|m| {
            m.decode::<CartPoleState>()
                .map(|s| (s.header.stamp.as_nanos(), s))
        })
        .collect::<Result<_>>()?;
    states.sort_by_key(|s| s.0);
    if states.is_empty() {
        bail!("no states on {} in {}", state_topic, args.bag.display());
    }
    let gap = (args.max_stamp_gap_ms * 1e6) as i64;
    let (frames, _) = first_frames(args, &all, &image_topic)?;
    let (mut samples, mut unmatched, mut no_cart) = (Vec::new(), 0, 0);
    for (stamp, img) in &frames {
        let stamp = *stamp;
        let i = states.partition_point(|s| s.0 < stamp);
        let nearest = [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| states.get(j))
            .min_by_key(|s| (s.0 - stamp).abs())
            .filter(|s| (s.0 - stamp).abs() <= gap);
        let Some((_, state)) = nearest else {
            unmatched += 1;
            continue;
        };
        match cart_centre(img) {
            Some(c) => samples.push((state.x, c)),
            None => no_cart += 1,
        }
    }
    let (w, h) = image_size(&frames, &image_topic)?;
    let Some(cal): Option<Calibration> = Calibration::from_samples(&samples, w, h) else {
        bail!(
            "{} frames with a cart and a measured state: not enough spread along the track",
            samples.len()
        );
    };
    calibration::save(&args.camera, &cal)?;
    let t = cal.track;
    println!(
        "{} frames ({} without a measured state within {} ms, {} without a visible cart) of {w}x{h} from {}:\n\
         track centre at column {:.2}, {:.2} px per metre, cart row {:.2}, roll {:.2} deg{}; residual {:.2} px\n{}",
        t.frames,
        unmatched,
        args.max_stamp_gap_ms,
        no_cart,
        image_topic,
        t.centre_px,
        t.px_per_m,
        t.cart_row_px,
        t.roll_deg,
        if t.roll_measured {
            String::new()
        } else {
            format!(
                " (not measured: the cart moved over {:.0} px of the image, a roll needs {:.0}; taken as level)",
                t.span_px,
                calibration::MIN_ROLL_SPAN * w as f64
            )
        },
        t.residual_px,
        written(&cal, args)
    );
    Ok(())
}

/// The report's last line: the window, and where it went.
fn written(cal: &Calibration, args: &CalibrateArgs) -> String {
    let w = cal.window;
    format!(
        "window {:.1},{:.1} {:.1}x{:.1} rolled {:.2} deg written to {}",
        w.x,
        w.y,
        w.width,
        w.height,
        w.roll_deg,
        args.camera.display()
    )
}

/// The frames' common size.
fn image_size(frames: &[(i64, RgbImage)], image_topic: &str) -> Result<(usize, usize)> {
    let Some((w, h)) = frames.first().map(|(_, f)| (f.width, f.height)) else {
        bail!("no images on {image_topic}")
    };
    if frames.iter().any(|(_, f)| (f.width, f.height) != (w, h)) {
        bail!("the image size changes within the recording");
    }
    Ok((w, h))
}

/// The first `--seconds` of frames of `image_topic` with their stamps (ns), undecodable ones
/// skipped, and how many were.
fn first_frames(
    args: &CalibrateArgs,
    all: &[BagMessage],
    image_topic: &str,
) -> Result<(Vec<(i64, RgbImage)>, usize)> {
    let (mut frames, mut first, mut broken) = (Vec::new(), None, 0);
    for m in all.iter().filter(|m| m.topic == image_topic) {
        let (stamp, img) = m.image()?;
        let stamp = stamp.as_nanos();
        let t0 = *first.get_or_insert(stamp);
        if (stamp - t0) as f64 * 1e-9 > args.seconds {
            break;
        }
        match img {
            Ok(img) => frames.push((stamp, img)),
            Err(_) => broken += 1,
        }
    }
    Ok((frames, broken))
}

/// Without measured states: [`Calibration::from_frames`].
fn from_frames(args: &CalibrateArgs, all: &[BagMessage], image_topic: &str) -> Result<()> {
    let (frames, broken) = first_frames(args, all, image_topic)?;
    let (w, h) = image_size(&frames, image_topic)?;
    let images: Vec<RgbImage> = frames.into_iter().map(|(_, f)| f).collect();
    let Some(cal) = Calibration::from_frames(&images) else {
        bail!(
            "none of {} frames shows both the track line and the whole cart",
            images.len()
        );
    };
    calibration::save(&args.camera, &cal)?;
    let t = cal.track;
    println!(
        "{} of {} frames ({broken} undecodable) of {w}x{h} from {image_topic}, without states:\n\
         roll {:.2} deg, cart row {:.2}, {:.2} px per metre, x = 0 at column {:.2} ({}); the track line's row varies by {:.2} px (median)\n{}",
        t.frames,
        images.len(),
        t.roll_deg,
        t.cart_row_px,
        t.px_per_m,
        t.centre_px,
        match t.home_starts {
            0 => "the image's centre: no three episode starts agreed on a home off it".to_string(),
            n => format!("where {n} episode starts agree"),
        },
        t.residual_px,
        written(&cal, args)
    );
    Ok(())
}
