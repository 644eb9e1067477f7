//! A 2D scanning lidar (RPLidar A2-like) on the simulated car: one ray per
//! beam against the scene's walls, as `sensor_msgs/LaserScan` lays them out.
//!
//! ```text
//!  beam i: bearing = angle_min + i·increment (body frame, left positive)
//!          range   = first wall along the ray + noise, within [range_min, range_max];
//!                    +inf when nothing is within range_max (REP 117)
//! ```

use crate::scene::{Segment, ray_cast};

/// A planar scanner's geometry and noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lidar {
    /// Beams per revolution, evenly spaced from −π.
    pub beams: usize,
    /// Revolutions per second.
    pub rate_hz: f64,
    /// Nearest measurable range, m.
    pub range_min: f64,
    /// Farthest, m.
    pub range_max: f64,
    /// Standard deviation of the range noise, m.
    pub noise: f64,
    /// Mount point in the body frame `[x, y]`, m, from the rear axle.
    pub mount: [f64; 2],
}

impl Lidar {
    /// RPLidar A2: 360 beams at 10 Hz, 0.15–12 m, 1 cm noise, on the car's roof centre.
    pub fn rplidar_a2() -> Self {
        Self {
            beams: 360,
            rate_hz: 10.0,
            range_min: 0.15,
            range_max: 12.0,
            noise: 0.01,
            mount: [0.25, 0.0],
        }
    }

    /// Bearing of the first beam, rad.
    pub fn angle_min(&self) -> f64 {
        -std::f64::consts::PI
    }

    /// Angle between beams, rad.
    pub fn increment(&self) -> f64 {
        std::f64::consts::TAU / self.beams.max(1) as f64
    }

    /// One revolution from `pose` (`[x, y, θ]` of the rear axle) into `out`,
    /// one range per beam; `noise()` draws a standard normal sample.
    pub fn scan(
        &self,
        segments: &[Segment],
        pose: [f64; 3],
        mut noise: impl FnMut() -> f64,
        out: &mut Vec<f32>,
    ) {
        out.clear();
        let [x, y, th] = pose;
        let (s, c) = th.sin_cos();
        let origin = [
            x + c * self.mount[0] - s * self.mount[1],
            y + s * self.mount[0] + c * self.mount[1],
        ];
        for i in 0..self.beams {
            let a = th + self.angle_min() + i as f64 * self.increment();
            let r = match ray_cast(segments, origin, [a.cos(), a.sin()], self.range_max) {
                Some(d) => (d + self.noise * noise()).clamp(self.range_min, self.range_max) as f32,
                None => f32::INFINITY,
            };
            out.push(r);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::Scene;

    #[test]
    fn a_wall_ahead_is_seen_by_the_forward_beam_only_at_its_distance() {
        let scene = Scene::obstacle();
        let lidar = Lidar {
            noise: 0.0,
            ..Lidar::rplidar_a2()
        };
        let mut out = Vec::new();
        lidar.scan(&scene.segments(), scene.start, || 0.0, &mut out);
        assert_eq!(out.len(), 360);
        // Beam 180 points straight ahead; compare with a ray cast from the mount.
        let [x, y, th] = scene.start;
        let origin = [x + th.cos() * 0.25, y + th.sin() * 0.25];
        let want = ray_cast(&scene.segments(), origin, [th.cos(), th.sin()], 12.0);
        match want {
            Some(d) => assert!((f64::from(out[180]) - d.max(0.15)).abs() < 1e-4),
            None => assert!(out[180].is_infinite()),
        }
        assert!(
            out.iter()
                .all(|r| r.is_infinite() || (0.15..=12.0).contains(r))
        );
    }
}
