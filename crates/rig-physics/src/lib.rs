//! rig-physics (being written).
