//! rig-params (being written).
