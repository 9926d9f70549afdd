//! A subscription drained on a thread of its own into a short queue per publisher, so that a
//! publisher on a topic cannot push another's samples out while the node is busy.
//!
//! RustDDS keeps a topic's samples in one cache per participant, capped in samples across all
//! the topic's writers (`qos::IMAGE_CACHE_SAMPLES` for images, 64 by default), and evicts the
//! oldest when a sample arrives over the cap, taken by the reader or not. While the estimator
//! decoded a frame and ran its CNN, a second camera on the topic (a second launch on the domain,
//! a flood) could fill those eight slots, and the estimator's own camera's frame went with
//! them, uncounted. Here a thread that does nothing else takes each sample as it arrives, and
//! each publisher's samples wait in a queue of their own, as deep as the cache was: a publisher
//! overruns only its own queue, and every sample the node does not take is counted. What is
//! left is the thread's own wait for a core: on a machine loaded past its cores, eight samples
//! of another publisher can still arrive before it runs. In lockstep the sim sends a frame again
//! while its command is late, which covers that (docs/ros.md, "One publisher cannot push out
//! another's samples", has the runs).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use anyhow::{Context as _, Result};
use futures::StreamExt;
use ros2_client::{Gid, MessageInfo};
use serde::de::DeserializeOwned;
use tokio::sync::{Notify, oneshot};

use super::middleware::{Received, Subscription};

/// How many publishers get a queue of their own; a sample from one more publisher, while all
/// of these have samples waiting, is dropped and counted (a peer making writers by the hundred
/// gets no more memory than this).
pub const MAX_PUBLISHERS: usize = 16;

/// The per-publisher queues, in arrival order across publishers.
#[derive(Debug)]
pub struct Queues<T> {
    depth: usize,
    queues: Vec<Queue<T>>,
    next_seq: u64,
    overrun: u64,
}

#[derive(Debug)]
struct Queue<T> {
    /// `None`: samples that could not be read, whose publisher is unknown.
    publisher: Option<Gid>,
    items: VecDeque<(u64, T)>,
}

impl<T> Queues<T> {
    /// Queues that keep the newest `depth` samples of each publisher (at least 1).
    pub fn new(depth: usize) -> Self {
        Self {
            depth: depth.max(1),
            queues: Vec::new(),
            next_seq: 0,
            overrun: 0,
        }
    }

    /// Queues a sample of `publisher`; its oldest waiting sample goes (counted) when its queue
    /// is full, and so does this one when every queue is taken by another publisher's waiting
    /// samples.
    pub fn push(&mut self, publisher: Option<Gid>, item: T) {
        let seq = self.next_seq;
        self.next_seq += 1;
        let i = match self.queues.iter().position(|q| q.publisher == publisher) {
            Some(i) => i,
            None => {
                // Publishers with nothing waiting give their place up first.
                self.queues.retain(|q| !q.items.is_empty());
                if self.queues.len() >= MAX_PUBLISHERS {
                    self.overrun += 1;
                    return;
                }
                self.queues.push(Queue {
                    publisher,
                    items: VecDeque::with_capacity(self.depth),
                });
                self.queues.len() - 1
            }
        };
        let queue = &mut self.queues[i];
        if queue.items.len() == self.depth {
            queue.items.pop_front();
            self.overrun += 1;
        }
        queue.items.push_back((seq, item));
    }

    /// The sample that arrived first of those waiting.
    pub fn pop(&mut self) -> Option<T> {
        let oldest = self
            .queues
            .iter_mut()
            .filter_map(|q| q.items.front().map(|(seq, _)| *seq).zip(Some(q)))
            .min_by_key(|(seq, _)| *seq)?;
        oldest.1.items.pop_front().map(|(_, item)| item)
    }

    /// Samples dropped since the last call: the node fell a queue's depth behind a publisher.
    pub fn take_overrun(&mut self) -> u64 {
        std::mem::take(&mut self.overrun)
    }
}

struct Shared<T> {
    queues: Mutex<Queues<Received<T>>>,
    arrived: Notify,
}

