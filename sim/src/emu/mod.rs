//! Protocol emulators: the far ends of the real drivers, serving simulated devices.
