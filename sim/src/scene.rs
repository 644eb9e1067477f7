//! The 2-D world the car drives in: walls and boxes, loaded from TOML or JSON.
//!
//! A scene file (TOML shown; JSON has the same keys):
//!
//! ```toml
//! name = "indoor"
//! start = [0.0, 0.0, 0.0]            # car pose [x, y, θ], m and rad
//! walls = [[-4.0, -8.0, 20.0, -8.0]] # segments [x0, y0, x1, y1], m
//! boxes = [[12.0, 4.0, 1.2, 0.8, 0.3]] # [cx, cy, width, height, θ], m and rad
//! ```
//!
//! The `walls` and `boxes` arrays are exactly what `GET /api/scene` serves
//! (`docs/telemetry.md`). World frame: x, y in the floor plane, θ from +x
//! toward +y.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// The default indoor scene shipped with the crate (`sim/scenes/indoor.toml`).
pub const INDOOR: &str = include_str!("../scenes/indoor.toml");
/// A corridor ending in a wall, for the obstacle experiment (`sim/scenes/obstacle.toml`).
pub const OBSTACLE: &str = include_str!("../scenes/obstacle.toml");

/// A world of walls and boxes, and where the car starts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    /// A label for logs and plots.
    #[serde(default)]
    pub name: String,
    /// The car's start pose `[x, y, θ]`.
    #[serde(default)]
    pub start: [f64; 3],
    /// Wall segments `[x0, y0, x1, y1]`.
    #[serde(default)]
    pub walls: Vec<[f64; 4]>,
    /// Rectangles `[cx, cy, width, height, θ]` (width along the box's own x).
    #[serde(default)]
    pub boxes: Vec<[f64; 5]>,
}

/// Why a scene could not be loaded.
#[derive(Debug)]
pub enum SceneError {
    /// The file could not be read.
    Io(String, std::io::Error),
    /// The text is not a valid scene.
    Parse(String),
    /// A value is not finite or a box has a non-positive size.
    Invalid(String),
}

impl std::fmt::Display for SceneError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SceneError::Io(path, e) => write!(f, "cannot read scene {path}: {e}"),
            SceneError::Parse(e) => write!(f, "bad scene: {e}"),
            SceneError::Invalid(e) => write!(f, "bad scene: {e}"),
        }
    }
}

impl std::error::Error for SceneError {}

/// A segment with its precomputed direction, for ray casting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment {
    /// Start point.
    pub p: [f64; 2],
    /// End minus start.
    pub d: [f64; 2],
}

impl Scene {
    /// The default indoor scene.
    pub fn indoor() -> Self {
        Self::from_toml(INDOOR).expect("the shipped indoor scene is valid")
    }

    /// The obstacle corridor.
    pub fn obstacle() -> Self {
        Self::from_toml(OBSTACLE).expect("the shipped obstacle scene is valid")
    }

