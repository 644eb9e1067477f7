//! The `teleop-gateway` binary.

fn main() {
    eprintln!(
        "teleop-gateway: not yet implemented (see issue 6); the control core and its tests are in place"
    );
    std::process::exit(1);
}
