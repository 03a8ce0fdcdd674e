//! plant-emulator (being written).
