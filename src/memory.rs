//! How the process hands memory back: kept for reuse instead of returned to the system.
//!
//! A step allocates and frees the same large arrays again and again: a tree build of 10⁶
//! particles about 0.3 GB (Morton keys, sorted slots, nodes and moments), a gravity evaluation
//! its walk records and result buffer. glibc's allocator serves blocks above its mapping
//! threshold (at most 32 MB) with fresh mappings and unmaps them when freed, and trims the
//! heap's free top, so each of those arrays comes back as new pages that the kernel faults in
//! and zeroes one by one: at 10⁶ about 8×10⁴ page faults per build and evaluation, at 10⁵ (arrays
//! below the threshold, recycled from the heap) about 2×10³. Told to map nothing and trim
//! nothing, glibc recycles all of them, much as GADGET-4 serves its arrays from one block
//! allocated at start-up. Measured at 10⁶ (`examples/gravity_scaling.rs`, alternated): a third of
//! the page faults, tree builds of 0.6× the time; the walks and sums gained in f64 and not
//! beyond the noise in mixed precision (`validation/hot_loops/README.md`).
//!
//! The cost: the process keeps its peak heap until it exits, and the peak is higher (723 MB
//! against 603 MB there). It must be chosen before the threads start allocating, so the
//! command line calls [`retain_freed_memory`] first; other allocators and platforms are left
//! as they are.

/// Tells glibc's allocator to serve every block from its heaps and never to return freed memory
/// to the system (`mallopt(M_MMAP_MAX, 0)`, `mallopt(M_TRIM_THRESHOLD, i32::MAX)`). Returns
/// whether both settings were taken (`false` on other platforms, where nothing changes).
pub fn retain_freed_memory() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: mallopt only changes the allocator's parameters (under its own lock); it
        // touches no memory of ours.
        unsafe { libc::mallopt(libc::M_MMAP_MAX, 0) == 1 && libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX) == 1 }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}
