//! Weights of 2 MB or more in memory of their own, on 2 MB pages where the kernel gives them.
//!
//! Why: the first dense layer's 4 MB of weights are read ~460 rows at a time, scattered, once a
//! frame, and between two frames at 30 Hz the other processes push them out of the caches and
//! out of the TLB. On 4 kB pages a frame's rows lay on ~370 pages, each a page walk before its
//! first line arrives; on two 2 MB pages they lie on two. Linux gives anonymous memory huge
//! pages in its default `madvise` mode only where asked (`MADV_HUGEPAGE`) and only for 2 MB
//! blocks aligned to 2 MB, so such a buffer is allocated aligned, its size rounded up to whole
//! blocks (a 4 MB layer takes exactly two), and advised before its first write. Elsewhere, or
//! when the kernel has no huge page at hand, the same buffer stays on ordinary pages.
//!
//! It comes from the heap: an idle estimator node was 1.4-4.4 MB larger with it than with the
//! plain `Vec`, and 6 MB larger when it was a mapping of its own (`mmap`) instead.

use std::alloc::Layout;
use std::ops::{Deref, DerefMut};
use std::ptr::NonNull;

/// Huge page size on x86-64 and most aarch64 kernels.
const HUGE_PAGE: usize = 2 << 20;

/// Buffers below this stay on the ordinary heap: rounded up to a huge page each, the small
/// layers would take 2 MB of memory apiece.
const HUGE_FROM: usize = HUGE_PAGE;

/// A fixed-length `[f32]`, on huge pages when it is at least [`HUGE_FROM`] bytes.
pub struct HugePageBuf {
    ptr: NonNull<f32>,
    len: usize,
}

// SAFETY: the buffer owns its memory, as a `Vec<f32>` does.
unsafe impl Send for HugePageBuf {}
// SAFETY: shared access gives out `&[f32]` only.
unsafe impl Sync for HugePageBuf {}

impl HugePageBuf {
    /// A buffer holding a copy of `data`.
    pub fn copy_of(data: &[f32]) -> Self {
        Self::from_rows(data.len(), [data])
    }

    /// A buffer of `len` values, `rows` one after the other (they must add up to `len`):
    /// a layer's rows in a new order go straight into place, without a copy in between.
    pub fn from_rows<'a>(len: usize, rows: impl IntoIterator<Item = &'a [f32]>) -> Self {
        let Some(layout) = Self::layout(len) else {
            return Self {
                ptr: NonNull::dangling(),
                len: 0,
            };
        };
        let bytes = allocate(layout);
        // Owned from here: a panic below frees the allocation (nothing reads it before then).
        let buf = Self {
            ptr: bytes.cast::<f32>(),
            len,
        };
        let mut filled = 0;
        for row in rows {
            assert!(
                filled + row.len() <= len,
                "rows past the buffer's {len} values"
            );
            // SAFETY: in bounds (asserted); `row` is not ours, so it cannot overlap.
            unsafe {
                std::ptr::copy_nonoverlapping(row.as_ptr(), buf.ptr.as_ptr().add(filled), row.len())
            };
            filled += row.len();
        }
        assert_eq!(filled, len, "rows short of the buffer's values");
        if layout.align() == HUGE_PAGE {
            collapse_into_huge_pages(bytes, layout.size());
        }
        buf
    }

    /// The allocation for `len` values (`None` for none): whole aligned huge pages from
    /// [`HUGE_FROM`] bytes on, else the values' own size.
    fn layout(len: usize) -> Option<Layout> {
        let bytes = len.checked_mul(size_of::<f32>()).expect("buffer size");
        let layout = match bytes {
            0 => return None,
            b if b >= HUGE_FROM => {
                Layout::from_size_align(b.next_multiple_of(HUGE_PAGE), HUGE_PAGE)
            }
            b => Layout::from_size_align(b, align_of::<f32>()),
        };
        Some(layout.expect("buffer layout"))
    }
}

/// Memory for `layout`, advised for huge pages when its alignment is a huge page's.
fn allocate(layout: Layout) -> NonNull<u8> {
    // SAFETY: `layout` has a non-zero size.
    let raw = unsafe { std::alloc::alloc(layout) };
    let bytes = NonNull::new(raw).unwrap_or_else(|| std::alloc::handle_alloc_error(layout));
    if layout.align() == HUGE_PAGE {
        advise_huge_pages(bytes, layout.size());
    }
    bytes
}

