//! Starting the real `teleop-gateway` binary for a test.
