//! Hardware layer (placeholder, being written).
