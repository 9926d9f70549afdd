//! `cartpole calibrate`: the track's centre and scale in a camera's image, from a recording
//! with measured states (a bag: images, and `CartPoleState`s of the same instants).

use std::path::PathBuf;

use anyhow::{Result, bail};
use clap::Args;

use crate::perception::calibration::{self, Calibration, cart_centre};
use crate::ros::bag::read_messages;
use crate::ros::bag_estimate::pick;
use crate::ros::msgs::CartPoleState;
use crate::ros::types::RosType;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// The recording (`.mcap` or rosbag2 directory).
    #[arg(long)]
    pub bag: PathBuf,
    /// Its measured states (`cartpole_msgs/CartPoleState`, e.g. from encoders).
    #[arg(long)]
    pub state_topic: String,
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
    let mut states: Vec<(i64, CartPoleState)> = all
        .iter()
        .filter(|m| m.topic == args.state_topic)
        .map(|m| {
            m.decode::<CartPoleState>()
                .map(|s| (s.header.stamp.as_nanos(), s))
        })
        .collect::<Result<_>>()?;
    states.sort_by_key(|s| s.0);
    if states.is_empty() {
        bail!(
            "no states on {} in {}",
            args.state_topic,
            args.bag.display()
        );
    }
    let gap = (args.max_stamp_gap_ms * 1e6) as i64;
    let (mut samples, mut size, mut first, mut unmatched, mut no_cart) =
        (Vec::new(), None, None, 0, 0);
    for m in all.iter().filter(|m| m.topic == image_topic) {
        let (stamp, img) = m.image()?;
        let stamp = stamp.as_nanos();
        let t0 = *first.get_or_insert(stamp);
        if (stamp - t0) as f64 * 1e-9 > args.seconds {
            break;
        }
        let Ok(img) = img else { continue };
        if *size.get_or_insert((img.width, img.height)) != (img.width, img.height) {
            bail!("the image size changes within the recording");
        }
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
        match cart_centre(&img) {
            Some(c) => samples.push((state.x, c)),
            None => no_cart += 1,
        }
    }
    let Some((w, h)) = size else {
        bail!("no images on {image_topic}")
    };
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
         track centre at column {:.2}, {:.2} px per metre, cart row {:.2}, roll {:.2} deg{}; residual {:.2} px\n\
         window {:.1},{:.1} {:.1}x{:.1} rolled {:.2} deg written to {}",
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
        cal.window.x,
        cal.window.y,
        cal.window.width,
        cal.window.height,
        cal.window.roll_deg,
        args.camera.display()
    );
    Ok(())
}
