//! `teleop-sim replay FILE`: a gateway recording (MCAP, `docs/recording.md`)
//! played back through the simulator and the control law.
//!
//! The operator's input is read from the file, record by record (a file cut
//! by a crash reads up to its last complete chunk): the handle's joint
//! angles from `/arm/joint_states` (as offsets from the recorded
//! `arm.q_home`) and the grip from `/arm/grip`, kept every 10 ms. The gains
//! and mode are the first `settings` metadata of the file, the mapping signs
//! and force clamp its `config`. The input then drives a
//! `sim::letgo::Trial` (scene and seed from the command line), once with the
//! recorded gains and, with `--gains`, once with those merged over them;
//! the hand lets go at the end of the input. Deterministic for a given file,
//! scene and seed.

use std::collections::BTreeMap;
use std::path::Path;

use control_core::{Gains, MappingSigns, Mode};
use mcap::read::{ChunkFlattener, Options};
use mcap::records::Record;
use ros_msgs::JointState;
use ros_msgs::Message as _;
use ros_msgs::teleop::Grip;
use serde::Serialize;
use serde_json::Value;
use sim::letgo::{HandInput, Outcome, Trial};
use sim::scene::Scene;

/// What a recording holds for a replay.
#[derive(Clone, Debug, Serialize)]
pub struct Recording {
    /// The hand's input, from the first joint state on.
    pub input: Vec<HandInput>,
    /// Gains at the start of the file.
    pub gains: Gains,
    /// Mode at the start of the file.
    pub mode: Mode,
    /// Mapping signs of the recording gateway.
    pub signs: MappingSigns,
    /// Its force clamp, N.
    pub force_limit: f64,
    /// The file ended inside a record (cut by a crash): read up to there.
    pub torn: bool,
    /// Messages read.
    pub messages: u64,
}

fn toml_f64(v: Option<&toml::Value>) -> Option<f64> {
    v.and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
}

/// Read `path`.
pub fn load(path: &Path) -> Result<Recording, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    let reader = ChunkFlattener::new_with_options(&bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| format!("{}: not an MCAP file: {e}", path.display()))?;
    let mut topics: BTreeMap<u16, String> = BTreeMap::new();
    let mut settings: Option<BTreeMap<String, String>> = None;
    let mut config: Option<toml::Table> = None;
    let mut joints: Vec<(u64, [f64; 3])> = Vec::new();
    let mut grips: Vec<(u64, bool)> = Vec::new();
    let (mut torn, mut messages) = (false, 0u64);
    for rec in reader {
        let rec = match rec {
            Ok(r) => r,
            Err(_) => {
                torn = true;
                break;
            }
        };
        match rec {
            Record::Channel(c) => {
                topics.insert(c.id, c.topic);
            }
            Record::Metadata(m) if m.name == "settings" && settings.is_none() => {
                settings = Some(m.metadata);
            }
            Record::Metadata(m) if m.name == "config" => {
                config = m.metadata.get("toml").and_then(|t| t.parse().ok());
            }
            Record::Message { header, data } => {
                messages += 1;
                match topics.get(&header.channel_id).map(String::as_str) {
                    Some("/arm/joint_states") => {
                        let js = JointState::decode(&data)
                            .map_err(|e| format!("/arm/joint_states: {e}"))?;
                        if let [a, b, c, ..] = js.position[..] {
                            joints.push((header.log_time, [a, b, c]));
                        }
                    }
                    Some("/arm/grip") => {
                        let g = Grip::decode(&data).map_err(|e| format!("/arm/grip: {e}"))?;
                        grips.push((header.log_time, g.grip() == Some(true)));
                    }
                    _ => {}
                }
            }
            _ => {}
        }
    }
    let settings = settings.ok_or("no `settings` metadata: not a teleop-gateway recording")?;
    let parse = |key: &str| -> Result<Value, String> {
        let text = settings
            .get(key)
            .ok_or(format!("settings without `{key}`"))?;
        serde_json::from_str(text).map_err(|e| format!("settings.{key}: {e}"))
    };
    let gains: Gains =
        serde_json::from_value(parse("gains")?).map_err(|e| format!("settings.gains: {e}"))?;
    let mode: Mode =
        serde_json::from_value(parse("mode")?).map_err(|e| format!("settings.mode: {e}"))?;
    let core = control_core::Config::default();
    let arm = config
        .as_ref()
        .and_then(|c| c.get("arm"))
        .and_then(toml::Value::as_table);
    let q_home = arm
        .and_then(|a| a.get("q_home"))
        .and_then(toml::Value::as_array)
        .and_then(|q| {
            let v: Vec<f64> = q.iter().filter_map(|x| toml_f64(Some(x))).collect();
            <[f64; 3]>::try_from(v).ok()
        })
        .unwrap_or(core.q_home);
    let signs = MappingSigns {
        steer: toml_f64(arm.and_then(|a| a.get("steer_sign"))).unwrap_or(core.signs.steer),
        speed: toml_f64(arm.and_then(|a| a.get("speed_sign"))).unwrap_or(core.signs.speed),
    };
    let force_limit = toml_f64(arm.and_then(|a| a.get("force_limit"))).unwrap_or(core.force_limit);
    let Some(&(t0, _)) = joints.first() else {
        return Err("no /arm/joint_states in the file".into());
    };
    let mut input = Vec::new();
    let mut g = grips.iter().peekable();
    let mut grip = false;
    let mut last_t = f64::NEG_INFINITY;
    for (t, q) in joints {
        while let Some((_, held)) = g.next_if(|(gt, _)| *gt <= t) {
            grip = *held;
        }
        let ts = (t - t0) as f64 / 1e9;
        if ts - last_t >= 0.01 {
            last_t = ts;
            input.push(HandInput {
                t: ts,
                offset: std::array::from_fn(|i| q[i] - q_home[i]),
                grip,
            });
        }
    }
    Ok(Recording {
        input,
        gains,
        mode,
        signs,
        force_limit,
        torn,
        messages,
    })
}

/// `patch` (a JSON object of gains) over `base`; an unknown key or a bad value is an error naming it.
pub fn merge_gains(base: &Gains, patch: &str) -> Result<Gains, String> {
    let patch: Value =
        serde_json::from_str(patch).map_err(|e| format!("--gains: not JSON: {e}"))?;
    let Value::Object(patch) = patch else {
        return Err("--gains: must be a JSON object, e.g. '{\"kp\": 10}'".into());
    };
    let mut v = serde_json::to_value(base).map_err(|e| e.to_string())?;
    if let Value::Object(obj) = &mut v {
        for (k, val) in patch {
            if !obj.contains_key(&k) {
                return Err(format!("--gains: unknown gain `{k}`"));
            }
            obj.insert(k, val);
        }
    }
    serde_json::from_value(v).map_err(|e| format!("--gains: {e}"))
}

/// The outcome of `rec` under `gains`.
pub fn run(rec: &Recording, gains: Gains, scene: &Scene, seed: u64) -> Result<Outcome, String> {
    Trial {
        gains,
        mode: rec.mode,
        signs: rec.signs,
        force_limit: rec.force_limit,
        scene: scene.clone(),
        seed,
        input: rec.input.clone(),
        after_s: 10.0,
        settle_margin: 1.0,
        near_m: 0.5,
    }
    .run()
    .map_err(|e| e.to_string())
}
