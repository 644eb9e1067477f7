//! Which devices the loop runs on: the real drivers on hardware, or the
//! simulator behind the same drivers in `--sim`.

use control_core::{Drive, Mode};

use crate::cli::Cli;
use crate::config::Config;
use crate::devices::Devices;
use crate::state::SimHooks;

/// Devices, `--sim` extras, and the mode to start from.
pub fn build(cli: &Cli, _config: &Config) -> anyhow::Result<(Devices, Option<SimHooks>, Mode)> {
    if cli.sim {
        let mode = Mode {
            drive: Drive::Full,
            ..Mode::default()
        };
        return Ok((Devices::unconnected(), None, mode));
    }
    Ok((Devices::unconnected(), None, Mode::default()))
}
