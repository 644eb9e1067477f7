//! The car's forward camera: a ray-cast first-person view of the scene, with
//! the frame counter drawn in, encoded as JPEG.
//!
//! Pure: no threads, no clocks ([`crate::emu::camera`] paces it). A
//! [`Camera`] keeps its pixel and JPEG buffers between frames, so after the
//! first frame only the JPEG encoder's own working state is allocated.
//!
//! # The picture
//!
//! A pinhole camera `mount_height_m` above the floor, looking level along the
//! car's heading. One ray per pixel column, at `atan(xn · tan(hfov/2))` right
//! of the heading (`xn` in −1..1 across the image); the hit distance is taken
//! perpendicular to the image plane (no fisheye). A surface at depth `z`
//! spans rows `h/2 − f·(top − mount)/z` to `h/2 + f·mount/z`, `f =
//! (w/2)/tan(hfov/2)` in pixels (square pixels). Walls are `wall_height_m`
//! tall, box faces [`BOX_HEIGHT_M`]. Every surface a column's ray crosses is
//! painted far to near, so a wall shows above a nearer, lower box (tops are
//! not drawn: a camera mounted above a box sees its far faces there). Above
//! the horizon a sky gradient, below it a 0.5 m floor checker fading with
//! distance; everything fades into haze toward `max_range_m`.
//!
//! # The frame counter (exact layout, read by the dashboard)
//!
//! Let `cell = width / 40` (integer division: 8 px at 320, 16 at 640). A
//! strip of [`COUNTER_CELLS`] = 28 square cells of side `cell`, cell `k`
//! covering pixels `x ∈ [k·cell, (k+1)·cell)`, `y ∈ [0, cell)`:
//!
//! | cell    | content                                                         |
//! |---------|-----------------------------------------------------------------|
//! | 0       | white (guard)                                                   |
//! | 1       | black (guard)                                                   |
//! | 2..=25  | the 24 low bits of the counter, MSB first (cell 2 = bit 23)     |
//! | 26      | even parity: white iff an odd number of those 24 bits are 1     |
//! | 27      | black (guard)                                                   |
//!
//! White is RGB(255,255,255) = 1, black RGB(0,0,0) = 0. To read
//! ([`read_counter`]): for each cell take the mean luminance
//! `0.299 R + 0.587 G + 0.114 B` of the `2r × 2r` pixels `x ∈ [cx − r, cx + r)`,
//! `y ∈ [cy − r, cy + r)` around its centre (`cx = k·cell + cell/2`,
//! `cy = cell/2`, `r = max(1, cell/4)`), threshold it at 128, check the three
//! guards and that the 25 bits of cells 2..=26 hold an even number of ones.
//! Below the strip, from `y = cell`, the full counter in decimal (white 3×5
//! digits scaled by `max(1, cell/4)` on black), for people.

use crate::scene::Segment;
use std::fmt;

/// Number of cells in the counter strip.
pub const COUNTER_CELLS: u32 = 28;
/// Number of counter bits the strip carries (the counter's low bits).
pub const COUNTER_BITS: u32 = 24;
/// Height of box faces, m (walls are [`CameraParams::wall_height_m`]).
pub const BOX_HEIGHT_M: f64 = 0.3;

/// Side of one counter cell in pixels for an image `width` pixels wide.
pub fn counter_cell(width: u32) -> u32 {
    width / 40
}

/// What the camera sees and how it encodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraParams {
    /// Image width, pixels (multiple of 16, 160..=1280).
    pub width: u32,
    /// Image height, pixels (multiple of 16, 120..=960).
    pub height: u32,
    /// Horizontal field of view, rad (0 < fov < π).
    pub hfov_rad: f64,
    /// Camera height above the floor, m.
    pub mount_height_m: f64,
    /// Height of walls, m (boxes are [`BOX_HEIGHT_M`]).
    pub wall_height_m: f64,
    /// Nothing farther than this is drawn, m.
    pub max_range_m: f64,
    /// JPEG quality, 1..=100.
    pub quality: u8,
}

