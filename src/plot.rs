//! PNG plots with plotters' bitmap backend and an embedded font, so they render on a fresh
//! machine without system fonts.

use std::path::Path;
use std::sync::Once;

use anyhow::{Context, Result};
use plotters::prelude::*;

const FONT: &str = "sans-serif";
static REGISTER_FONT: Once = Once::new();

fn ensure_font() {
    REGISTER_FONT.call_once(|| {
        // Hack ships inside the crate: no system font lookup needed.
        let bytes = epaint_default_fonts::HACK_REGULAR;
        for style in [FontStyle::Normal, FontStyle::Bold] {
            plotters::style::register_font(FONT, style, bytes)
                .map_err(|_| ())
                .expect("embedded font parses");
        }
    });
}

/// A polyline to draw in a panel.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    pub color: RGBColor,
}

impl Series {
    /// Two pixels, or one for dense series: plotters draws a wide polyline's near-vertical
    /// segments as spikes that overshoot the chart (seen on training curves of 1,000+ episodes).
    fn line_width(&self) -> u32 {
        if self.points.len() > 400 { 1 } else { 2 }
    }
}

/// A horizontal reference line (a termination bound, say).
pub struct HLine {
    pub y: f64,
    pub color: RGBColor,
}

/// One chart in a grid of panels.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub hlines: Vec<HLine>,
    pub log_y: bool,
}

impl Panel {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            hlines: Vec::new(),
            log_y: false,
        }
    }

    pub fn series(
        mut self,
        label: impl Into<String>,
        points: Vec<(f64, f64)>,
        color: RGBColor,
    ) -> Self {
        self.series.push(Series {
            label: label.into(),
            points,
            color,
        });
        self
    }

    pub fn hline(mut self, y: f64, color: RGBColor) -> Self {
        self.hlines.push(HLine { y, color });
        self
    }

    pub fn log_y(mut self) -> Self {
        self.log_y = true;
        self
    }

    fn bounds(&self) -> ((f64, f64), (f64, f64)) {
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.points.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for &(x, y) in pts {
            if self.log_y && y <= 0.0 {
                continue;
            }
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        for h in &self.hlines {
            y0 = y0.min(h.y);
            y1 = y1.max(h.y);
        }
        if x0 > x1 {
            (x0, x1) = (0.0, 1.0);
        }
        if y0 > y1 {
            (y0, y1) = (if self.log_y { 1e-3 } else { 0.0 }, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        if y1 - y0 < 1e-12 {
            y1 = y0 + 1.0;
        }
        let pad = if self.log_y { 0.0 } else { 0.05 * (y1 - y0) };
        ((x0, x1), (y0 - pad, y1 + pad))
    }
}

type Canvas<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// Draws a white `size` canvas with `draw` in memory, then writes it as a PNG atomically (a
/// crash mid-write leaves the old plot).
fn render_png(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Canvas) -> Result<(), Box<dyn std::error::Error>>,
) -> Result<()> {
    let mut rgb = vec![0u8; size.0 as usize * size.1 as usize * 3];
    {
        // The backend borrows the buffer until it is dropped.
        let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
        let drawn = (|| -> Result<(), Box<dyn std::error::Error>> {
            root.fill(&WHITE)?;
            draw(&root)?;
            root.present()?;
            Ok(())
        })();
        drawn
            .map_err(|e| anyhow::anyhow!("{e}"))
            .with_context(|| format!("cannot draw {}", path.display()))?;
    }
    let (w, h) = size;
    let img = image::RgbImage::from_raw(w, h, rgb).context("the plot buffer has the wrong size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .with_context(|| format!("cannot encode {}", path.display()))?;
    crate::atomic_file::write(path, png)
}

/// Draws `panels` in a grid of `cols` columns into a PNG.
pub fn panels_png(
    path: &Path,
    title: &str,
    panels: &[Panel],
    cols: usize,
    panel_size: (u32, u32),
) -> Result<()> {
    ensure_font();
    let rows = panels.len().div_ceil(cols.max(1));
    let size = (panel_size.0 * cols as u32, panel_size.1 * rows as u32 + 40);
    render_png(path, size, |root| {
        let root = root.titled(title, (FONT, 24))?;
        let areas = root.split_evenly((rows, cols));
        for (panel, area) in panels.iter().zip(areas.iter()) {
            let ((x0, x1), (y0, y1)) = panel.bounds();
            let mut builder = ChartBuilder::on(area);
            builder
                .caption(&panel.title, (FONT, 18))
                .margin(10)
                .x_label_area_size(36)
                .y_label_area_size(60);
            if panel.log_y {
                let mut chart = builder.build_cartesian_2d(x0..x1, (y0..y1).log_scale())?;
                chart
                    .configure_mesh()
                    .x_desc(&panel.x_label)
                    .y_desc(&panel.y_label)
                    .label_style((FONT, 13))
                    .draw()?;
                for s in &panel.series {
                    let pts = s.points.iter().copied().filter(|p| p.1 > 0.0);
                    chart
                        .draw_series(LineSeries::new(pts, s.color.stroke_width(s.line_width())))?
                        .label(&s.label)
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], s.color.stroke_width(2))
                        });
                }
                chart
                    .configure_series_labels()
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .label_font((FONT, 13))
                    .draw()?;
            } else {
                let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
                chart
                    .configure_mesh()
                    .x_desc(&panel.x_label)
                    .y_desc(&panel.y_label)
                    .label_style((FONT, 13))
                    .draw()?;
                for h in &panel.hlines {
                    let c = h.color;
                    chart.draw_series(LineSeries::new(
                        vec![(x0, h.y), (x1, h.y)],
                        c.stroke_width(1),
                    ))?;
                }
                for s in &panel.series {
                    chart
                        .draw_series(LineSeries::new(
                            s.points.iter().copied(),
                            s.color.stroke_width(s.line_width()),
                        ))?
                        .label(&s.label)
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 18, y)], s.color.stroke_width(2))
                        });
                }
                if panel.series.iter().any(|s| !s.label.is_empty()) {
                    chart
                        .configure_series_labels()
                        .background_style(WHITE.mix(0.8))
                        .border_style(BLACK)
                        .label_font((FONT, 13))
                        .draw()?;
                }
            }
        }
        Ok(())
    })
}