    /// Parse and validate TOML text.
    pub fn from_toml(text: &str) -> Result<Self, SceneError> {
        let scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse(e.to_string()))?;
        scene.validate()?;
        Ok(scene)
    }

    /// Parse and validate JSON text.
    pub fn from_json(text: &str) -> Result<Self, SceneError> {
        let scene: Scene =
            serde_json::from_str(text).map_err(|e| SceneError::Parse(e.to_string()))?;
        scene.validate()?;
        Ok(scene)
    }

    /// Load a file: `.json` as JSON, anything else as TOML.
    pub fn load(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| SceneError::Io(path.display().to_string(), e))?;
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        {
            Self::from_json(&text)
        } else {
            Self::from_toml(&text)
        }
    }

    /// `indoor` or `obstacle` for the shipped scenes, else a file path.
    pub fn by_name_or_path(name: &str) -> Result<Self, SceneError> {
        match name {
            "indoor" => Ok(Self::indoor()),
            "obstacle" => Ok(Self::obstacle()),
            path => Self::load(Path::new(path)),
        }
    }

    fn validate(&self) -> Result<(), SceneError> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.start) {
            return Err(SceneError::Invalid("start must be finite".into()));
        }
        if let Some(i) = self.walls.iter().position(|w| !finite(w)) {
            return Err(SceneError::Invalid(format!("walls[{i}] must be finite")));
        }
        for (i, b) in self.boxes.iter().enumerate() {
            if !finite(b) {
                return Err(SceneError::Invalid(format!("boxes[{i}] must be finite")));
            }
            if b[2] <= 0.0 || b[3] <= 0.0 {
                return Err(SceneError::Invalid(format!(
                    "boxes[{i}] must have a positive width and height"
                )));
            }
        }
        Ok(())
    }

    /// The body of `GET /api/scene` (`docs/telemetry.md`): walls and boxes only.
    pub fn api_json(&self) -> serde_json::Value {
        serde_json::json!({ "walls": self.walls, "boxes": self.boxes })
    }

    /// Every wall and box edge as a segment.
    pub fn segments(&self) -> Vec<Segment> {
        let mut out: Vec<Segment> = self
            .walls
            .iter()
            .map(|w| Segment {
                p: [w[0], w[1]],
                d: [w[2] - w[0], w[3] - w[1]],
            })
            .collect();
        for b in &self.boxes {
            let [cx, cy, w, h, th] = *b;
            let (s, c) = th.sin_cos();
            let corner = |u: f64, v: f64| [cx + c * u - s * v, cy + s * u + c * v];
            let pts = [
                corner(-w / 2.0, -h / 2.0),
                corner(w / 2.0, -h / 2.0),
                corner(w / 2.0, h / 2.0),
                corner(-w / 2.0, h / 2.0),
            ];
            for i in 0..4 {
                let (a, b) = (pts[i], pts[(i + 1) % 4]);
                out.push(Segment {
                    p: a,
                    d: [b[0] - a[0], b[1] - a[1]],
                });
            }
        }
        out
    }
}

/// Where the line `origin + t·dir` crosses segment `s`: `(t, u)` with the
/// crossing at `s.p + u·s.d`, `u ∈ [0, 1]`; `None` if it misses or runs parallel.
/// `t` may be negative (behind the origin).
pub fn crossing(s: &Segment, origin: [f64; 2], dir: [f64; 2]) -> Option<(f64, f64)> {
    let den = dir[0] * s.d[1] - dir[1] * s.d[0];
    if den.abs() < 1e-12 {
        return None;
    }
    let wx = s.p[0] - origin[0];
    let wy = s.p[1] - origin[1];
    let t = (wx * s.d[1] - wy * s.d[0]) / den;
    let u = (wx * dir[1] - wy * dir[0]) / den;
    (0.0..=1.0).contains(&u).then_some((t, u))
}

/// Distance along the ray from `origin` in unit direction `dir` to the first
/// segment hit, or `None` if none is hit within `max`.
pub fn ray_cast(segments: &[Segment], origin: [f64; 2], dir: [f64; 2], max: f64) -> Option<f64> {
    segments
        .iter()
        .filter_map(|s| crossing(s, origin, dir))
        .map(|(t, _)| t)
        .filter(|t| (0.0..max).contains(t))
        .min_by(f64::total_cmp)
}