impl Default for CameraParams {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            hfov_rad: 90f64.to_radians(),
            mount_height_m: 0.15,
            wall_height_m: 0.5,
            max_range_m: 20.0,
            quality: 75,
        }
    }
}

impl CameraParams {
    /// Check every field against its documented range.
    pub fn validate(&self) -> Result<(), CameraError> {
        let (w, h) = (self.width, self.height);
        if !w.is_multiple_of(16)
            || !h.is_multiple_of(16)
            || !(160..=1280).contains(&w)
            || !(120..=960).contains(&h)
        {
            return Err(CameraError::Size {
                width: w,
                height: h,
            });
        }
        if !(1..=100).contains(&self.quality) {
            return Err(CameraError::Quality(self.quality));
        }
        let fov = self.hfov_rad;
        if !(fov.is_finite() && fov > 0.0 && fov < std::f64::consts::PI) {
            return Err(CameraError::Fov(fov));
        }
        for (name, v) in [
            ("mount_height_m", self.mount_height_m),
            ("wall_height_m", self.wall_height_m),
            ("max_range_m", self.max_range_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CameraError::Geometry(name, v));
            }
        }
        Ok(())
    }
}

/// Why a camera could not be made or could not encode.
#[derive(Clone, Debug, PartialEq)]
pub enum CameraError {
    /// Width or height out of range or not a multiple of 16.
    Size {
        /// The width asked for.
        width: u32,
        /// The height asked for.
        height: u32,
    },
    /// JPEG quality outside 1..=100.
    Quality(u8),
    /// Field of view not finite or not strictly between 0 and π.
    Fov(f64),
    /// A length (named) not finite and positive.
    Geometry(&'static str, f64),
    /// The JPEG encoder failed.
    Encode(String),
}

impl fmt::Display for CameraError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CameraError::Size { width, height } => write!(
                f,
                "camera size {width}×{height}: width and height must be multiples of 16, \
                 width 160..=1280, height 120..=960"
            ),
            CameraError::Quality(q) => write!(f, "JPEG quality {q}: must be 1..=100"),
            CameraError::Fov(v) => write!(
                f,
                "camera field of view {v} rad: must be finite, above 0 and below π"
            ),
            CameraError::Geometry(name, v) => {
                write!(f, "camera {name} = {v}: must be finite and positive")
            }
            CameraError::Encode(e) => write!(f, "JPEG encoding failed: {e}"),
        }
    }
}

impl std::error::Error for CameraError {}

type Rgb = [f64; 3];

const SKY_TOP: Rgb = [70.0, 115.0, 185.0];
const SKY_HORIZON: Rgb = [185.0, 205.0, 225.0];
const HAZE: Rgb = [175.0, 180.0, 185.0];
const FLOOR_LIGHT: Rgb = [165.0, 150.0, 125.0];
const FLOOR_DARK: Rgb = [95.0, 85.0, 70.0];
const WALL: Rgb = [220.0, 212.0, 195.0];
const BOX: Rgb = [215.0, 115.0, 35.0];
/// Floor checker tile side, m.
const TILE: f64 = 0.5;
/// Wall panel width, m: a faint seam every panel so sliding past a wall shows.
const PANEL: f64 = 1.0;

/// 3×5 digits, one row a byte, bit 2 the leftmost pixel.
const FONT: [[u8; 5]; 10] = [
    [0b111, 0b101, 0b101, 0b101, 0b111],
    [0b010, 0b110, 0b010, 0b010, 0b111],
    [0b111, 0b001, 0b111, 0b100, 0b111],
    [0b111, 0b001, 0b111, 0b001, 0b111],
    [0b101, 0b101, 0b111, 0b001, 0b001],
    [0b111, 0b100, 0b111, 0b001, 0b111],
    [0b111, 0b100, 0b111, 0b101, 0b111],
    [0b111, 0b001, 0b001, 0b001, 0b001],
    [0b111, 0b101, 0b111, 0b101, 0b111],
    [0b111, 0b101, 0b111, 0b001, 0b111],
];

