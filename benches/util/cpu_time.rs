//! Thread CPU time for the benches' summaries, shared by `benches/raster.rs` and
//! `benches/boost.rs` (included with `#[path]`; not a bench target of its own).

/// CPU time consumed by this thread so far, in ns (`clock_gettime(CLOCK_THREAD_CPUTIME_ID)`).
/// On a shared machine wall time includes waiting for a core; thread CPU time does not.
#[cfg(all(target_os = "linux", target_pointer_width = "64"))]
pub fn thread_cpu_ns() -> Option<u64> {
    #[repr(C)]
    struct Timespec {
        tv_sec: i64,
        tv_nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
    }
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: glibc/musl `clock_gettime` with a valid clock id and a pointer to a properly laid
    // out `struct timespec` (two 64-bit fields on 64-bit Linux) that lives for the call.
    let rc = unsafe { clock_gettime(CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
}

#[cfg(not(all(target_os = "linux", target_pointer_width = "64")))]
pub fn thread_cpu_ns() -> Option<u64> {
    None
}
