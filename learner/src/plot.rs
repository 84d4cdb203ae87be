//! Small line plots as PNG, for the run report.
//!
//! Deliberately minimal: axes with numeric tick labels (a built-in 3×5 digit font, so no font
//! files or system libraries are needed), one polyline or marker set per series, optional log-10
//! y axis. Titles, axis names and legends go in the Markdown report beside the picture, where text
//! renders properly.

use std::io::Write;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// Colours for successive series (colour-blind-friendly Okabe–Ito order).
pub const PALETTE: [Rgb; 7] = [
    [0, 114, 178],
    [213, 94, 0],
    [0, 158, 115],
    [204, 121, 167],
    [230, 159, 0],
    [86, 180, 233],
    [0, 0, 0],
];

/// One series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Points `(x, y)`; non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: Rgb,
    /// Draw markers at the points (otherwise a line through them).
    pub markers: bool,
}

/// A plot.
#[derive(Debug, Clone, PartialEq)]
pub struct Plot {
    /// Width [px].
    pub width: usize,
    /// Height [px].
    pub height: usize,
    /// Log-10 y axis (non-positive values are skipped).
    pub log_y: bool,
    /// The series.
    pub series: Vec<Series>,
}

// 3×5 glyphs for "0123456789.-e+", one row per u8 (3 low bits, MSB left).
const GLYPHS: [(char, [u8; 5]); 14] = [
    ('0', [7, 5, 5, 5, 7]),
    ('1', [2, 6, 2, 2, 7]),
    ('2', [7, 1, 7, 4, 7]),
    ('3', [7, 1, 7, 1, 7]),
    ('4', [5, 5, 7, 1, 1]),
    ('5', [7, 4, 7, 1, 7]),
    ('6', [7, 4, 7, 5, 7]),
    ('7', [7, 1, 1, 1, 1]),
    ('8', [7, 5, 7, 5, 7]),
    ('9', [7, 5, 7, 1, 7]),
    ('.', [0, 0, 0, 0, 2]),
    ('-', [0, 0, 7, 0, 0]),
    ('e', [0, 7, 7, 4, 7]),
    ('+', [0, 2, 7, 2, 0]),
];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = 3 * (y as usize * self.w + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }
    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.set(x, y, c);
            self.set(x, y + 1, c);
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
    fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb) {
        const SCALE: i64 = 2;
        for (k, ch) in s.chars().enumerate() {
            let Some((_, g)) = GLYPHS.iter().find(|(g, _)| *g == ch) else {
                continue;
            };
            for (r, row) in g.iter().enumerate() {
                for b in 0..3 {
                    if row & (4 >> b) != 0 {
                        for dy in 0..SCALE {
                            for dx in 0..SCALE {
                                self.set(
                                    x + k as i64 * 4 * SCALE + b * SCALE + dx,
                                    y + r as i64 * SCALE + dy,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

fn nice_ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    let span = (hi - lo).max(1e-12);
    let raw = span / n as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= n as f64)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + 1e-9 * step {
        out.push(if t.abs() < 1e-12 * step { 0.0 } else { t });
        t += step;
    }
    out
}

/// Log-axis ticks (as log10 values): 1, 2, 5 × 10^k in range, or only the powers of ten when
/// those would crowd.
fn log_ticks(lo: f64, hi: f64) -> Vec<f64> {
    let ks = lo.floor() as i32..=hi.ceil() as i32;
    let all: Vec<f64> = ks
        .clone()
        .flat_map(|k| [1.0f64, 2.0, 5.0].map(|m| (m * 10f64.powi(k)).log10()))
        .filter(|t| *t >= lo && *t <= hi)
        .collect();
    if all.len() <= 8 {
        all
    } else {
        ks.map(f64::from).filter(|t| *t >= lo && *t <= hi).collect()
    }
}

fn label(v: f64) -> String {
    let a = v.abs();
    if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

impl Plot {
    /// Renders to PNG bytes.
    pub fn to_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let (w, h) = (self.width.max(80), self.height.max(60));
        let mut cv = Canvas {
            w,
            h,
            px: vec![255; 3 * w * h],
        };
        let ty = |y: f64| {
            if self.log_y {
                if y > 0.0 { y.log10() } else { f64::NAN }
            } else {
                y
            }
        };
        let pts: Vec<(f64, f64)> = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().map(|&(x, y)| (x, ty(y))))
            .filter(|(x, y)| x.is_finite() && y.is_finite())
            .collect();
        let (mut x0, mut x1, mut y0, mut y1) = pts.iter().fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), &(x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)),
        );
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if y1 - y0 < 1e-12 * y0.abs().max(1.0) {
            y0 -= 0.5 * y0.abs().max(1.0);
            y1 += 0.5 * y1.abs().max(1.0);
        }
        let pad = 0.05 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let (left, right, top, bottom) = (70i64, 15i64, 15i64, 35i64);
        let (pw, ph) = (w as i64 - left - right, h as i64 - top - bottom);
        let map = |x: f64, y: f64| {
            (
                left + ((x - x0) / (x1 - x0) * pw as f64).round() as i64,
                top + ph - ((y - y0) / (y1 - y0) * ph as f64).round() as i64,
            )
        };
        let grey = [200, 200, 200];
        let black = [0, 0, 0];
        for t in nice_ticks(x0, x1, 6) {
            let (px, _) = map(t, y0);
            for y in top..top + ph {
                cv.set(px, y, grey);
            }
            let s = label(t);
            cv.text(px - 4 * s.len() as i64, top + ph + 8, &s, black);
        }
        let yt = if self.log_y {
            log_ticks(y0, y1)
        } else {
            nice_ticks(y0, y1, 6)
        };
        for t in yt.into_iter().filter(|t| *t >= y0 && *t <= y1) {
            let (_, py) = map(x0, t);
            for x in left..left + pw {
                cv.set(x, py, grey);
            }
            let s = if self.log_y {
                label(10f64.powf(t))
            } else {
                label(t)
            };
            cv.text(left - 8 - 8 * s.len() as i64, py - 5, &s, black);
        }
        cv.line((left, top), (left, top + ph), black);
        cv.line((left, top + ph), (left + pw, top + ph), black);
        for s in &self.series {
            let mapped: Vec<(i64, i64)> = s
                .points
                .iter()
                .map(|&(x, y)| (x, ty(y)))
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|(x, y)| map(x, y))
                .collect();
            if s.markers || mapped.len() == 1 {
                for &(x, y) in &mapped {
                    for d in -2..=2 {
                        cv.set(x + d, y, s.color);
                        cv.set(x, y + d, s.color);
                    }
                }
            }
            if !s.markers {
                for pair in mapped.windows(2) {
                    cv.line(pair[0], pair[1], s.color);
                }
            }
        }
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, w as u32, h as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut writer = enc.write_header()?;
            writer.write_image_data(&cv.px)?;
        }
        Ok(out)
    }

    /// Renders and writes to a file.
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        let bytes = self.to_png().map_err(std::io::Error::other)?;
        std::fs::File::create(path)?.write_all(&bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_a_decodable_png_with_the_series_colour() {
        let p = Plot {
            width: 320,
            height: 200,
            log_y: true,
            series: vec![Series {
                points: (0..10)
                    .map(|i| (i as f64, 1000.0 / (1.0 + i as f64)))
                    .collect(),
                color: PALETTE[1],
                markers: false,
            }],
        };
        let bytes = p.to_png().unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (320, 200));
        assert!(buf.chunks(3).any(|c| c == PALETTE[1]), "the line is drawn");
    }

    #[test]
    fn ticks_are_round_numbers() {
        assert_eq!(
            nice_ticks(0.0, 10.0, 5),
            vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]
        );
        assert_eq!(label(0.25), "0.25");
        assert_eq!(label(150.0), "150");
    }

    #[test]
    fn empty_and_degenerate_plots_still_render() {
        let p = Plot {
            width: 100,
            height: 80,
            log_y: false,
            series: vec![],
        };
        assert!(p.to_png().is_ok());
        let p = Plot {
            width: 100,
            height: 80,
            log_y: true,
            series: vec![Series {
                points: vec![(1.0, 0.0), (1.0, f64::NAN)],
                color: PALETTE[0],
                markers: true,
            }],
        };
        assert!(p.to_png().is_ok());
    }
}
