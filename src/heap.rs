//! The process's heap for training. A training step allocates and frees the same few tensors
//! of 8-20 MB every step (im2col patches, activations, gradients). glibc's defaults give such
//! blocks back to the kernel when freed (mmap above a threshold, and trimming the heap's top),
//! so every step faults them in again, zero-filled: `bench train-step` spent 2.58 s of 5.9 in
//! the kernel, and a step took 125 ms instead of 84 (docs/benchmarks.md). Training keeps its
//! freed memory instead. Nodes do not: their RSS is what a rig budgets for.

/// Keeps freed blocks up to 32 MB in the process, and up to 1 GB free at the heap's top.
/// glibc only (a no-op elsewhere); a parameter set by glibc's own `MALLOC_*_` environment
/// variable is left as the user set it.
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        const MB: libc::c_int = 1 << 20;
        let env = |name: &str| std::env::var_os(name).is_some();
        // SAFETY: mallopt only changes the allocator's tuning parameters; it is called before
        // any training thread starts.
        unsafe {
            if !env("MALLOC_MMAP_THRESHOLD_") {
                libc::mallopt(libc::M_MMAP_THRESHOLD, 32 * MB);
            }
            if !env("MALLOC_TRIM_THRESHOLD_") {
                libc::mallopt(libc::M_TRIM_THRESHOLD, 1024 * MB);
            }
            if !env("MALLOC_TOP_PAD_") {
                libc::mallopt(libc::M_TOP_PAD, 256 * MB);
            }
        }
    }
}
