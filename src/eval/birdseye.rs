use std::path::Path;

use plotters::prelude::*;

use super::EvalError;
use crate::plot::ensure_font as text_available;

/// One panel of a bird's-eye rendering: a title and the keypoints to overlay.
#[derive(Debug, Clone)]
pub struct Panel {
    pub title: String,
    pub keypoints: Vec<[f32; 3]>,
}

/// Writes a PNG with one bird's-eye panel per entry of `panels` (up to three a row): the scan's
/// points within `range` metres of the sensor as pixels shaded by height, x (forward) up and
/// y (left) to the left, and the panel's keypoints as red rings. Titles only with the font.
pub fn render_birdseye(
    path: &Path,
    points: &[[f32; 3]],
    panels: &[Panel],
    range: f32,
    panel_px: u32,
) -> Result<(), EvalError> {
    let fail = |reason: String| EvalError::Plot {
        path: path.display().to_string(),
        reason,
    };
    if panels.is_empty() {
        return Err(fail("nothing to render".into()));
    }
    if !(range.is_finite() && range > 0.0) || panel_px < 16 {
        return Err(fail(format!(
            "range {range} m and panel size {panel_px} px are not drawable"
        )));
    }
    let text = text_available();
    let cols = panels.len().min(3);
    let rows = panels.len().div_ceil(cols);
    let root = BitMapBackend::new(path, (cols as u32 * panel_px, rows as u32 * panel_px))
        .into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(e.to_string()))?;
    let (z_lo, z_hi) = (-2.5f32, 2.0f32);
    let shade = |z: f32| {
        let t = ((z - z_lo) / (z_hi - z_lo)).clamp(0.0, 1.0);
        let g = (200.0 - 170.0 * t) as u8;
        RGBColor(g, g, g)
    };
    let in_range: Vec<&[f32; 3]> = points
        .iter()
        .filter(|p| p[0].abs() < range && p[1].abs() < range)
        .collect();
    for (area, panel) in root.split_evenly((rows, cols)).iter().zip(panels) {
        let mut builder = ChartBuilder::on(area);
        builder.margin(6);
        if text {
            builder.caption(&panel.title, ("sans-serif", 20));
        }
        let mut chart = builder
            .build_cartesian_2d(-range..range, -range..range)
            .map_err(|e| fail(e.to_string()))?;
        chart
            .draw_series(
                in_range
                    .iter()
                    .map(|p| Pixel::new((-p[1], p[0]), shade(p[2]))),
            )
            .map_err(|e| fail(e.to_string()))?;
        chart
            .draw_series(
                panel
                    .keypoints
                    .iter()
                    .filter(|p| p[0].abs() < range && p[1].abs() < range)
                    .map(|p| Circle::new((-p[1], p[0]), 4, RED.stroke_width(2))),
            )
            .map_err(|e| fail(e.to_string()))?;
    }
    root.present().map_err(|e| fail(e.to_string()))?;
    Ok(())
}
