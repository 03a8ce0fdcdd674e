//! rig-estimation (being written).
