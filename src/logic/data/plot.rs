//! `pdfactor extract --plot DIR`: one PNG per episode of the arm's joint speed over time with
//! the keyframes marked, so that a lab can check the keyframe rule on its own recordings at a
//! glance (a missed pause or a spurious one is visible as a gap or an extra line).
//!
//! What is drawn (time on x from the bag's first joint state, speed on y from 0 to the
//! episode's peak; ticks every second, labelled every 5 s; the peak in rad/s top left):
//! - blue: the largest arm-joint speed per frame (rad/s), as the keyframe rule sees it;
//! - grey horizontal: the rest threshold (`trigger.rest_velocity`);
//! - orange: the gripper opening, 0 (closed) at the bottom to 1 (open) at the top;
//! - vertical lines at the keyframes: green = rest, red = gripper change, black = last frame;
//!   dotted grey at the episode origin (the first observation);
//! - magenta ticks along the top: the expert's keyframe times when the bag records them (the
//!   instants the extracted keyframes are matched against).

use std::io::BufWriter;
use std::path::Path;

use thiserror::Error;

use super::keyframes::{frame_speeds, JointFrame, Keyframe, KeyframeReason};

pub const WIDTH: u32 = 960;
pub const HEIGHT: u32 = 320;
/// Plot area margins (px): left, right, top, bottom.
const MARGIN: (u32, u32, u32, u32) = (40, 12, 18, 26);

pub const BLUE: [u8; 3] = [31, 119, 180];
pub const ORANGE: [u8; 3] = [255, 127, 14];
pub const GREEN: [u8; 3] = [44, 160, 44];
pub const RED: [u8; 3] = [214, 39, 40];
pub const BLACK: [u8; 3] = [0, 0, 0];
pub const MAGENTA: [u8; 3] = [227, 0, 200];
const GREY: [u8; 3] = [150, 150, 150];
const AXIS: [u8; 3] = [60, 60, 60];

#[derive(Debug, Error)]
pub enum PlotError {
    #[error("cannot write {path}: {reason}")]
    Write { path: String, reason: String },
}

/// An RGB raster with the few primitives the plot needs.
pub struct Canvas {
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

impl Canvas {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, rgb: vec![255; (width * height * 3) as usize] }
    }

    pub fn pixel(&self, x: u32, y: u32) -> [u8; 3] {
        let i = ((y * self.width + x) * 3) as usize;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = ((y as u32 * self.width + x as u32) * 3) as usize;
            self.rgb[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Bresenham line, inclusive of both ends.
    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: [u8; 3]) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.put(x, y, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    fn vline(&mut self, x: i64, y0: i64, y1: i64, c: [u8; 3], dotted: bool) {
        for y in y0.min(y1)..=y0.max(y1) {
            if !dotted || y % 4 < 2 {
                self.put(x, y, c);
            }
        }
    }

    /// Text in a 3×5 pixel font scaled by 2 (digits, '.', '-', 's', '/', 'r', 'a', 'd').
    fn text(&mut self, x: i64, y: i64, s: &str, c: [u8; 3]) {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(rows) = glyph(ch) {
                for (r, bits) in rows.iter().enumerate() {
                    for col in 0..3 {
                        if bits & (0b100 >> col) != 0 {
                            for (ox, oy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                                self.put(cx + 2 * col + ox, y + 2 * r as i64 + oy, c);
                            }
                        }
                    }
                }
            }
            cx += 8;
        }
    }

    /// Encodes the canvas as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> Result<(), PlotError> {
        let err = |reason: String| PlotError::Write { path: path.display().to_string(), reason };
        let file = std::fs::File::create(path).map_err(|e| err(e.to_string()))?;
        let mut enc = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(|e| err(e.to_string()))?;
        w.write_image_data(&self.rgb).map_err(|e| err(e.to_string()))?;
        w.finish().map_err(|e| err(e.to_string()))
    }
}

fn glyph(c: char) -> Option<[u8; 5]> {
    Some(match c {
        '0' => [0b111, 0b101, 0b101, 0b101, 0b111],
        '1' => [0b010, 0b110, 0b010, 0b010, 0b111],
        '2' => [0b111, 0b001, 0b111, 0b100, 0b111],
        '3' => [0b111, 0b001, 0b111, 0b001, 0b111],
        '4' => [0b101, 0b101, 0b111, 0b001, 0b001],
        '5' => [0b111, 0b100, 0b111, 0b001, 0b111],
        '6' => [0b111, 0b100, 0b111, 0b101, 0b111],
        '7' => [0b111, 0b001, 0b010, 0b010, 0b010],
        '8' => [0b111, 0b101, 0b111, 0b101, 0b111],
        '9' => [0b111, 0b101, 0b111, 0b001, 0b111],
        '.' => [0b000, 0b000, 0b000, 0b000, 0b010],
        '-' => [0b000, 0b000, 0b111, 0b000, 0b000],
        '/' => [0b001, 0b001, 0b010, 0b100, 0b100],
        's' => [0b000, 0b111, 0b110, 0b011, 0b111],
        'r' => [0b000, 0b110, 0b101, 0b100, 0b100],
        'a' => [0b000, 0b011, 0b101, 0b101, 0b011],
        'd' => [0b001, 0b011, 0b101, 0b101, 0b011],
        ' ' => [0; 5],
        _ => return None,
    })
}

