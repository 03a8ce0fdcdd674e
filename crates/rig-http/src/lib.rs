//! rig-http (being written).