/// One column's ray for the current frame.
#[derive(Clone, Copy, Debug)]
struct ColRay {
    dir: [f64; 2],
    cos_off: f64,
    step: [f64; 2],
}

/// One surface a column's ray crosses.
#[derive(Clone, Copy, Debug)]
struct Hit {
    /// Distance along the ray, m.
    t: f64,
    /// Index into the segments.
    seg: usize,
    /// Where along the segment, 0..1.
    u: f64,
}

/// A forward camera with its reusable buffers.
#[derive(Debug)]
pub struct Camera {
    params: CameraParams,
    /// Focal length, pixels.
    focal: f64,
    /// Per column: the ray's angle right of the heading.
    col_angle: Vec<f64>,
    /// Per row: perpendicular floor depth (0 above the horizon).
    row_depth: Vec<f64>,
    /// Per row: the two floor tile colours, hazed and faded for the row's
    /// depth (both the sky colour above the horizon). Fixed by the params.
    row_colours: Vec<[[u8; 3]; 2]>,
    /// Per column, this frame: the ray's direction, the cosine of its angle
    /// off the heading, and the floor point's step in tiles per metre of depth.
    col_rays: Vec<ColRay>,
    hits: Vec<Hit>,
    rgb: Vec<u8>,
    jpeg: Vec<u8>,
}

impl Camera {
    /// A camera with validated `params`; buffers are sized here.
    pub fn new(params: CameraParams) -> Result<Camera, CameraError> {
        params.validate()?;
        let (w, h) = (params.width as usize, params.height as usize);
        let half_tan = (params.hfov_rad / 2.0).tan();
        let focal = w as f64 / 2.0 / half_tan;
        let col_angle = (0..w)
            .map(|i| {
                let xn = (i as f64 + 0.5) / w as f64 * 2.0 - 1.0;
                (xn * half_tan).atan()
            })
            .collect();
        let horizon = h as f64 / 2.0;
        let mut row_depth = Vec::with_capacity(h);
        let mut row_colours = Vec::with_capacity(h);
        for y in 0..h {
            // Screen height of the row's centre above the horizon, pixels.
            let v = horizon - (y as f64 + 0.5);
            if v >= 0.0 {
                let sky = bytes(mix(SKY_HORIZON, SKY_TOP, (v / horizon).sqrt()));
                row_depth.push(0.0);
                row_colours.push([sky, sky]);
            } else {
                let z = focal * params.mount_height_m / -v;
                // One row covers z²/(f·mount) m of floor: fade the checker
                // out as that nears a tile, instead of aliasing.
                let footprint = z * z / (focal * params.mount_height_m);
                let contrast = (1.0 - footprint / TILE).clamp(0.0, 1.0);
                let mid = mix(FLOOR_LIGHT, FLOOR_DARK, 0.5);
                let frac = z / params.max_range_m;
                row_depth.push(z);
                row_colours.push([
                    bytes(haze(mix(mid, FLOOR_LIGHT, contrast), frac)),
                    bytes(haze(mix(mid, FLOOR_DARK, contrast), frac)),
                ]);
            }
        }
        Ok(Camera {
            params,
            focal,
            col_angle,
            row_depth,
            row_colours,
            col_rays: Vec::with_capacity(w),
            hits: Vec::new(),
            rgb: vec![0; w * h * 3],
            jpeg: Vec::new(),
        })
    }

    /// The parameters this camera was made with.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// The last rendered frame, RGB8 rows top to bottom.
    pub fn rgb(&self) -> &[u8] {
        &self.rgb
    }

