//! UDP tip positions.
