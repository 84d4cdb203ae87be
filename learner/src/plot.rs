//! The run report's pictures as PNG: line plots with a title, axis names with units and a legend,
//! bands (mean ± 2σ), several panels to a figure.
//!
//! Drawn with `plotters` into an RGB buffer (its bitmap backend), text set in DejaVu Sans (shipped
//! in `learner/assets`, registered for `ab_glyph`, so no system font library is needed), encoded
//! with `png`.

use std::sync::Once;

use plotters::coord::Shift;
use plotters::coord::ranged1d::{Ranged, ValueFormatter};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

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

/// Black, for targets and references.
pub const BLACK_RGB: Rgb = [0, 0, 0];

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// A solid line through the points.
    Line,
    /// A dashed line (targets, reference values).
    Dashed,
    /// A marker at each point.
    Markers,
}

/// One series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Its legend entry (none: not in the legend).
    pub label: Option<String>,
    /// Points `(x, y)`; non-finite points (and non-positive ones on a log axis) are skipped.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: Rgb,
    /// Line, dashed line or markers.
    pub style: Style,
}

impl Series {
    /// A solid line with a legend entry.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>, color: Rgb) -> Self {
        Self {
            label: Some(label.into()),
            points,
            color,
            style: Style::Line,
        }
    }

    /// A dashed line with a legend entry.
    pub fn dashed(label: impl Into<String>, points: Vec<(f64, f64)>, color: Rgb) -> Self {
        Self {
            style: Style::Dashed,
            ..Self::line(label, points, color)
        }
    }
}

/// A shaded band between two curves sampled at the same `x` (e.g. mean ± 2σ).
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    /// Its legend entry.
    pub label: Option<String>,
    /// The abscissae.
    pub x: Vec<f64>,
    /// The lower curve, one value per `x`.
    pub lower: Vec<f64>,
    /// The upper curve, one value per `x`.
    pub upper: Vec<f64>,
    /// Colour (drawn translucent).
    pub color: Rgb,
}

/// One panel: axes, title, series and bands.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Plot {
    /// The title above the panel.
    pub title: String,
    /// The x axis's name with its unit, e.g. `time [s]`.
    pub x_label: String,
    /// The y axis's name with its unit.
    pub y_label: String,
    /// Log-10 y axis.
    pub log_y: bool,
    /// The x values are whole numbers (iterations): ticks only there.
    pub integer_x: bool,
    /// No legend in this panel (the panels of a figure share the first one's).
    pub hide_legend: bool,
    /// Bands, drawn first.
    pub bands: Vec<Band>,
    /// Series, drawn over the bands.
    pub series: Vec<Series>,
}

/// A picture of one or more panels in a grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// Width [px].
    pub width: u32,
    /// Height [px].
    pub height: u32,
    /// A title over all panels (for several panels).
    pub title: Option<String>,
    /// Panels per row.
    pub columns: usize,
    /// The panels, row by row.
    pub panels: Vec<Plot>,
}

/// Why a picture could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// Drawing failed.
    #[error("drawing the plot: {0}")]
    Draw(String),
    /// PNG encoding failed.
    #[error("encoding the PNG: {0}")]
    Png(#[from] png::EncodingError),
}

const FONT: &str = "sans-serif";
static FONT_ONCE: Once = Once::new();

fn register_font() {
    FONT_ONCE.call_once(|| {
        // A font that does not parse would show as missing text, not as a failure; it is a
        // fixed file, tested by every plot test.
        let _ = plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        );
    });
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

fn draw_err(e: impl std::fmt::Display) -> PlotError {
    PlotError::Draw(e.to_string())
}

