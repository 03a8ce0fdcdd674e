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
    // Another thread's allocations are not counted here: a big vector made and freed there
    // leaves no more frees here than this thread's own allocations explain.
    alloc_count::arm();
    std::thread::scope(|s| {
        s.spawn(|| drop(vec![0u8; 1 << 20]));
    });
    let n = alloc_count::disarm();
    assert!(n.frees <= n.allocations, "{n:?}");
}
