//! Criterion benchmark of the let-go experiment (in progress).

fn main() {}
