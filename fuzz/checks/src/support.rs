//! What the targets share (a leaf: it imports no target module).

/// Runs `f` with the counting allocator armed on this thread and returns how many
/// allocations it made (0 unless the binary installed [`rig_rt::alloc_count::CountingAlloc`]
/// as its global allocator, as the fuzz targets and the replay test do).
pub fn allocations<R>(f: impl FnOnce() -> R) -> (u64, R) {
    let (c, r) = rig_rt::alloc_count::count(f);
    (c.allocations, r)
}

/// A classic data frame from fuzz bytes: 11-bit id, at most 8 bytes.
pub(crate) fn classic(id: u16, data: &[u8]) -> rig_can::CanFrame {
    let data = &data[..data.len().min(8)];
    rig_can::CanFrame::new(id & 0x7FF, data).expect("an 11-bit id and <= 8 bytes are valid")
}