/// Distance from `origin` to the nearest point of any segment inside the
/// cone of half-angle `half` (< 90°) around unit direction `dir`, or `None`
/// if none is within `max`: what an ultrasonic sensor's first echo measures.
///
/// Exact, not sampled by rays: along a segment the distance is convex and
/// the part inside the cone is one interval, so the nearest point is the
/// foot of the perpendicular or an end of that interval (a segment end
/// inside the cone, or where a cone edge crosses the segment).
pub fn cone_cast(
    segments: &[Segment],
    origin: [f64; 2],
    dir: [f64; 2],
    half: f64,
    max: f64,
) -> Option<f64> {
    let cos_half = half.cos();
    let (sh, ch) = half.sin_cos();
    let edges = [
        [dir[0] * ch - dir[1] * sh, dir[0] * sh + dir[1] * ch],
        [dir[0] * ch + dir[1] * sh, -dir[0] * sh + dir[1] * ch],
    ];
    // Squared distances throughout; one square root at the end.
    let inside = |p: [f64; 2]| {
        let (x, y) = (p[0] - origin[0], p[1] - origin[1]);
        let r2 = x * x + y * y;
        let along = x * dir[0] + y * dir[1];
        (along >= 0.0 && along * along >= r2 * cos_half * cos_half * (1.0 - 1e-12)).then_some(r2)
    };
    let mut best2 = max * max;
    let mut hit = false;
    let consider = |best2: &mut f64, hit: &mut bool, d2: Option<f64>| {
        if let Some(d2) = d2.filter(|d2| d2 < best2) {
            *best2 = d2;
            *hit = true;
        }
    };
    for s in segments {
        // Quick reject: the whole segment lies farther than the best echo.
        let half = 0.5 * (s.d[0] * s.d[0] + s.d[1] * s.d[1]).sqrt();
        let (mx, my) = (
            s.p[0] + 0.5 * s.d[0] - origin[0],
            s.p[1] + 0.5 * s.d[1] - origin[1],
        );
        let reach = best2.sqrt() + half;
        if mx * mx + my * my > reach * reach {
            continue;
        }
        let end = [s.p[0] + s.d[0], s.p[1] + s.d[1]];
        consider(&mut best2, &mut hit, inside(s.p));
        consider(&mut best2, &mut hit, inside(end));
        let len2 = s.d[0] * s.d[0] + s.d[1] * s.d[1];
        if len2 > 0.0 {
            let u = ((origin[0] - s.p[0]) * s.d[0] + (origin[1] - s.p[1]) * s.d[1]) / len2;
            if (0.0..=1.0).contains(&u) {
                let foot = [s.p[0] + u * s.d[0], s.p[1] + u * s.d[1]];
                consider(&mut best2, &mut hit, inside(foot));
            }
        }
        for e in &edges {
            let crossing = ray_cast(std::slice::from_ref(s), origin, *e, best2.sqrt());
            consider(&mut best2, &mut hit, crossing.map(|t| t * t));
        }
    }
    hit.then(|| best2.sqrt())
}