/// A tick label: short, without trailing zeros.
fn label(v: f64) -> String {
    let a = v.abs();
    // A tick at zero reached by float steps (-6e-17).
    if a < 1e-12 {
        "0".to_string()
    } else if a != 0.0 && !(1e-3..1e5).contains(&a) {
        format!("{v:.0e}")
    } else if a >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

impl Plot {
    fn keep(&self, (x, y): (f64, f64)) -> bool {
        x.is_finite() && y.is_finite() && (!self.log_y || y > 0.0)
    }

    /// The data's ranges, padded; a unit range where there is no data.
    fn bounds(&self) -> (f64, f64, f64, f64) {
        let band_pts = self.bands.iter().flat_map(|b| {
            b.x.iter()
                .zip(&b.lower)
                .chain(b.x.iter().zip(&b.upper))
                .map(|(x, y)| (*x, *y))
        });
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .chain(band_pts)
            .filter(|p| self.keep(*p));
        let (mut x0, mut x1, mut y0, mut y1) = pts.fold(
            (
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::INFINITY,
                f64::NEG_INFINITY,
            ),
            |(a, b, c, d), (x, y)| (a.min(x), b.max(x), c.min(y), d.max(y)),
        );
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, if self.log_y { 0.1 } else { 0.0 }, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x0 -= 0.5;
            x1 += 0.5;
        }
        if self.log_y {
            if y1 / y0 < 1.0 + 1e-9 {
                y0 /= 2.0;
                y1 *= 2.0;
            }
            let pad = (y1 / y0).powf(0.05);
            (x0, x1, y0 / pad, y1 * pad)
        } else {
            if y1 - y0 < 1e-12 * y0.abs().max(1.0) {
                y0 -= 0.5 * y0.abs().max(1.0);
                y1 += 0.5 * y1.abs().max(1.0);
            }
            let pad = 0.05 * (y1 - y0);
            (x0, x1, y0 - pad, y1 + pad)
        }
    }

    fn draw<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<(), PlotError> {
        let (x0, x1, y0, y1) = self.bounds();
        let mut b = ChartBuilder::on(area);
        b.caption(&self.title, (FONT, 17))
            .margin(10)
            .x_label_area_size(42)
            .y_label_area_size(62);
        if self.log_y {
            let mut chart = b
                .build_cartesian_2d(x0..x1, (y0..y1).log_scale())
                .map_err(draw_err)?;
            self.fill(&mut chart)
        } else {
            let mut chart = b.build_cartesian_2d(x0..x1, y0..y1).map_err(draw_err)?;
            self.fill(&mut chart)
        }
    }

    fn fill<'a, DB, Y>(
        &self,
        chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, Y>>,
    ) -> Result<(), PlotError>
    where
        DB: DrawingBackend + 'a,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        let integer_x = self.integer_x;
        let x_label = move |v: &f64| {
            if integer_x && (v - v.round()).abs() > 1e-9 {
                String::new()
            } else {
                label(*v)
            }
        };
        // On a log axis only 1, 2 and 5 times a power of ten are labelled (the others crowd).
        let log_y = self.log_y;
        let y_label = move |v: &f64| {
            if log_y && *v > 0.0 {
                let m = v / 10f64.powf(v.log10().floor());
                if ![1.0, 2.0, 5.0, 10.0]
                    .iter()
                    .any(|k| (m - k).abs() < 1e-6 * k)
                {
                    return String::new();
                }
            }
            label(*v)
        };
        let (x0, x1) = {
            let r = chart.x_range();
            (r.start, r.end)
        };
        let x_ticks = if integer_x {
            ((x1 - x0).round() as usize + 1).clamp(2, 11)
        } else {
            10
        };
        chart
            .configure_mesh()
            .x_desc(&self.x_label)
            .y_desc(&self.y_label)
            .x_labels(x_ticks)
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label)
            .label_style((FONT, 13))
            .axis_desc_style((FONT, 14))
            .light_line_style(RGBColor(238, 238, 238))
            .bold_line_style(RGBColor(215, 215, 215))
            .draw()
            .map_err(draw_err)?;
        let mut legend = false;
        for band in &self.bands {
            let upper = band.x.iter().zip(&band.upper);
            let lower = band.x.iter().zip(&band.lower).rev();
            let poly: Vec<(f64, f64)> = upper
                .chain(lower)
                .map(|(x, y)| (*x, *y))
                .filter(|p| self.keep(*p))
                .collect();
            let fill = rgb(band.color).mix(0.22).filled();
            let ann = chart
                .draw_series(std::iter::once(Polygon::new(poly, fill)))
                .map_err(draw_err)?;
            if let Some(l) = &band.label {
                legend = true;
                ann.label(l.as_str())
                    .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 22, y + 6)], fill));
            }
        }
        for s in &self.series {
            let pts: Vec<(f64, f64)> = s.points.iter().copied().filter(|p| self.keep(*p)).collect();
            let c = rgb(s.color);
            let line = c.stroke_width(2);
            let ann = match s.style {
                Style::Line => chart.draw_series(LineSeries::new(pts, line)),
                Style::Dashed => chart.draw_series(DashedLineSeries::new(pts, 7, 5, line)),
                Style::Markers => {
                    chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, c.filled())))
                }
            }
            .map_err(draw_err)?;
            if let Some(l) = &s.label {
                legend = true;
                let ann = ann.label(l.as_str());
                if s.style == Style::Markers {
                    ann.legend(move |(x, y)| Circle::new((x + 11, y), 4, c.filled()));
                } else {
                    ann.legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 22, y)], line));
                }
            }
        }
        if legend && !self.hide_legend {
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .background_style(WHITE.mix(0.75))
                .border_style(RGBColor(160, 160, 160))
                .label_font((FONT, 13))
                .draw()
                .map_err(draw_err)?;
        }
        Ok(())
    }
}

impl Figure {
    /// A picture of one panel.
    pub fn single(width: u32, height: u32, plot: Plot) -> Self {
        Self {
            width,
            height,
            title: None,
            columns: 1,
            panels: vec![plot],
        }
    }

