//! Which devices the loop runs on: the real drivers on hardware, or the
//! simulator behind the same drivers in `--sim`.

use control_core::{Drive, Mode};

use crate::cli::Cli;
use crate::config::Config;
use crate::devices::Devices;
use crate::state::SimHooks;

/// Devices, `--sim` extras, and the mode to start from (before `[mode]`).
///
/// In `--sim` the drive starts `full`, so the demo moves as soon as the
/// handle is held at home; on hardware it starts `disabled`, and an operator
/// enables it with `PUT /api/mode`. The configured sensors are replaced by
/// the simulated car's (same order and bearings as the defaults).
pub fn build(cli: &Cli, config: &mut Config) -> anyhow::Result<(Devices, Option<SimHooks>, Mode)> {
    if cli.sim {
        crate::simrig::align_sensors(config, &sim::car::CarParams::default());
        let rig = crate::simrig::start(config, cli.sim_human, cli.sim_scene.as_deref())?;
        let mode = Mode {
            drive: Drive::Full,
            ..Mode::default()
        };
        return Ok((rig.devices, Some(rig.hooks), mode));
    }
    Ok((crate::hardware::devices(config)?, None, Mode::default()))
}
