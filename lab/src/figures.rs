//! The paper's Fig. 4–7 from `experiment all`'s analyses, as PNG and SVG:
//! panels of lines over the gait cycle (shaded ± SD) or over time.
use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

/// One line; `band` is ± SD around it (same length as `y`).
pub struct Series {
    pub name: String,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub band: Option<Vec<f64>>,
    pub color: usize,
    /// Points instead of a line (per-step values).
    pub points: bool,
}

pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
}

/// Writes `stem.png` and `stem.svg`, panels in `cols` columns.
pub fn draw(stem: &Path, panels: &[Panel], cols: usize) -> Result<(), String> {
    let rows = panels.len().div_ceil(cols.max(1));
    let size = (420 * cols as u32, 300 * rows as u32);
    let png = stem.with_extension("png");
    let svg = stem.with_extension("svg");
    draw_on(
        BitMapBackend::new(&png, size).into_drawing_area(),
        panels,
        cols,
    )
    .map_err(|e| format!("{}: {e}", png.display()))?;
    draw_on(
        SVGBackend::new(&svg, size).into_drawing_area(),
        panels,
        cols,
    )
    .map_err(|e| format!("{}: {e}", svg.display()))
}

fn range(panel: &Panel) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for s in &panel.series {
        for (i, (&x, &y)) in s.x.iter().zip(&s.y).enumerate() {
            let b = s.band.as_ref().map_or(0.0, |b| b[i]);
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y - b);
                y1 = y1.max(y + b);
            }
        }
    }
    if x0 > x1 {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = ((y1 - y0) * 0.08).max(1e-9);
    ((x0, x1.max(x0 + 1e-9)), (y0 - pad, y1 + pad))
}

fn draw_on<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    panels: &[Panel],
    cols: usize,
) -> Result<(), String>
where
    DB::ErrorType: 'static,
{
    let e = |x: DrawingAreaErrorKind<DB::ErrorType>| format!("{x:?}");
    root.fill(&WHITE).map_err(e)?;
    let rows = panels.len().div_ceil(cols.max(1));
    let areas = root.split_evenly((rows, cols.max(1)));
    for (panel, area) in panels.iter().zip(areas) {
        let ((x0, x1), (y0, y1)) = range(panel);
        let mut chart = ChartBuilder::on(&area)
            .caption(&panel.title, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(32)
            .y_label_area_size(52)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(&panel.x_label)
            .y_desc(&panel.y_label)
            .light_line_style(WHITE)
            .draw()
            .map_err(e)?;
        for s in &panel.series {
            let c = Palette99::pick(s.color).to_rgba();
            if let Some(b) = &s.band {
                let upper = s.x.iter().zip(&s.y).zip(b).map(|((&x, &y), &b)| (x, y + b));
                let lower: Vec<(f64, f64)> =
                    s.x.iter()
                        .zip(&s.y)
                        .zip(b)
                        .map(|((&x, &y), &b)| (x, y - b))
                        .collect();
                let poly: Vec<(f64, f64)> = upper.chain(lower.into_iter().rev()).collect();
                chart
                    .draw_series(std::iter::once(Polygon::new(poly, c.mix(0.2).filled())))
                    .map_err(e)?;
            }
            let pts: Vec<(f64, f64)> = s.x.iter().copied().zip(s.y.iter().copied()).collect();
            let ann = if s.points {
                chart
                    .draw_series(pts.iter().map(|&p| Circle::new(p, 3, c.filled())))
                    .map_err(e)?
            } else {
                chart
                    .draw_series(LineSeries::new(pts, c.stroke_width(2)))
                    .map_err(e)?
            };
            ann.label(s.name.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2))
            });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 11))
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