    /// Draw the view from `pose` `[x, y, θ]` with `counter` in the corner; RGB8 rows.
    ///
    /// `segments` is [`crate::scene::Scene::segments`], computed once by the
    /// caller; its first `walls` entries are walls (`scene.walls.len()`), the
    /// rest box faces.
    pub fn render(
        &mut self,
        segments: &[Segment],
        walls: usize,
        pose: [f64; 3],
        counter: u32,
    ) -> &[u8] {
        let p = self.params;
        let w = p.width as usize;
        let [px, py, th] = pose;
        self.col_rays.clear();
        for &off in &self.col_angle {
            let (sin, cos) = (th - off).sin_cos();
            let cos_off = off.cos();
            self.col_rays.push(ColRay {
                dir: [cos, sin],
                cos_off,
                step: [cos / cos_off / TILE, sin / cos_off / TILE],
            });
        }
        // Sky and floor row by row (the cache-friendly order), then the
        // surfaces column by column over them.
        let origin = [px / TILE, py / TILE];
        for (y, row) in self.rgb.chunks_exact_mut(w * 3).enumerate() {
            let z = self.row_depth[y];
            let colours = self.row_colours[y];
            if z == 0.0 {
                for out in row.chunks_exact_mut(3) {
                    out.copy_from_slice(&colours[0]);
                }
                continue;
            }
            for (out, ray) in row.chunks_exact_mut(3).zip(&self.col_rays) {
                // The tile under the pixel, in tile units.
                let tx = floor(origin[0] + ray.step[0] * z);
                let ty = floor(origin[1] + ray.step[1] * z);
                out.copy_from_slice(&colours[((tx + ty) & 1) as usize]);
            }
        }
        for col in 0..w {
            let ray = self.col_rays[col];
            self.column_surfaces(segments, walls, [px, py], ray.dir, ray.cos_off, col);
        }
        draw_counter(&mut self.rgb, p.width, p.height, counter);
        &self.rgb
    }

    /// Paint every surface the ray of column `col` crosses, far to near.
    fn column_surfaces(
        &mut self,
        segments: &[Segment],
        walls: usize,
        origin: [f64; 2],
        dir: [f64; 2],
        cos_off: f64,
        col: usize,
    ) {
        let p = self.params;
        let (w, h) = (p.width as usize, p.height as usize);
        self.hits.clear();
        // As `scene::ray_cast`, but every crossing, not only the nearest:
        // a low box does not hide the taller wall behind it.
        for (seg, s) in segments.iter().enumerate() {
            if let Some((t, u)) = crate::scene::crossing(s, origin, dir)
                && t > 1e-6
                && t < p.max_range_m
            {
                self.hits.push(Hit { t, seg, u });
            }
        }
        self.hits.sort_unstable_by(|a, b| b.t.total_cmp(&a.t));
        let horizon = h as f64 / 2.0;
        for hit in &self.hits {
            let s = &segments[hit.seg];
            let (base, top) = if hit.seg < walls {
                (WALL, p.wall_height_m)
            } else {
                (BOX, BOX_HEIGHT_M)
            };
            let z = hit.t * cos_off;
            let y_top = horizon - self.focal * (top - p.mount_height_m) / z;
            let y_bottom = horizon + self.focal * p.mount_height_m / z;
            // Rows whose centre lies within [y_top, y_bottom).
            let first = (y_top - 0.5).ceil().clamp(0.0, h as f64) as usize;
            let end = (y_bottom - 0.5).ceil().clamp(0.0, h as f64) as usize;
            if first >= end {
                continue;
            }
            // Lit from the viewer: faces seen square-on are brightest.
            let len = s.d[0].hypot(s.d[1]);
            let facing = if len > 0.0 {
                ((dir[0] * s.d[1] - dir[1] * s.d[0]) / len).abs()
            } else {
                1.0
            };
            let mut shade = 0.45 + 0.55 * facing;
            if ((hit.u * len) / PANEL).fract() < 0.03 {
                shade *= 0.8;
            }
            let c = bytes(haze(scale(base, shade), hit.t / p.max_range_m));
            for y in first..end {
                put(&mut self.rgb, w, col, y, c);
            }
        }
    }

