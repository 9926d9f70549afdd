//! `cartpole bench codec`: what compressed camera frames cost: encode and decode time per
//! 600x400 frame and bytes per frame, for JPEG at three qualities and PNG, against raw rgb8.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use serde::Serialize;

use crate::sim::{Renderer, State};
use crate::vision::{Codec, decode_compressed, encode_compressed};

#[derive(clap::Args, Debug)]
pub struct BenchCodecArgs {
    /// Frames per codec.
    #[arg(long, default_value_t = 300)]
    pub frames: usize,
    #[arg(long, default_value_t = 600)]
    pub width: usize,
    #[arg(long, default_value_t = 400)]
    pub height: usize,
    /// Also write the table as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Serialize)]
struct Row {
    codec: String,
    bytes_per_frame: f64,
    encode_ms: f64,
    decode_ms: f64,
    /// Megabytes per minute of frames at 30 Hz.
    mb_per_minute_at_30hz: f64,
}

pub fn run(args: &BenchCodecArgs) -> Result<()> {
    let mut renderer = Renderer::new(args.width, args.height)?;
    let frames: Vec<Vec<u8>> = (0..args.frames)
        .map(|i| {
            let t = i as f64 / args.frames as f64;
            renderer
                .render(&State::new(-2.0 + 4.0 * t, 0.0, 0.2 * (6.0 * t).sin(), 0.0))
                .data
        })
        .collect();
    let (w, h) = (args.width as u32, args.height as u32);
    let raw_bytes = (args.width * args.height * 3) as f64;
    let mut rows = vec![Row {
        codec: "raw rgb8".into(),
        bytes_per_frame: raw_bytes,
        encode_ms: 0.0,
        decode_ms: 0.0,
        mb_per_minute_at_30hz: raw_bytes * 30.0 * 60.0 / 1e6,
    }];
    for (codec, quality) in [
        (Codec::Jpeg, 90),
        (Codec::Jpeg, 75),
        (Codec::Jpeg, 50),
        (Codec::Png, 0),
    ] {
        let t0 = Instant::now();
        let encoded: Vec<Vec<u8>> = frames
            .iter()
            .map(|f| encode_compressed(codec, quality, w, h, f))
            .collect::<Result<_, _>>()?;
        let encode_ms = t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64;
        let format = codec.format_string();
        let t0 = Instant::now();
        for e in &encoded {
            std::hint::black_box(decode_compressed(format, e)?);
        }
        let decode_ms = t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64;
        let bytes = encoded.iter().map(Vec::len).sum::<usize>() as f64 / encoded.len() as f64;
        rows.push(Row {
            codec: match codec {
                Codec::Jpeg => format!("jpeg q{quality}"),
                Codec::Png => "png".into(),
            },
            bytes_per_frame: bytes,
            encode_ms,
            decode_ms,
            mb_per_minute_at_30hz: bytes * 30.0 * 60.0 / 1e6,
        });
    }
    println!(
        "{} frames of {}x{} per codec (one thread)\n{:<10} {:>14} {:>11} {:>11} {:>18}",
        args.frames,
        args.width,
        args.height,
        "codec",
        "bytes/frame",
        "encode ms",
        "decode ms",
        "MB/min at 30 Hz"
    );
    for r in &rows {
        println!(
            "{:<10} {:>14.0} {:>11.2} {:>11.2} {:>18.1}",
            r.codec, r.bytes_per_frame, r.encode_ms, r.decode_ms, r.mb_per_minute_at_30hz
        );
    }
    if let Some(path) = &args.json {
        crate::atomic_file::write(path, serde_json::to_string_pretty(&rows)? + "\n")?;
    }
    Ok(())
}
