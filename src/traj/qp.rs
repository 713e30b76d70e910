//! Constrained minimum snap (placeholder being written).