impl<T> Shared<T> {
    fn lock(&self) -> std::sync::MutexGuard<'_, Queues<Received<T>>> {
        self.queues.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A subscription's samples, drained by their own thread.
pub struct Inbox<T> {
    shared: Arc<Shared<T>>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl<T: Send + 'static> Inbox<T> {
    /// Drains `subscription` on a thread named after `topic`, each sample made a `T` there by
    /// `into` (cheap: a move into an enum), keeping the newest `depth` of each publisher. The
    /// node keeps its own handle to the subscription (for its match counts and its paced
    /// release after [`Inbox::close`]). Must be called inside a tokio runtime, whose drivers the
    /// thread uses.
    pub fn spawn<M>(
        topic: &str,
        subscription: Arc<Subscription<M>>,
        depth: usize,
        into: fn(M) -> T,
    ) -> Result<Self>
    where
        M: DeserializeOwned + Send + Sync + 'static,
    {
        let shared = Arc::new(Shared {
            queues: Mutex::new(Queues::new(depth)),
            arrived: Notify::new(),
        });
        let (stop, mut stopped) = oneshot::channel::<()>();
        let runtime = tokio::runtime::Handle::current();
        let filler = shared.clone();
        let thread = std::thread::Builder::new()
            .name(format!("inbox {topic}"))
            .spawn(move || {
                runtime.block_on(async {
                    let mut samples = subscription.async_stream();
                    loop {
                            tokio::select! {
                                sample = samples.next() => match sample {
                                    Some(s) => {
                                        let publisher = s.as_ref().ok().map(|(_, info): &(M, MessageInfo)| info.publisher_gid());
                                        filler.lock().push(publisher, s.map(|(m, info)| (into(m), info)));
                                        filler.arrived.notify_one();
                                    }
                                    None => break,
                                },
                                _ = &mut stopped => break,
                            }
                    }
                })
            })
            .context("cannot start an inbox thread")?;
        Ok(Self {
            shared,
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// The next sample, in arrival order across publishers. Cancel-safe: a sample is taken only
    /// when this returns.
    pub async fn next(&self) -> Received<T> {
        loop {
            let arrived = self.shared.arrived.notified();
            if let Some(sample) = self.shared.lock().pop() {
                return sample;
            }
            arrived.await;
        }
    }

    /// Samples dropped unread since the last call (see [`Queues::push`]).
    pub fn take_overrun(&self) -> u64 {
        self.shared.lock().take_overrun()
    }

    /// Stops the thread and waits for it, after which the node's handle to the subscription is
    /// the last one.
    pub async fn close(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        let thread = self.thread.take().expect("closed once");
        let _ = tokio::task::spawn_blocking(move || thread.join()).await;
    }
}

impl<T> Drop for Inbox<T> {
    fn drop(&mut self) {
        // Not closed (an early return): let the thread end by itself.
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gid(n: u8) -> Option<Gid> {
        let mut bytes = [0u8; 16];
        bytes[0] = n;
        Some(Gid::from(bytes))
    }

    #[test]
    fn a_flood_overruns_only_its_own_queue() {
        let mut q = Queues::new(4);
        q.push(gid(1), "ours");
        for i in 0..100 {
            q.push(gid(2), if i < 96 { "old flood" } else { "new flood" });
        }
        assert_eq!(q.take_overrun(), 96);
        assert_eq!(q.pop(), Some("ours"));
        for _ in 0..4 {
            assert_eq!(q.pop(), Some("new flood"));
        }
        assert_eq!(q.pop(), None);
        assert_eq!(q.take_overrun(), 0);
    }

    #[test]
    fn samples_come_out_in_arrival_order_across_publishers() {
        let mut q = Queues::new(8);
        for (i, p) in [1, 2, 1, 3, 2, 1].into_iter().enumerate() {
            q.push(gid(p), i);
        }
        q.push(None, 6);
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        assert_eq!(order, [0, 1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn publishers_beyond_the_limit_are_dropped_while_the_others_wait() {
        let mut q = Queues::new(2);
        for p in 0..MAX_PUBLISHERS as u8 {
            q.push(gid(p), p);
        }
        q.push(gid(200), 200);
        assert_eq!(q.take_overrun(), 1);
        // Once a publisher's queue is empty, a new one takes its place.
        assert_eq!(q.pop(), Some(0));
        q.push(gid(200), 200);
        assert_eq!(q.take_overrun(), 0);
        let rest: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        assert_eq!(rest.len(), MAX_PUBLISHERS);
        assert_eq!(rest.last(), Some(&200));
    }
}
