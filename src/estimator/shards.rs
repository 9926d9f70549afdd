//! Data parallelism for a training step: the batch split into shards, each on its own thread
//! with a one-thread rayon pool and its own copy of the parameters, the shards' gradients
//! summed. The copy matters: burn's autodiff puts every tensor that descends from the same
//! leaves into one graph behind one lock (burn-autodiff `runtime/graph.rs`), so shards sharing
//! the model's parameters take turns (`bench train-step`, separate runs: 83.5 -> 69.5 ms in two
//! shards sharing the model, 67.0 -> 54.5 ms with a copy each; docs/benchmarks.md).

use anyhow::Result;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::GradientsParams;
use burn::prelude::*;

use super::batch::Batch;
use super::model::Estimator;

/// One single-threaded pool per shard, built once for the run.
pub struct ShardPools(Vec<rayon::ThreadPool>);

impl ShardPools {
    pub fn new(shards: usize) -> Result<Self> {
        anyhow::ensure!(shards > 0, "shards must be positive");
        Ok(Self(
            (0..shards)
                .map(|_| rayon::ThreadPoolBuilder::new().num_threads(1).build())
                .collect::<Result<_, _>>()?,
        ))
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// `batch` cut into `k` consecutive shards of equal size (`k` must divide the batch).
pub fn split(batch: &Batch, k: usize) -> Vec<Batch> {
    let b = batch.frames.dims()[0];
    assert!(k > 0 && b.is_multiple_of(k), "{k} shards of a batch of {b}");
    (0..k)
        .map(|i| {
            let (at, len) = (i * (b / k), b / k);
            Batch {
                frames: batch.frames.clone().narrow(0, at, len),
                actions: batch.actions.clone().narrow(0, at, len),
                targets: batch.targets.clone().narrow(0, at, len),
                weights: batch.weights.clone().map(|w| w.narrow(0, at, len)),
            }
        })
        .collect()
}

/// The batch's masked mean squared error as a sum of per-shard terms: shard `s`'s squared
/// errors over the whole batch's count (its weight sum, or its element count), so that the
/// terms, and their gradients, add up to `batch::masked_mse` of the whole batch.
pub fn shard_loss(pred: Tensor<2>, shard: &Batch, batch_count: f32) -> Tensor<1> {
    let sq = (pred - shard.targets.clone()).powi_scalar(2);
    match &shard.weights {
        None => sq.sum() / batch_count,
        Some(w) => (sq * w.clone()).sum() / batch_count,
    }
}

/// What `shard_loss` divides by: the batch's weight sum, or its element count.
pub fn batch_count(batch: &Batch) -> f32 {
    match &batch.weights {
        None => batch.targets.dims().iter().product::<usize>() as f32,
        Some(w) => w.clone().sum().into_scalar::<f32>(),
    }
}

/// The gradients of `loss_of` summed over the shards, and the summed loss. Each shard runs on
/// its pool with its own fork of `model`'s parameters (same parameter ids, separate graphs).
pub fn sharded_grads<S: Sync>(
    model: &Estimator,
    shards: &[S],
    pools: &ShardPools,
    device: &Device,
    loss_of: impl Fn(&Estimator, &S) -> Tensor<1> + Sync,
) -> (GradientsParams, f32) {
    assert_eq!(shards.len(), pools.len(), "one pool per shard");
    let loss_of = &loss_of;
    let parts: Vec<(GradientsParams, f32)> = std::thread::scope(|s| {
        let handles: Vec<_> = shards
            .iter()
            .zip(&pools.0)
            .map(|(shard, pool)| {
                let m = model.clone().fork(device);
                s.spawn(move || {
                    pool.install(|| {
                        let loss = loss_of(&m, shard);
                        let value = loss.clone().into_scalar::<f32>();
                        (GradientsParams::from_grads(loss.backward(), &m), value)
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("a shard panicked"))
            .collect()
    });
    let loss = parts.iter().map(|(_, v)| v).sum();
    (
        sum_grads(model, parts.into_iter().map(|(g, _)| g).collect()),
        loss,
    )
}

/// The shards' gradients summed, parameter by parameter.
fn sum_grads<M: Module>(model: &M, mut parts: Vec<GradientsParams>) -> GradientsParams {
    struct Sum<'a> {
        parts: &'a mut [GradientsParams],
        out: GradientsParams,
    }
    impl ModuleVisitor for Sum<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let sum = self
                .parts
                .iter_mut()
                .filter_map(|g| g.remove::<D>(param.id))
                .reduce(|a, b| a + b);
            if let Some(sum) = sum {
                self.out.register(param.id, sum);
            }
        }
    }
    let mut v = Sum {
        parts: &mut parts,
        out: GradientsParams::new(),
    };
    model.visit(&mut v);
    v.out
}

/// For tests: asserts every parameter of `model` has a gradient in both sets, within
/// `tolerance` of that parameter's largest; returns how many parameters were compared.
#[cfg(test)]
pub(crate) fn assert_same_gradients<M: Module>(
    model: &M,
    want: &GradientsParams,
    got: &GradientsParams,
    tolerance: f32,
) -> usize {
    struct Compare<'a>(&'a GradientsParams, &'a GradientsParams, f32, usize);
    impl ModuleVisitor for Compare<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let get = |g: &GradientsParams| -> Vec<f32> {
                g.get::<D>(p.id)
                    .unwrap_or_else(|| panic!("no gradient for {:?}", p.id))
                    .into_data()
                    .try_to_vec::<f32>()
                    .expect("f32 gradients")
            };
            let (a, b) = (get(self.0), get(self.1));
            assert_eq!(a.len(), b.len(), "parameter {:?}", p.id);
            let scale = a.iter().fold(1e-7f32, |m, v| m.max(v.abs()));
            let worst = a
                .iter()
                .zip(&b)
                .fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            assert!(
                worst <= self.2 * scale,
                "parameter {:?} {:?}: {worst} of {scale}",
                p.id,
                p.val().dims()
            );
            self.3 += 1;
        }
    }
    let mut c = Compare(want, got, tolerance, 0);
    model.visit(&mut c);
    c.3
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimator::batch::masked_mse;
    use crate::estimator::model::EstimatorConfig;
    use burn::tensor::Distribution;

    /// Every parameter's gradient, and the loss, from two shards equal the whole batch's (the
    /// same training per window, up to float rounding), with and without masked targets.
    #[test]
    fn two_shards_give_the_whole_batchs_loss_and_gradients() {
        let dev = Device::flex().autodiff();
        dev.seed(3);
        let model = EstimatorConfig::new().init(&dev);
        let mask = Tensor::<2>::from_data(
            TensorData::new(
                [[1.0f32; 4], [0.0, 0.0, 1.0, 1.0], [1.0; 4], [1.0; 4]].concat(),
                [4, 4],
            ),
            &dev,
        );
        for weights in [None, Some(mask)] {
            let batch = Batch {
                frames: Tensor::random([4, 4, 3, 64, 64], Distribution::Default, &dev),
                actions: Tensor::random([4, 4], Distribution::Default, &dev),
                targets: Tensor::random([4, 4], Distribution::Default, &dev),
                weights,
            };
            let pred = model.forward(batch.frames.clone(), batch.actions.clone());
            let whole = masked_mse(pred, batch.targets.clone(), batch.weights.clone());
            let whole_value = whole.clone().into_scalar::<f32>();
            let full = GradientsParams::from_grads(whole.backward(), &model);
            let count = batch_count(&batch);
            let (sharded, value) = sharded_grads(
                &model,
                &split(&batch, 2),
                &ShardPools::new(2).unwrap(),
                &dev,
                |m, s| shard_loss(m.forward(s.frames.clone(), s.actions.clone()), s, count),
            );
            assert!(
                (value - whole_value).abs() <= 1e-5 * whole_value,
                "{value} vs {whole_value}"
            );
            let compared = assert_same_gradients(&model, &full, &sharded, 1e-4);
            assert!(compared >= 10, "only {compared} parameters compared");
        }
    }
}
