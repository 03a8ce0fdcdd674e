//! rig-cia402 (being written).