    /// Encode the last rendered frame as JPEG at the configured quality.
    pub fn encode(&mut self) -> Result<&[u8], CameraError> {
        let p = self.params;
        self.jpeg.clear();
        // Sizes are validated ≤ 1280×960, within u16.
        let encoder = jpeg_encoder::Encoder::new(&mut self.jpeg, p.quality);
        encoder
            .encode(
                &self.rgb,
                p.width as u16,
                p.height as u16,
                jpeg_encoder::ColorType::Rgb,
            )
            .map_err(|e| CameraError::Encode(e.to_string()))?;
        Ok(&self.jpeg)
    }

    /// [`Camera::render`] then [`Camera::encode`]: the JPEG bytes.
    pub fn capture(
        &mut self,
        segments: &[Segment],
        walls: usize,
        pose: [f64; 3],
        counter: u32,
    ) -> Result<&[u8], CameraError> {
        self.render(segments, walls, pose, counter);
        self.encode()
    }
}

fn mix(a: Rgb, b: Rgb, k: f64) -> Rgb {
    [
        a[0] + (b[0] - a[0]) * k,
        a[1] + (b[1] - a[1]) * k,
        a[2] + (b[2] - a[2]) * k,
    ]
}

fn bytes(c: Rgb) -> [u8; 3] {
    // `as u8` saturates: no overflow from shading.
    [c[0] as u8, c[1] as u8, c[2] as u8]
}

/// `x.floor() as i64` without the libm call baseline x86-64 makes for `floor`.
fn floor(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from((t as f64) > x)
}

fn scale(a: Rgb, k: f64) -> Rgb {
    [a[0] * k, a[1] * k, a[2] * k]
}

/// Fade toward the haze colour with distance as a fraction of the range.
fn haze(c: Rgb, frac: f64) -> Rgb {
    mix(c, HAZE, 0.85 * frac.clamp(0.0, 1.0))
}

fn put(rgb: &mut [u8], w: usize, x: usize, y: usize, c: [u8; 3]) {
    let i = (y * w + x) * 3;
    rgb[i..i + 3].copy_from_slice(&c);
}

fn fill(rgb: &mut [u8], width: u32, height: u32, rect: [u32; 4], v: u8) {
    let [x0, y0, x1, y1] = rect;
    let (x1, y1) = (x1.min(width), y1.min(height));
    for y in y0..y1 {
        let row = (y * width) as usize * 3;
        let (a, b) = (row + x0 as usize * 3, row + x1 as usize * 3);
        if a < b {
            rgb[a..b].fill(v);
        }
    }
}

/// Draw the counter strip and the decimal counter (layout in the module doc).
fn draw_counter(rgb: &mut [u8], width: u32, height: u32, counter: u32) {
    let cell = counter_cell(width);
    let bits = counter & ((1 << COUNTER_BITS) - 1);
    let parity = bits.count_ones() & 1;
    for k in 0..COUNTER_CELLS {
        let white = match k {
            0 => true,
            1 | 27 => false,
            26 => parity == 1,
            _ => (bits >> (COUNTER_BITS - 1 - (k - 2))) & 1 == 1,
        };
        let v = if white { 255 } else { 0 };
        fill(rgb, width, height, [k * cell, 0, (k + 1) * cell, cell], v);
    }
    // Decimal digits, most significant first, without allocating.
    let mut digits = [0u8; 10];
    let mut n = counter;
    let mut len = 0;
    loop {
        digits[len] = (n % 10) as u8;
        len += 1;
        n /= 10;
        if n == 0 {
            break;
        }
    }
    let s = (cell / 4).max(1);
    let y0 = cell;
    fill(
        rgb,
        width,
        height,
        [0, y0, (len as u32 * 4 + 1) * s, y0 + 7 * s],
        0,
    );
    for (i, &d) in digits[..len].iter().rev().enumerate() {
        let x0 = s + i as u32 * 4 * s;
        for (r, bits) in FONT[d as usize].iter().enumerate() {
            for c in 0..3 {
                if (bits >> (2 - c)) & 1 == 1 {
                    let (x, y) = (x0 + c * s, y0 + s + r as u32 * s);
                    fill(rgb, width, height, [x, y, x + s, y + s], 255);
                }
            }
        }
    }
}