/// A histogram panel: bin counts over `[lo, hi]`.
pub struct Histogram {
    pub title: String,
    pub lo: f64,
    pub hi: f64,
    pub counts: Vec<u64>,
}

/// Draws histograms side by side into a PNG.
pub fn histograms_png(path: &Path, title: &str, hists: &[Histogram], cols: usize) -> Result<()> {
    ensure_font();
    let rows = hists.len().div_ceil(cols.max(1));
    let size = (400 * cols as u32, 300 * rows as u32 + 40);
    render_png(path, size, |root| {
        let root = root.titled(title, (FONT, 22))?;
        for (h, area) in hists.iter().zip(root.split_evenly((rows, cols)).iter()) {
            let max = h.counts.iter().copied().max().unwrap_or(1).max(1) as f64;
            let width = (h.hi - h.lo) / h.counts.len().max(1) as f64;
            let mut chart = ChartBuilder::on(area)
                .caption(&h.title, (FONT, 18))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(h.lo..h.hi, 0.0..max * 1.05)?;
            chart
                .configure_mesh()
                .label_style((FONT, 12))
                .y_desc("windows")
                .draw()?;
            chart.draw_series(h.counts.iter().enumerate().map(|(i, &c)| {
                let x = h.lo + i as f64 * width;
                Rectangle::new([(x, 0.0), (x + width, c as f64)], BLUE.mix(0.6).filled())
            }))?;
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plot_is_a_png_of_its_size_written_in_one_piece() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        let panel = || {
            let points = (0..50).map(|i| (i as f64, 1.0 / (1.0 + i as f64)));
            Panel::new("loss", "epoch", "MSE").series("train", points.collect(), BLUE)
        };
        panels_png(&path, "a run", &[panel(), panel()], 2, (300, 200)).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (600, 240));
        assert!(
            img.pixels().any(|p| p.0 != [255, 255, 255]),
            "something was drawn"
        );
        // Nothing but the plot is left beside it.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, ["loss.png"]);
    }
}
