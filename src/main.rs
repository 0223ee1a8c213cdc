//! ctr-control placeholder.
fn main() {}
