//! The process's heap. A training step allocates and frees the same few tensors of 8-20 MB
//! every step (im2col patches, activations, gradients). glibc's defaults give such blocks back
//! to the kernel when freed (mmap above a threshold, and trimming the heap's top), so every step
//! faults them in again, zero-filled: `bench train-step` spent 2.58 s of 5.9 in the kernel, and
//! a step took 125 ms instead of 84 (docs/benchmarks.md). Training keeps its freed memory.
//! The nodes do the same on a small scale, for a frame's few buffers (up to 8 MB each): over
//! Zenoh, whose publisher encodes each 720 kB frame into fresh buffers, publishing one took
//! 0.98-1.14 ms instead of 2.62-2.78 ms, for 2-3 MB more RSS (docs/benchmarks.md). Their RSS
//! is what a rig budgets for, so no more than that.

const MB: i32 = 1 << 20;

/// For training: keeps freed blocks up to 32 MB in the process, and up to 1 GB free at the
/// heap's top.
pub fn keep_freed_memory() {
    tune(32 * MB, 1024 * MB, Some(256 * MB));
}

/// For the nodes: keeps freed blocks up to 8 MB (a frame's buffers), and up to 32 MB free at
/// the heap's top.
pub fn keep_frame_buffers() {
    tune(8 * MB, 32 * MB, None);
}

/// glibc only (a no-op elsewhere); a parameter set by glibc's own `MALLOC_*_` environment
/// variable is left as the user set it. Call it before any worker thread starts.
fn tune(mmap_threshold: i32, trim_threshold: i32, top_pad: Option<i32>) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        let env = |name: &str| std::env::var_os(name).is_some();
        // SAFETY: mallopt only changes the allocator's tuning parameters.
        unsafe {
            if !env("MALLOC_MMAP_THRESHOLD_") {
                libc::mallopt(libc::M_MMAP_THRESHOLD, mmap_threshold);
            }
            if !env("MALLOC_TRIM_THRESHOLD_") {
                libc::mallopt(libc::M_TRIM_THRESHOLD, trim_threshold);
            }
            if let Some(pad) = top_pad
                && !env("MALLOC_TOP_PAD_")
            {
                libc::mallopt(libc::M_TOP_PAD, pad);
            }
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = (mmap_threshold, trim_threshold, top_pad);
}
