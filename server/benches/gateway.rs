//! Gateway benchmarks (written below).
fn main() {}