/// Distance from point `c` to the nearest segment.
pub fn clearance(segments: &[Segment], c: [f64; 2]) -> f64 {
    segments
        .iter()
        .map(|s| {
            let len2 = s.d[0] * s.d[0] + s.d[1] * s.d[1];
            let wx = c[0] - s.p[0];
            let wy = c[1] - s.p[1];
            let u = if len2 > 0.0 {
                ((wx * s.d[0] + wy * s.d[1]) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (ex, ey) = (wx - u * s.d[0], wy - u * s.d[1]);
            ex * ex + ey * ey
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn shipped_scenes_load() {
        let s = Scene::indoor();
        assert!(!s.walls.is_empty() && !s.boxes.is_empty());
        assert!(clearance(&s.segments(), [s.start[0], s.start[1]]) > 1.0);
        Scene::obstacle();
    }

    #[test]
    fn toml_and_json_agree() {
        let s = Scene::indoor();
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(Scene::from_json(&json).unwrap(), s);
        let api = s.api_json();
        assert_eq!(api.as_object().unwrap().len(), 2);
        assert_eq!(api["walls"][0], serde_json::json!(s.walls[0]));
        assert_eq!(api["boxes"][0].as_array().unwrap().len(), 5);
    }

    #[test]
    fn bad_scenes_are_refused_with_the_field_named() {
        let e = Scene::from_toml("boxes = [[0.0, 0.0, -1.0, 1.0, 0.0]]").unwrap_err();
        assert!(e.to_string().contains("boxes[0]"), "{e}");
        let e = Scene::from_toml("walls = [[0.0, 0.0, 1.0]]").unwrap_err();
        assert!(matches!(e, SceneError::Parse(_)));
        let e = Scene::from_toml("wall = []").unwrap_err();
        assert!(e.to_string().contains("wall"), "{e}");
        let e = Scene::from_json(r#"{"start": [0, 0, 1e999]}"#);
        assert!(e.is_err());
        assert!(matches!(
            Scene::by_name_or_path("/nonexistent/scene.toml"),
            Err(SceneError::Io(..))
        ));
    }

    #[test]
    fn arbitrary_text_never_panics_the_loaders() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let alphabet = b"[]{}=,.:\"-0123456789eE walls boxes start name\n";
        let valid = INDOOR.as_bytes();
        for i in 0..2000 {
            let text: Vec<u8> = if i % 2 == 0 {
                (0..rng.random_range(0..80))
                    .map(|_| alphabet[rng.random_range(0..alphabet.len())])
                    .collect()
            } else {
                // The shipped scene, cut and with one byte changed.
                let mut t = valid[..rng.random_range(0..valid.len())].to_vec();
                if !t.is_empty() {
                    let k = rng.random_range(0..t.len());
                    t[k] = alphabet[rng.random_range(0..alphabet.len())];
                }
                t
            };
            let text = String::from_utf8_lossy(&text);
            // Whatever parses is valid: finite, positive boxes.
            for scene in [Scene::from_toml(&text), Scene::from_json(&text)]
                .into_iter()
                .flatten()
            {
                assert!(scene.validate().is_ok());
            }
        }
    }

    #[test]
    fn cone_sees_the_nearest_point_inside_it_only() {
        let wall = |x0: f64, y0: f64, x1: f64, y1: f64| Segment {
            p: [x0, y0],
            d: [x1 - x0, y1 - y0],
        };
        let half = 15f64.to_radians();
        // A wall across the axis: the foot of the perpendicular.
        let d = cone_cast(
            &[wall(2.0, -1.0, 2.0, 1.0)],
            [0.0; 2],
            [1.0, 0.0],
            half,
            4.0,
        );
        assert!((d.unwrap() - 2.0).abs() < 1e-12);
        // A short post off axis but inside the cone: its near end.
        let d = cone_cast(&[wall(2.0, 0.3, 2.0, 0.4)], [0.0; 2], [1.0, 0.0], half, 4.0);
        assert!((d.unwrap() - 2.0f64.hypot(0.3)).abs() < 1e-12);
        // A wall crossing only the cone's edge: where the edge meets it.
        let d = cone_cast(&[wall(1.0, 2.0, 3.0, 0.2)], [0.0; 2], [1.0, 0.0], half, 4.0);
        assert!(d.is_some());
        // Outside the cone, or beyond range: nothing.
        assert!(cone_cast(&[wall(2.0, 0.9, 2.0, 1.5)], [0.0; 2], [1.0, 0.0], half, 4.0).is_none());
        assert!(
            cone_cast(
                &[wall(5.0, -1.0, 5.0, 1.0)],
                [0.0; 2],
                [1.0, 0.0],
                half,
                4.0
            )
            .is_none()
        );
        assert!(
            cone_cast(
                &[wall(-2.0, -1.0, -2.0, 1.0)],
                [0.0; 2],
                [1.0, 0.0],
                half,
                4.0
            )
            .is_none()
        );
    }

    #[test]
    fn ray_hits_nearest_edge_of_a_box() {
        let s = Scene {
            boxes: vec![[5.0, 0.0, 2.0, 2.0, 0.0]],
            ..Scene::from_toml("").unwrap()
        };
        let segs = s.segments();
        let d = ray_cast(&segs, [0.0, 0.0], [1.0, 0.0], 10.0).unwrap();
        assert!((d - 4.0).abs() < 1e-12);
        assert!(ray_cast(&segs, [0.0, 0.0], [-1.0, 0.0], 10.0).is_none());
        assert!(ray_cast(&segs, [0.0, 0.0], [1.0, 0.0], 3.0).is_none());
        assert!((clearance(&segs, [0.0, 0.0]) - 4.0).abs() < 1e-12);
    }
}