/// What one episode's plot shows.
pub struct EpisodePlot<'a> {
    pub frames: &'a [JointFrame],
    pub origin: usize,
    pub keyframes: &'a [Keyframe],
    /// Expert keyframe times (ns, the frames' clock), empty without an expert topic.
    pub expert_t_ns: &'a [i64],
    pub rest_velocity: f64,
}

/// Maps time (ns) and speed (rad/s) to pixels.
pub struct Axes {
    t0_ns: i64,
    span_ns: i64,
    v_max: f64,
}

impl Axes {
    pub fn x(&self, t_ns: i64) -> i64 {
        let w = (WIDTH - MARGIN.0 - MARGIN.1) as f64;
        MARGIN.0 as i64 + (((t_ns - self.t0_ns) as f64 / self.span_ns as f64) * w).round() as i64
    }

    pub fn y(&self, v: f64) -> i64 {
        let h = (HEIGHT - MARGIN.2 - MARGIN.3) as f64;
        let f = if v.is_finite() { (v / self.v_max).clamp(0.0, 1.0) } else { 1.0 };
        (HEIGHT - MARGIN.3) as i64 - (f * h).round() as i64
    }
}

/// Draws one episode (see the module docs); returns the canvas and its axes.
pub fn draw(p: &EpisodePlot<'_>) -> (Canvas, Axes) {
    let mut c = Canvas::new(WIDTH, HEIGHT);
    let speeds = frame_speeds(p.frames);
    let t0 = p.frames.first().map_or(0, |f| f.t_ns);
    let t1 = p.frames.last().map_or(1, |f| f.t_ns);
    let peak = speeds.iter().copied().filter(|v| v.is_finite()).fold(0.0f64, f64::max);
    let ax = Axes {
        t0_ns: t0,
        span_ns: (t1 - t0).max(1),
        v_max: peak.max(p.rest_velocity * 2.0).max(1e-6) * 1.05,
    };
    let (top, bottom) = (MARGIN.2 as i64, (HEIGHT - MARGIN.3) as i64);
    let (left, right) = (MARGIN.0 as i64, (WIDTH - MARGIN.1) as i64);

    // Axes, ticks every second, labels every 5 s.
    c.line((left, bottom), (right, bottom), AXIS);
    c.line((left, top), (left, bottom), AXIS);
    let mut s = 0i64;
    while t0 + s * 1_000_000_000 <= t1 {
        let x = ax.x(t0 + s * 1_000_000_000);
        let long = s % 5 == 0;
        c.vline(x, bottom, bottom + if long { 5 } else { 3 }, AXIS, false);
        if long {
            c.text(x - 3, bottom + 8, &format!("{s}"), AXIS);
        }
        s += 1;
    }
    c.text(right - 24, bottom + 8, "s", AXIS);
    c.text(2, 2, &format!("{:.2} rad/s", ax.v_max), AXIS);
    c.text(2, ax.y(0.0) - 5, "0", AXIS);

    // Rest threshold, origin, keyframes, expert times (under the curves).
    let yr = ax.y(p.rest_velocity);
    for x in (left..right).step_by(2) {
        c.put(x, yr, GREY);
    }
    if let Some(f) = p.frames.get(p.origin) {
        c.vline(ax.x(f.t_ns), top, bottom, GREY, true);
    }
    for k in p.keyframes {
        let col = match k.reason {
            KeyframeReason::Rest => GREEN,
            KeyframeReason::Gripper => RED,
            KeyframeReason::Last => BLACK,
        };
        let x = ax.x(k.t_ns);
        c.vline(x, top, bottom, col, false);
        c.vline(x + 1, top, bottom, col, false);
    }
    for &t in p.expert_t_ns {
        let x = ax.x(t);
        for dy in 0..8 {
            for dx in -(8 - dy) / 2..=(8 - dy) / 2 {
                c.put(x + dx, top - 8 + dy, MAGENTA);
            }
        }
    }

    // Gripper opening, then speed on top.
    let h = (bottom - top) as f64;
    let gy = |g: f32| bottom - (f64::from(g.clamp(0.0, 1.0)) * h).round() as i64;
    for w in p.frames.windows(2) {
        c.line(
            (ax.x(w[0].t_ns), gy(w[0].gripper_open)),
            (ax.x(w[1].t_ns), gy(w[1].gripper_open)),
            ORANGE,
        );
    }
    for (i, w) in p.frames.windows(2).enumerate() {
        c.line((ax.x(w[0].t_ns), ax.y(speeds[i])), (ax.x(w[1].t_ns), ax.y(speeds[i + 1])), BLUE);
    }
    (c, ax)
}

