//! Criterion benchmarks of the forward camera: render alone and render +
//! JPEG encode (quality 75) at 320×240 and 640×480, on the indoor scene.
//! Prints each resolution's typical JPEG size once.

use criterion::{Criterion, criterion_group, criterion_main};
use sim::camera::{Camera, CameraParams};
use sim::scene::Scene;
use std::hint::black_box;

fn camera(c: &mut Criterion) {
    let scene = Scene::indoor();
    let segs = scene.segments();
    let walls = scene.walls.len();
    let mut g = c.benchmark_group("camera");
    for (w, h) in [(320, 240), (640, 480)] {
        let params = CameraParams {
            width: w,
            height: h,
            quality: 75,
            ..CameraParams::default()
        };
        let mut cam = Camera::new(params).expect("valid camera parameters");
        // Drive slowly across the hall, turning, so each frame differs.
        let mut n = 0u32;
        let mut pose = move || {
            n = n.wrapping_add(1);
            let k = f64::from(n % 1000) / 1000.0;
            ([-6.0 + 16.0 * k, 2.0 * (6.0 * k).sin(), 3.0 * k], n)
        };
        let sizes: Vec<usize> = (0..50)
            .map(|_| {
                let (p, n) = pose();
                cam.capture(&segs, walls, p, n).map_or(0, <[u8]>::len)
            })
            .collect();
        let mut sorted = sizes.clone();
        sorted.sort_unstable();
        println!(
            "camera {w}x{h} q75: JPEG bytes median {} (min {}, max {})",
            sorted[sorted.len() / 2],
            sorted[0],
            sorted[sorted.len() - 1]
        );
        g.bench_function(format!("render_{w}x{h}"), |b| {
            b.iter(|| {
                let (p, n) = pose();
                black_box(cam.render(&segs, walls, p, n).len())
            })
        });
        g.bench_function(format!("render_encode_{w}x{h}_q75"), |b| {
            b.iter(|| {
                let (p, n) = pose();
                black_box(cam.capture(&segs, walls, p, n).map_or(0, <[u8]>::len))
            })
        });
    }
    g.finish();
}

criterion_group!(benches, camera);
criterion_main!(benches);
