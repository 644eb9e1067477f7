//! Partial updates of gains and mode: merge a JSON object into the current
//! value, then validate the whole. Every error names its field; on any error
//! nothing is returned, so nothing changes. Errors are
//! `control_core::GainError`, the type `Gains::validate` reports with, for
//! mode fields too, so every 422 has one shape.

use control_core::params::MAX_SENSORS;
use control_core::{Drive, Feedback, GainError, Gains, GripMode, Mapping, Mode, ObstacleLaw};
use serde_json::{Map, Value};

fn err(field: impl Into<String>, reason: impl Into<String>) -> GainError {
    GainError {
        field: field.into(),
        reason: reason.into(),
    }
}

fn object<'a>(patch: &'a Value, what: &str) -> Result<&'a Map<String, Value>, Vec<GainError>> {
    patch
        .as_object()
        .ok_or_else(|| vec![err("", format!("expected a JSON object of {what}"))])
}

fn number(field: &str, v: &Value) -> Result<f64, GainError> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        Some(x) => Err(err(field, format!("must be a finite number, got {x}"))),
        None => Err(err(field, format!("must be a number, got {v}"))),
    }
}

fn numbers<const N: usize>(field: &str, v: &Value, out: &mut [f64; N]) -> Result<(), GainError> {
    let items = v
        .as_array()
        .filter(|a| a.len() == N)
        .ok_or_else(|| err(field, format!("must be an array of {N} numbers")))?;
    for (i, item) in items.iter().enumerate() {
        out[i] = number(&format!("{field}[{i}]"), item)?;
    }
    Ok(())
}

/// The gains with `patch` merged in and validated; `n_sensors` sensors take
/// thresholds (one number sets them all).
pub fn gains(current: &Gains, n_sensors: usize, patch: &Value) -> Result<Gains, Vec<GainError>> {
    let map = object(patch, "gains")?;
    let mut g = *current;
    let mut errors = Vec::new();
    for (key, v) in map {
        let k = key.as_str();
        let result = match k {
            "accel" => numbers(k, v, &mut g.accel),
            "obstacle_threshold_m" => thresholds(v, n_sensors, &mut g.obstacle_threshold_m),
            _ => match scalar_slot(&mut g, k) {
                Some(slot) => number(k, v).map(|x| *slot = x),
                None => Err(err(k, "unknown field")),
            },
        };
        if let Err(e) = result {
            errors.push(e);
        }
    }
    if errors.is_empty()
        && let Err(invalid) = g.validate()
    {
        errors.extend(invalid);
    }
    if errors.is_empty() {
        Ok(g)
    } else {
        Err(errors)
    }
}

fn scalar_slot<'a>(g: &'a mut Gains, key: &str) -> Option<&'a mut f64> {
    Some(match key {
        "kp" => &mut g.kp,
        "kd" => &mut g.kd,
        "obstacle_k" => &mut g.obstacle_k,
        "alpha" => &mut g.alpha,
        "beta" => &mut g.beta,
        "beta_r" => &mut g.beta_r,
        "v_max" => &mut g.v_max,
        "steer_max" => &mut g.steer_max,
        "v_rate" => &mut g.v_rate,
        "dead_band" => &mut g.dead_band,
        "kf" => &mut g.kf,
        _ => return None,
    })
}

fn thresholds(v: &Value, n_sensors: usize, out: &mut [f64; MAX_SENSORS]) -> Result<(), GainError> {
    const F: &str = "obstacle_threshold_m";
    if let Some(items) = v.as_array() {
        let max = n_sensors.max(1);
        if items.is_empty() || items.len() > max {
            return Err(err(
                F,
                format!("must be one number or 1 to {max} numbers, one per sensor"),
            ));
        }
        for (i, item) in items.iter().enumerate() {
            out[i] = number(&format!("{F}[{i}]"), item)?;
        }
        Ok(())
    } else {
        let x = number(F, v)?;
        out.iter_mut().for_each(|slot| *slot = x);
        Ok(())
    }
}

/// The mode with `patch` merged in (`feedback` merges key by key).
pub fn mode(current: &Mode, patch: &Value) -> Result<Mode, Vec<GainError>> {
    let map = object(patch, "mode fields")?;
    let mut m = *current;
    let mut errors = Vec::new();
    for (key, v) in map {
        let k = key.as_str();
        let result = match k {
            "mapping" => choice::<Mapping>(k, v, "joint, cylindrical").map(|x| m.mapping = x),
            "drive" => choice::<Drive>(k, v, "disabled, steer_only, full").map(|x| m.drive = x),
            "grip" => choice::<GripMode>(k, v, "sensor, always_held").map(|x| m.grip = x),
            "feedback" => feedback(&mut m.feedback, v),
            "governor" => v
                .as_bool()
                .map(|b| m.governor = b)
                .ok_or_else(|| err(k, format!("must be true or false, got {v}"))),
            _ => Err(err(k, "unknown field")),
        };
        if let Err(e) = result {
            errors.push(e);
        }
    }
    if errors.is_empty() {
        Ok(m)
    } else {
        Err(errors)
    }
}

fn choice<T: serde::de::DeserializeOwned>(
    field: &str,
    v: &Value,
    allowed: &str,
) -> Result<T, GainError> {
    serde_json::from_value(v.clone())
        .map_err(|_| err(field, format!("must be one of {allowed}, got {v}")))
}