/// Asks the kernel for huge pages under `size` bytes at `start` (both multiples of 2 MB). A
/// hint: a kernel without transparent huge pages refuses it and the pages stay small, and so
/// do pages the heap had touched before, until the kernel's background collapsing
/// (`khugepaged`) gets to them.
fn advise_huge_pages(start: NonNull<u8>, size: usize) {
    #[cfg(target_os = "linux")]
    // SAFETY: the range is one allocation of ours; the advice changes no contents.
    unsafe {
        libc::madvise(start.as_ptr().cast(), size, libc::MADV_HUGEPAGE);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (start, size);
}

/// Has the kernel move `size` bytes at `start` onto huge pages now (`MADV_COLLAPSE`, Linux 6.1
/// on), for pages the heap had touched before [`advise_huge_pages`]: those would otherwise wait
/// for `khugepaged`, and in a test process full of freed memory they did. Fresh pages that
/// were faulted in as huge pages stay as they are. An older kernel refuses it, and such pages
/// stay small.
fn collapse_into_huge_pages(start: NonNull<u8>, size: usize) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: the range is one allocation of ours; collapsing keeps its contents.
    unsafe {
        libc::madvise(start.as_ptr().cast(), size, libc::MADV_COLLAPSE);
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = (start, size);
}

impl Drop for HugePageBuf {
    fn drop(&mut self) {
        if let Some(layout) = Self::layout(self.len) {
            // SAFETY: allocated in `from_rows` with this same layout, and dropped once.
            unsafe { std::alloc::dealloc(self.ptr.as_ptr().cast(), layout) };
        }
    }
}

impl Deref for HugePageBuf {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        // SAFETY: `len` initialised values (or a dangling pointer with none).
        unsafe { std::slice::from_raw_parts(self.ptr.as_ptr(), self.len) }
    }
}

impl DerefMut for HugePageBuf {
    fn deref_mut(&mut self) -> &mut [f32] {
        // SAFETY: as in `deref`, and `&mut self` makes the access unique.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.as_ptr(), self.len) }
    }
}

impl Clone for HugePageBuf {
    fn clone(&self) -> Self {
        Self::copy_of(self)
    }
}

impl std::fmt::Debug for HugePageBuf {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HugePageBuf({} values)", self.len)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Small, large and empty buffers keep their values through copies and writes; large ones
    /// start on a 2 MB boundary.
    #[test]
    fn buffers_hold_their_values_at_every_size() {
        for len in [
            0,
            1,
            1000,
            HUGE_FROM / 4 - 1,
            HUGE_FROM / 4,
            1 << 20,
            (1 << 20) + 3,
        ] {
            let values: Vec<f32> = (0..len).map(|i| i as f32 * 0.5).collect();
            let mut buf = HugePageBuf::copy_of(&values);
            assert_eq!(&buf[..], &values[..], "len {len}");
            if len * 4 >= HUGE_FROM {
                assert_eq!(buf.as_ptr() as usize % HUGE_PAGE, 0, "len {len}");
            }
            let copy = buf.clone();
            buf.iter_mut().for_each(|v| *v += 1.0);
            assert_eq!(&copy[..], &values[..], "len {len}: the copy is its own");
            assert!(buf.iter().zip(&values).all(|(a, b)| *a == b + 1.0));
        }
    }

    /// Rows go in in the order given, and rows that do not fill the buffer are refused.
    #[test]
    fn rows_are_laid_out_in_the_order_given() {
        let rows = [[1.0f32, 2.0], [3.0, 4.0], [5.0, 6.0]];
        let buf = HugePageBuf::from_rows(6, [2, 0, 1].map(|r| &rows[r][..]));
        assert_eq!(&buf[..], &[5.0, 6.0, 1.0, 2.0, 3.0, 4.0]);
        let short = std::panic::catch_unwind(|| HugePageBuf::from_rows(6, [&rows[0][..]]));
        assert!(short.is_err(), "two values for six were taken");
    }

    /// Where the kernel has transparent huge pages on request, a 4 MB buffer gets them: two
    /// 2 MB pages, counted in `/proc/self/smaps` against its address. The test process has
    /// freed memory of earlier tests at hand, so this also covers pages the heap had touched.
    #[cfg(target_os = "linux")]
    #[test]
    fn a_large_buffer_lies_on_huge_pages_where_the_kernel_gives_them() {
        let mode = std::fs::read_to_string("/sys/kernel/mm/transparent_hugepage/enabled")
            .unwrap_or_default();
        if !(mode.contains("[madvise]") || mode.contains("[always]")) {
            eprintln!("transparent huge pages are off here ({mode:?}): nothing to check");
            return;
        }
        let buf = HugePageBuf::copy_of(&vec![1.0f32; 1 << 20]);
        let start = buf.as_ptr() as usize;
        let smaps = std::fs::read_to_string("/proc/self/smaps").expect("smaps");
        let huge_kb = huge_kb_of_mapping_at(&smaps, start).expect("the buffer's mapping");
        assert!(
            huge_kb >= 4096,
            "{huge_kb} kB of huge pages in the buffer's mapping, want its 4096"
        );
    }

    /// `AnonHugePages` of the mapping in `smaps` that holds `address`.
    fn huge_kb_of_mapping_at(smaps: &str, address: usize) -> Option<u64> {
        let mut inside = false;
        for line in smaps.lines() {
            if let Some((range, _)) = line.split_once(' ')
                && let Some((a, b)) = range.split_once('-')
                && let (Ok(a), Ok(b)) = (usize::from_str_radix(a, 16), usize::from_str_radix(b, 16))
            {
                inside = (a..b).contains(&address);
            } else if inside && let Some(kb) = line.strip_prefix("AnonHugePages:") {
                return kb.trim().trim_end_matches("kB").trim().parse().ok();
            }
        }
        None
    }
}