/// The counter's 24 low bits read back from an RGB8 frame, or `None` if the
/// guards or the parity do not check (layout in the module doc).
pub fn read_counter(rgb: &[u8], width: u32, height: u32) -> Option<u32> {
    let cell = counter_cell(width);
    if cell < 2 || height < cell || rgb.len() < width as usize * height as usize * 3 {
        return None;
    }
    let r = (cell / 4).max(1);
    let bit = |k: u32| {
        let (cx, cy) = (k * cell + cell / 2, cell / 2);
        let mut sum = 0u32;
        let mut n = 0u32;
        for y in cy - r..cy + r {
            for x in cx - r..cx + r {
                let i = (y * width + x) as usize * 3;
                let (rr, g, b) = (rgb[i] as u32, rgb[i + 1] as u32, rgb[i + 2] as u32);
                sum += 299 * rr + 587 * g + 114 * b;
                n += 1;
            }
        }
        sum / n >= 128 * 1000
    };
    if !bit(0) || bit(1) || bit(27) {
        return None;
    }
    let mut value = 0u32;
    for k in 2..2 + COUNTER_BITS {
        value = (value << 1) | bit(k) as u32;
    }
    let parity = bit(26) as u32;
    (value.count_ones() + parity)
        .is_multiple_of(2)
        .then_some(value)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::scene::Scene;
    use rand::{Rng, SeedableRng};

    fn decode(jpeg: &[u8]) -> (Vec<u8>, u32, u32) {
        let mut d = zune_jpeg::JpegDecoder::new(std::io::Cursor::new(jpeg));
        let px = d.decode().unwrap();
        let info = d.info().unwrap();
        (px, info.width as u32, info.height as u32)
    }

    fn pixel(rgb: &[u8], w: u32, x: u32, y: u32) -> [i32; 3] {
        let i = (y * w + x) as usize * 3;
        [rgb[i] as i32, rgb[i + 1] as i32, rgb[i + 2] as i32]
    }

    fn is_sky(c: [i32; 3]) -> bool {
        c[2] > c[0] + 25
    }
    fn is_box(c: [i32; 3]) -> bool {
        c[0] > c[2] + 80
    }
    fn is_wall(c: [i32; 3]) -> bool {
        (c[0] - c[2]).abs() < 40 && c[0] > 120
    }
    fn is_floor(c: [i32; 3]) -> bool {
        c[0] > c[2] + 10 && c[0] < c[2] + 70
    }

    #[test]
    fn fast_floor_is_floor() {
        for x in [-2.5, -2.0, -1e-9, 0.0, 0.3, 1.0, 7.99, -1e6 - 0.5] {
            assert_eq!(floor(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn params_are_validated_with_clear_messages() {
        assert!(CameraParams::default().validate().is_ok());
        let bad = |p: CameraParams| Camera::new(p).unwrap_err().to_string();
        let d = CameraParams::default();
        assert!(bad(CameraParams { width: 328, ..d }).contains("multiples of 16"));
        assert!(bad(CameraParams { width: 144, ..d }).contains("160..=1280"));
        assert!(bad(CameraParams { height: 976, ..d }).contains("120..=960"));
        assert!(bad(CameraParams { quality: 0, ..d }).contains("1..=100"));
        assert!(bad(CameraParams { quality: 101, ..d }).contains("quality"));
        for fov in [0.0, -1.0, std::f64::consts::PI, f64::NAN] {
            assert!(bad(CameraParams { hfov_rad: fov, ..d }).contains("field of view"));
        }
        let e = bad(CameraParams {
            mount_height_m: f64::INFINITY,
            ..d
        });
        assert!(e.contains("mount_height_m"), "{e}");
        assert!(
            Camera::new(CameraParams {
                width: 1280,
                height: 960,
                quality: 100,
                ..d
            })
            .is_ok()
        );
        assert!(
            Camera::new(CameraParams {
                width: 160,
                height: 128,
                quality: 1,
                ..d
            })
            .is_ok()
        );
    }

    #[test]
    fn start_pose_sees_sky_far_wall_and_floor() {
        let scene = Scene::indoor();
        let segs = scene.segments();
        let mut cam = Camera::new(CameraParams::default()).unwrap();
        let rgb = cam
            .render(&segs, scene.walls.len(), scene.start, 0)
            .to_vec();
        let (w, h) = (320, 240);
        // The far wall (x = 14 m) straddles the horizon at the centre.
        assert!(is_wall(pixel(&rgb, w, w / 2, h / 2 - 1)));
        // Sky up right (clear of the counter), floor along the bottom.
        assert!(is_sky(pixel(&rgb, w, w - 1, 10)));
        assert!(is_sky(pixel(&rgb, w, w / 2, h / 4)));
        for x in (0..w).step_by(7) {
            assert!(is_floor(pixel(&rgb, w, x, h - 1)), "x {x}");
        }
        // The floor checker shows near the car: both tile shades in the bottom row.
        let lums: Vec<i32> = (0..w).map(|x| pixel(&rgb, w, x, h - 1)[0]).collect();
        let (lo, hi) = (lums.iter().min().unwrap(), lums.iter().max().unwrap());
        assert!(hi - lo > 30, "{lo}..{hi}");
    }

    #[test]
    fn a_near_wall_fills_the_centre_column_around_the_horizon() {
        let scene = Scene::indoor();
        let segs = scene.segments();
        let mut cam = Camera::new(CameraParams::default()).unwrap();
        let rgb = cam.render(&segs, scene.walls.len(), [11.0, 0.0, 0.0], 0);
        // 3 m from the wall: it spans rows 120 − 160·0.35/3 ≈ 101 to 120 + 8 = 128.
        for y in 103..126 {
            assert!(is_wall(pixel(rgb, 320, 160, y)), "row {y}");
        }
        assert!(is_sky(pixel(rgb, 320, 160, 95)));
        assert!(is_floor(pixel(rgb, 320, 160, 132)));
    }

    #[test]
    fn a_box_ahead_is_box_coloured_with_the_wall_above_it() {
        let scene = Scene::indoor();
        let segs = scene.segments();
        let mut cam = Camera::new(CameraParams::default()).unwrap();
        // The pillar at (3, −5.5), 0.6 m square, 2.2 m ahead facing −y.
        let rgb = cam.render(
            &segs,
            scene.walls.len(),
            [3.0, -3.0, -std::f64::consts::FRAC_PI_2],
            0,
        );
        assert!(is_box(pixel(rgb, 320, 160, 120)));
        let top = 120.0 - 160.0 * (BOX_HEIGHT_M - 0.15) / 2.2;
        assert!(is_box(pixel(rgb, 320, 160, top as u32 + 2)));
        assert!(!is_box(pixel(rgb, 320, 160, top as u32 - 2)));
        // The pillar is narrow: beside it, no box colour.
        assert!(!is_box(pixel(rgb, 320, 60, 120)));

        // A 0.5 m wall 3 m ahead rises above a 0.3 m box 1.7 m ahead: the
        // wall's top at row 120 − 160·0.35/3 ≈ 101, the box's at 120 − 160·0.15/1.7 ≈ 106.
        let scene = Scene {
            walls: vec![[3.0, -2.0, 3.0, 2.0]],
            boxes: vec![[2.0, 0.0, 0.6, 0.6, 0.0]],
            ..Scene::from_toml("").unwrap()
        };
        let rgb = cam.render(&scene.segments(), 1, [0.0; 3], 0);
        assert!(is_sky(pixel(rgb, 320, 160, 99)));
        assert!(is_wall(pixel(rgb, 320, 160, 103)));
        assert!(is_box(pixel(rgb, 320, 160, 108)));
        assert!(is_box(pixel(rgb, 320, 160, 132)));
        assert!(is_floor(pixel(rgb, 320, 160, 136)));
    }

    #[test]
    fn the_counter_survives_jpeg_at_every_size_and_quality() {
        let scene = Scene::indoor();
        let segs = scene.segments();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut values = vec![0, 1, 2, 0xABCDEF, 0x800000, (1 << 24) - 1, 1 << 24];
        values.extend((0..20).map(|_| rng.random::<u32>()));
        for (w, h) in [(320, 240), (640, 480)] {
            for q in [30, 50, 75, 95] {
                let mut cam = Camera::new(CameraParams {
                    width: w,
                    height: h,
                    quality: q,
                    ..CameraParams::default()
                })
                .unwrap();
                for (i, &v) in values.iter().enumerate() {
                    let pose = [i as f64 * 0.3 - 3.0, 0.5, i as f64];
                    let jpeg = cam.capture(&segs, scene.walls.len(), pose, v).unwrap();
                    assert_eq!(&jpeg[..2], &[0xFF, 0xD8]);
                    assert_eq!(&jpeg[jpeg.len() - 2..], &[0xFF, 0xD9]);
                    let (px, dw, dh) = decode(jpeg);
                    assert_eq!((dw, dh), (w, h));
                    assert_eq!(
                        read_counter(&px, w, h),
                        Some(v & 0xFF_FFFF),
                        "{w}×{h} q{q} {v:#x}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_strip_is_exact_in_the_raw_frame() {
        let mut cam = Camera::new(CameraParams::default()).unwrap();
        let rgb = cam.render(&[], 0, [0.0; 3], 0b1011);
        let cell = counter_cell(320);
        assert_eq!(cell, 8);
        let px = |k: u32| pixel(rgb, 320, k * cell + cell - 1, cell - 1);
        assert_eq!(px(0), [255; 3]);
        assert_eq!(px(1), [0; 3]);
        assert_eq!(px(21), [0; 3]); // bit 4
        assert_eq!(px(22), [255; 3]); // bit 3
        assert_eq!(px(23), [0; 3]);
        assert_eq!(px(24), [255; 3]);
        assert_eq!(px(25), [255; 3]); // bit 0
        assert_eq!(px(26), [255; 3]); // three ones: odd, parity white
        assert_eq!(px(27), [0; 3]);
        assert_eq!(read_counter(rgb, 320, 240), Some(11));
    }

    #[test]
    fn a_corrupted_strip_reads_as_none() {
        let mut cam = Camera::new(CameraParams::default()).unwrap();
        let rgb = cam.render(&[], 0, [0.0; 3], 0xABCDEF).to_vec();
        let cell = counter_cell(320);
        let flip = |k: u32| {
            let mut c = rgb.clone();
            let v = if read_bit(&c, k) { 0 } else { 255 };
            fill(&mut c, 320, 240, [k * cell, 0, (k + 1) * cell, cell], v);
            c
        };
        fn read_bit(c: &[u8], k: u32) -> bool {
            c[(k * 8 + 4) as usize * 3] > 128
        }
        assert_eq!(read_counter(&rgb, 320, 240), Some(0xABCDEF));
        // Any one bit flipped breaks the parity; any guard flipped, the guards.
        for k in 0..COUNTER_CELLS {
            assert_eq!(read_counter(&flip(k), 320, 240), None, "cell {k}");
        }
        // A blank picture, or one too short, is not a counter.
        assert_eq!(read_counter(&vec![128; 320 * 240 * 3], 320, 240), None);
        assert_eq!(read_counter(&rgb[..100], 320, 240), None);
    }
}
