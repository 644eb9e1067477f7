//! Simulated hardware for the teleoperation gateway.
