//! The counting allocator counts what it should, and only on the armed thread.

use rig_rt::alloc_count::{self, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

#[test]
fn counts_allocations_and_frees_of_this_thread_only() {
    let (n, v) = alloc_count::count(|| Vec::<u8>::with_capacity(64));
    assert_eq!(n.allocations, 1);
    assert_eq!(n.frees, 0);
    let (n, ()) = alloc_count::count(|| drop(v));
    assert_eq!((n.allocations, n.frees), (0, 1));
    // Arithmetic allocates nothing.
    let (n, x) = alloc_count::count(|| (0..1000u64).map(|i| i * i).sum::<u64>());
    assert_eq!(n, alloc_count::Counts::default());
    assert!(x > 0);
}

/// Per-thread, not global: while this thread is armed, another (unarmed) thread allocates
/// and frees 1000 times, and this thread's count stays exactly zero. A global counter would
/// count at least those 1000. The other thread, armed itself, counts its own.
#[test]
fn another_threads_allocations_are_not_counted_here() {
    use std::sync::Barrier;
    const N: u64 = 1000;
    // Made before arming: the barrier and the thread's setup allocate.
    let armed = Barrier::new(2);
    let done = Barrier::new(2);
    let (here, there) = std::thread::scope(|s| {
        let worker = s.spawn(|| {
            armed.wait();
            for i in 0..N {
                drop(std::hint::black_box(vec![i as u8; 64]));
            }
            let (n, ()) = alloc_count::count(|| drop(std::hint::black_box(vec![1u8; 64])));
            done.wait();
            n
        });
        alloc_count::arm();
        armed.wait();
        done.wait();
        let here = alloc_count::disarm();
        (here, worker.join().expect("worker thread"))
    });
    assert_eq!(
        here,
        alloc_count::Counts::default(),
        "counted another thread's"
    );
    assert_eq!((there.allocations, there.frees), (1, 1));
}
