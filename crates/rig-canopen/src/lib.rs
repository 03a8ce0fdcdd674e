//! rig-canopen (being written).