fn feedback(fb: &mut Feedback, v: &Value) -> Result<(), GainError> {
    let map = v
        .as_object()
        .ok_or_else(|| err("feedback", "must be an object of booleans"))?;
    for (key, v) in map {
        let field = format!("feedback.{key}");
        if key == "obstacle_law" {
            fb.obstacle_law = choice::<ObstacleLaw>(&field, v, "distance, ttc")?;
            continue;
        }
        let slot = match key.as_str() {
            "acceleration" => &mut fb.acceleration,
            "obstacle" => &mut fb.obstacle,
            "homing" => &mut fb.homing,
            "gravity" => &mut fb.gravity,
            "passivity" => &mut fb.passivity,
            _ => return Err(err(field, "unknown field")),
        };
        *slot = v
            .as_bool()
            .ok_or_else(|| err(&field, format!("must be true or false, got {v}")))?;
    }
    Ok(())
}

/// The gains as the API shows them: thresholds trimmed to the car's sensors.
pub fn gains_json(g: &Gains, n_sensors: usize) -> Value {
    let mut v = serde_json::to_value(g).unwrap_or(Value::Null);
    if let Some(t) = v
        .get_mut("obstacle_threshold_m")
        .and_then(Value::as_array_mut)
    {
        t.truncate(n_sensors.max(1));
    }
    v
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use serde_json::json;

    #[test]
    fn partial_gain_update_merges() {
        let g = gains(
            &Gains::default(),
            4,
            &json!({"kp": 30.0, "accel": [1, 2, 3]}),
        )
        .unwrap();
        assert_eq!(g.kp, 30.0);
        assert_eq!(g.accel, [1.0, 2.0, 3.0]);
        assert_eq!(g.kd, Gains::default().kd);
    }

    #[test]
    fn thresholds_take_one_number_or_one_per_sensor() {
        let g = gains(&Gains::default(), 4, &json!({"obstacle_threshold_m": 0.9})).unwrap();
        assert!(g.obstacle_threshold_m.iter().all(|&t| t == 0.9));
        let g = gains(
            &Gains::default(),
            4,
            &json!({"obstacle_threshold_m": [0.3, 0.4]}),
        )
        .unwrap();
        assert_eq!(&g.obstacle_threshold_m[..3], &[0.3, 0.4, 0.5]);
        let e = gains(
            &Gains::default(),
            2,
            &json!({"obstacle_threshold_m": [0.3, 0.4, 0.5]}),
        );
        assert_eq!(e.unwrap_err()[0].field, "obstacle_threshold_m");
    }

    #[test]
    fn every_bad_field_is_named() {
        let e = gains(
            &Gains::default(),
            4,
            &json!({"kp": -1.0, "kd": "soft", "bogus": 1, "accel": [0, 0, 99]}),
        )
        .unwrap_err();
        let fields: Vec<_> = e.iter().map(|e| e.field.as_str()).collect();
        assert!(fields.contains(&"kd"), "{fields:?}");
        assert!(fields.contains(&"bogus"), "{fields:?}");
        // Range checks run only once the types are right: fix those, see the ranges.
        let e = gains(
            &Gains::default(),
            4,
            &json!({"kp": -1.0, "accel": [0, 0, 99]}),
        )
        .unwrap_err();
        let fields: Vec<_> = e.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["kp", "accel[2]"]);
    }

    #[test]
    fn not_an_object_is_refused() {
        assert!(gains(&Gains::default(), 4, &json!([1, 2])).is_err());
        assert!(mode(&Mode::default(), &json!("full")).is_err());
    }

    #[test]
    fn mode_merges_feedback_key_by_key() {
        let m = mode(
            &Mode::default(),
            &json!({"drive": "full", "feedback": {"obstacle": false}}),
        )
        .unwrap();
        assert_eq!(m.drive, Drive::Full);
        assert!(!m.feedback.obstacle);
        assert!(m.feedback.acceleration);
        let e = mode(&Mode::default(), &json!({"feedback": {"wind": true}})).unwrap_err();
        assert_eq!(e[0].field, "feedback.wind");
        let e = mode(&Mode::default(), &json!({"mapping": "polar"})).unwrap_err();
        assert_eq!(e[0].field, "mapping");
    }

    #[test]
    fn mode_takes_the_governor_and_the_obstacle_law() {
        let m = mode(
            &Mode::default(),
            &json!({"governor": false, "feedback": {"obstacle_law": "ttc"}}),
        )
        .unwrap();
        assert!(!m.governor);
        assert_eq!(m.feedback.obstacle_law, control_core::ObstacleLaw::Ttc);
        // What GET /api/mode shows is accepted back whole (the dashboard sends it so).
        let whole = serde_json::to_value(Mode::default()).unwrap();
        assert_eq!(mode(&m, &whole).unwrap(), Mode::default());
        let e = mode(
            &Mode::default(),
            &json!({"feedback": {"obstacle_law": "sonar"}}),
        )
        .unwrap_err();
        assert_eq!(e[0].field, "feedback.obstacle_law");
        let e = mode(&Mode::default(), &json!({"governor": 1})).unwrap_err();
        assert_eq!(e[0].field, "governor");
    }

    #[test]
    fn shown_gains_have_one_threshold_per_sensor() {
        let v = gains_json(&Gains::default(), 4);
        assert_eq!(v["obstacle_threshold_m"].as_array().unwrap().len(), 4);
    }
}