    /// Renders to RGB pixels, row by row.
    pub fn to_rgb(&self) -> Result<Vec<u8>, PlotError> {
        register_font();
        let (w, h) = (self.width.max(120), self.height.max(90));
        let mut px = vec![255u8; 3 * w as usize * h as usize];
        {
            let root = BitMapBackend::with_buffer(&mut px, (w, h)).into_drawing_area();
            root.fill(&WHITE).map_err(draw_err)?;
            let area = match &self.title {
                Some(t) => root.titled(t, (FONT, 20)).map_err(draw_err)?,
                None => root.clone(),
            };
            let cols = self.columns.max(1);
            let rows = self.panels.len().div_ceil(cols).max(1);
            for (panel, a) in self
                .panels
                .iter()
                .zip(area.split_evenly((rows, cols)).iter())
            {
                panel.draw(a)?;
            }
            root.present().map_err(draw_err)?;
        }
        Ok(px)
    }

    /// Renders to PNG bytes.
    pub fn to_png(&self) -> Result<Vec<u8>, PlotError> {
        let px = self.to_rgb()?;
        let (w, h) = (self.width.max(120), self.height.max(90));
        let mut out = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut out, w, h);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut writer = enc.write_header()?;
            writer.write_image_data(&px)?;
        }
        Ok(out)
    }

    /// Renders and writes to a file.
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        let bytes = self.to_png().map_err(std::io::Error::other)?;
        std::fs::write(path, bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode(bytes: Vec<u8>) -> (u32, u32, Vec<u8>) {
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut reader = dec.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut buf).unwrap();
        (info.width, info.height, buf)
    }

    fn curve() -> Plot {
        Plot {
            title: "Mean cost per iteration".into(),
            x_label: "iteration".into(),
            y_label: "cost".into(),
            log_y: true,
            bands: vec![],
            series: vec![Series::line(
                "condition 0",
                (0..10)
                    .map(|i| (i as f64, 1000.0 / (1.0 + i as f64)))
                    .collect(),
                PALETTE[1],
            )],
            ..Plot::default()
        }
    }

    #[test]
    fn renders_a_decodable_png_of_the_asked_size_with_the_series_colour() {
        let (w, h, px) = decode(Figure::single(560, 320, curve()).to_png().unwrap());
        assert_eq!((w, h), (560, 320));
        assert!(px.chunks(3).any(|c| c == PALETTE[1]), "the line is drawn");
    }

    #[test]
    fn text_is_drawn_so_the_title_row_has_dark_pixels() {
        let mut with = curve();
        let px_with = Figure::single(400, 240, with.clone()).to_rgb().unwrap();
        with.title = String::new();
        let px_without = Figure::single(400, 240, with).to_rgb().unwrap();
        // The top 24 rows hold the caption only.
        let dark = |px: &[u8]| {
            px[..3 * 400 * 24]
                .chunks(3)
                .filter(|c| c.iter().all(|v| *v < 100))
                .count()
        };
        assert!(dark(&px_with) > 50, "the title is set in the font");
        assert_eq!(dark(&px_without), 0);
    }

    #[test]
    fn a_band_and_a_grid_of_panels_render() {
        let x: Vec<f64> = (0..20).map(f64::from).collect();
        let band = Band {
            label: Some("mean ± 2σ".into()),
            x: x.clone(),
            lower: x.iter().map(|v| v.sin() - 0.5).collect(),
            upper: x.iter().map(|v| v.sin() + 0.5).collect(),
            color: PALETTE[0],
        };
        let panel = Plot {
            title: "joint 1".into(),
            x_label: "time [s]".into(),
            y_label: "q [rad]".into(),
            log_y: false,
            bands: vec![band],
            series: vec![Series::dashed(
                "target",
                vec![(0.0, 0.3), (19.0, 0.3)],
                BLACK_RGB,
            )],
            ..Plot::default()
        };
        let fig = Figure {
            width: 900,
            height: 600,
            title: Some("Joint positions".into()),
            columns: 3,
            panels: vec![panel; 6],
        };
        let (w, h, _) = decode(fig.to_png().unwrap());
        assert_eq!((w, h), (900, 600));
    }

    #[test]
    fn empty_and_degenerate_plots_still_render() {
        let empty = Plot::default();
        assert!(Figure::single(200, 120, empty).to_png().is_ok());
        let p = Plot {
            log_y: true,
            series: vec![Series {
                label: None,
                points: vec![(1.0, 0.0), (1.0, f64::NAN)],
                color: PALETTE[0],
                style: Style::Markers,
            }],
            ..Plot::default()
        };
        assert!(Figure::single(200, 120, p).to_png().is_ok());
    }

    #[test]
    fn tick_labels_are_short() {
        assert_eq!(label(0.25), "0.25");
        assert_eq!(label(150.0), "150");
        assert_eq!(label(1e-5), "1e-5");
        assert_eq!(label(-6e-17), "0");
    }
}
