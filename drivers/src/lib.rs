//! Wire protocols for the gateway's hardware: sans-IO codecs and thin serial/UDP adapters.
