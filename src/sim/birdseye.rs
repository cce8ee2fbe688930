//! Bird's-eye PNG of clouds side by side (real beside simulated), coloured by height.

use std::path::Path;

use plotters::prelude::*;

use crate::cloud::PointCloud;

/// A failure drawing the picture.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[error("cannot draw {path}: {reason}")]
pub struct PlotError {
    pub path: String,
    pub reason: String,
}

/// Height (sensor frame) to colour: blue on the road (-2 m) through green to red at +3 m.
fn colour(z: f32) -> RGBColor {
    let t = ((z + 2.0) / 5.0).clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.5 {
        let u = t * 2.0;
        (0.0, u, 1.0 - u)
    } else {
        let u = (t - 0.5) * 2.0;
        (u, 1.0 - u, 0.0)
    };
    RGBColor((r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8)
}

/// Draws each (title, cloud) as a `size`-pixel square panel covering +-`half_extent` metres,
/// x (forward) up the page, y (left) to the left.
pub fn write_birdseye(
    path: &Path,
    panels: &[(&str, &PointCloud)],
    half_extent: f32,
    size: u32,
) -> Result<(), PlotError> {
    let err = |e: String| PlotError {
        path: path.display().to_string(),
        reason: e,
    };
    let text = crate::plot::ensure_font();
    let width = size * panels.len().max(1) as u32;
    let root = BitMapBackend::new(path, (width, size)).into_drawing_area();
    root.fill(&BLACK).map_err(|e| err(e.to_string()))?;
    let areas = root.split_evenly((1, panels.len().max(1)));
    for ((title, cloud), area) in panels.iter().zip(areas) {
        let mut order: Vec<usize> = (0..cloud.len()).collect();
        // Draw low points first so structures stay visible over the road.
        order.sort_by(|&a, &b| cloud.points[a][2].total_cmp(&cloud.points[b][2]));
        let scale = size as f32 / (2.0 * half_extent);
        for i in order {
            let p = cloud.points[i];
            let px = ((half_extent - p[1]) * scale) as i32;
            let py = ((half_extent - p[0]) * scale) as i32;
            if px >= 0 && py >= 0 && px < size as i32 && py < size as i32 {
                area.draw_pixel((px, py), &colour(p[2]))
                    .map_err(|e| err(e.to_string()))?;
            }
        }
        if text {
            area.draw_text(
                &format!("{title}: {} points", cloud.len()),
                &("sans-serif", 20).into_font().color(&WHITE),
                (10, 10),
            )
            .map_err(|e| err(e.to_string()))?;
        }
    }
    root.present().map_err(|e| err(e.to_string()))
}
