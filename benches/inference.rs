//! Streaming estimator latency per frame (CNN on the newest frame + 4 GRU steps + head) and the
//! greedy policy's cost, one frame at a time on the calling thread.

use burn::prelude::Device;
use cartpole::control::qnet::QNetConfig;
use cartpole::estimator::model::EstimatorConfig;
use cartpole::estimator::stream::StreamingEstimator;
use cartpole::sim::camera::{FrameMaker, RenderPath};
use cartpole::sim::{Action, State};
use cartpole::vision::FRAME_BYTES;
use criterion::{Criterion, criterion_group, criterion_main};

fn streaming(c: &mut Criterion) {
    let device = Device::flex();
    let model = match cartpole::estimator::model_dir::load_estimator(
        &cartpole::model_io::Shipped::Estimator.dir(),
        &device,
    ) {
        Ok(m) => m,
        Err(_) => EstimatorConfig::new().init(&device),
    };
    let mut est = StreamingEstimator::new(&model);
    let mut maker = FrameMaker::new(RenderPath::Direct64);
    let mut frame = [0u8; FRAME_BYTES];
    maker.make_into(&State::new(0.1, 0.0, 0.02, 0.0), &mut frame);
    for _ in 0..4 {
        est.push(&frame, Action::PushLeft);
    }
    c.bench_function("estimator push (per frame)", |b| {
        b.iter(|| est.push(std::hint::black_box(&frame), Action::PushRight))
    });
    let policy = QNetConfig::new().init(&Device::flex()).to_host();
    c.bench_function("greedy policy (host MLP)", |b| {
        b.iter(|| policy.greedy(std::hint::black_box(&[0.1, 0.2, 0.01, -0.3])))
    });
}

criterion_group!(benches, streaming);
criterion_main!(benches);
