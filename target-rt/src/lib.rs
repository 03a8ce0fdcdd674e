//! target-rt (being written).
