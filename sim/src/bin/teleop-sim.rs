//! `teleop-sim`: the simulator command line (in progress).

fn main() {}