/// Draws and writes one episode's PNG.
pub fn write_episode_png(p: &EpisodePlot<'_>, path: &Path) -> Result<(), PlotError> {
    draw(p).0.write_png(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::logic::data::keyframes::{find_keyframes, KeyframeConfig};

    /// 125 Hz: rest 1 s, move 1 s at 0.5 rad/s, rest 1 s (gripper closes at 2.5 s), move 0.5 s, rest.
    fn stream() -> Vec<JointFrame> {
        let mut out = Vec::new();
        let mut q = [0.0; 6];
        for i in 0..500 {
            let t = i as f64 / 125.0;
            let v = if (1.0..2.0).contains(&t) || (3.0..3.5).contains(&t) { 0.5 } else { 0.0 };
            q[0] += v / 125.0;
            let mut qd = [0.0; 6];
            qd[0] = v;
            out.push(JointFrame {
                t_ns: (t * 1e9) as i64,
                q,
                qd: Some(qd),
                gripper_open: if t < 2.5 { 1.0 } else { 0.0 },
            });
        }
        out
    }

    fn column_has(c: &Canvas, x: i64, col: [u8; 3]) -> bool {
        (0..c.height).filter(|y| c.pixel(x as u32, *y) == col).count() > 50
    }

    #[test]
    fn keyframes_are_vertical_lines_in_their_colour_at_their_time() {
        let frames = stream();
        let k = find_keyframes(&frames, &KeyframeConfig::default());
        assert!(k.keyframes.iter().any(|k| k.reason == KeyframeReason::Rest));
        assert_eq!(k.keyframes.last().map(|k| k.reason), Some(KeyframeReason::Last));
        let experts = [frames[250].t_ns];
        let (c, ax) = draw(&EpisodePlot {
            frames: &frames,
            origin: k.origin,
            keyframes: &k.keyframes,
            expert_t_ns: &experts,
            rest_velocity: 0.02,
        });
        for kf in &k.keyframes {
            let want = match kf.reason {
                KeyframeReason::Rest => GREEN,
                KeyframeReason::Gripper => RED,
                KeyframeReason::Last => BLACK,
            };
            assert!(column_has(&c, ax.x(kf.t_ns), want), "keyframe at {} ns not drawn", kf.t_ns);
        }
        // The speed curve reaches the 0.5 rad/s plateau during the first motion, and is at the
        // bottom during the first rest.
        let x_move = ax.x(frames[190].t_ns) as u32;
        assert_eq!(c.pixel(x_move, ax.y(0.5) as u32), BLUE);
        let x_rest = ax.x(frames[60].t_ns) as u32;
        assert_eq!(c.pixel(x_rest, ax.y(0.0) as u32), BLUE);
        // The expert marker sits above the plot area at its time; no keyframe column is magenta.
        assert_eq!(c.pixel(ax.x(experts[0]) as u32, MARGIN.2 - 2), MAGENTA);
        // The gripper trace: open (top) before 2.5 s, closed (bottom) after.
        assert_eq!(c.pixel(ax.x(frames[100].t_ns) as u32 + 1, MARGIN.2), ORANGE);
    }

    #[test]
    fn png_round_trips_and_bad_paths_are_errors() {
        let frames = stream();
        let k = find_keyframes(&frames, &KeyframeConfig::default());
        let dir = std::env::temp_dir().join(format!("pdfactor_plot_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ep.png");
        let plot = EpisodePlot {
            frames: &frames,
            origin: k.origin,
            keyframes: &k.keyframes,
            expert_t_ns: &[],
            rest_velocity: 0.02,
        };
        write_episode_png(&plot, &path).unwrap();
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(
            (info.width, info.height, info.color_type),
            (WIDTH, HEIGHT, png::ColorType::Rgb)
        );
        assert_eq!(&buf[..info.buffer_size()], &draw(&plot).0.rgb[..]);
        let e =
            write_episode_png(&plot, &dir.join("missing").join("x.png")).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
