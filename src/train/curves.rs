use std::path::Path;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::plot::ensure_font;

/// Reads `log.jsonl` and writes `loss.png` and `loss.svg` beside it: the loss terms and mean
/// sigma against the step, and the validation repeatability where it was measured.
pub fn write_loss_curves(out: &Path) -> anyhow::Result<()> {
    write_curves(
        out,
        &[
            ("loss", "loss"),
            ("chamfer", "chamfer"),
            ("point_to_point", "point to point"),
            ("mean_sigma", "mean sigma"),
        ],
        ("val_repeatability", "validation repeatability"),
    )
}

/// [`write_loss_curves`] for any log: up to four `(key, label)` series on the left and one
/// validation series in [0, 1] on the right.
pub fn write_curves(
    out: &Path,
    keys: &[(&'static str, &'static str)],
    validation: (&str, &'static str),
) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(out.join("log.jsonl")).context("reading log.jsonl")?;
    let rows: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    if rows.is_empty() {
        return Ok(());
    }
    let series = |key: &str| -> Vec<(f64, f64)> {
        rows.iter()
            .filter_map(|r| Some((r["step"].as_f64()?, r[key].as_f64()?)))
            .collect()
    };
    let curves: Vec<Curve> = keys
        .iter()
        .zip([RED, BLUE, GREEN, MAGENTA])
        .map(|(&(key, label), color)| (label, series(key), color))
        .collect();
    let val = series(validation.0);
    let png = out.join("loss.png");
    let svg = out.join("loss.svg");
    draw(
        &BitMapBackend::new(&png, (1000, 500)).into_drawing_area(),
        &curves,
        (&val, validation.1),
    )?;
    draw(
        &SVGBackend::new(&svg, (1000, 500)).into_drawing_area(),
        &curves,
        (&val, validation.1),
    )?;
    Ok(())
}

type Curve = (&'static str, Vec<(f64, f64)>, RGBColor);

fn draw<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    curves: &[Curve],
    (val, caption): (&[(f64, f64)], &str),
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("plot: {e:?}");
    area.fill(&WHITE).map_err(err)?;
    let (left, right) = area.split_horizontally(620);
    let text = ensure_font();
    let max_step = curves
        .iter()
        .flat_map(|c| c.1.iter().map(|p| p.0))
        .fold(1.0, f64::max);
    // smoothed, so the trend shows through the per-step noise
    let smooth = |v: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let mut s = None;
        v.iter()
            .map(|&(x, y)| {
                let m = s.map_or(y, |p: f64| 0.97 * p + 0.03 * y);
                s = Some(m);
                (x, m)
            })
            .collect()
    };
    let smoothed: Vec<Vec<(f64, f64)>> = curves.iter().map(|c| smooth(&c.1)).collect();
    let hi = smoothed.iter().flatten().map(|p| p.1).fold(0.0, f64::max) * 1.1;
    let lo = smoothed.iter().flatten().map(|p| p.1).fold(0.0, f64::min);
    let mut b = ChartBuilder::on(&left);
    b.margin(10);
    if text {
        b.caption("training loss (smoothed)", ("sans-serif", 20))
            .x_label_area_size(30)
            .y_label_area_size(45);
    }
    let mut chart = b
        .build_cartesian_2d(0.0..max_step, lo..hi.max(lo + 1e-6))
        .map_err(err)?;
    if text {
        chart.configure_mesh().x_desc("step").draw().map_err(err)?;
    }
    for (c, s) in curves.iter().zip(&smoothed) {
        let series = chart
            .draw_series(LineSeries::new(s.iter().copied(), c.2.stroke_width(2)))
            .map_err(err)?;
        if text {
            let color = c.2;
            series
                .label(c.0)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
    }
    if text {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(err)?;
    }
    let mut b = ChartBuilder::on(&right);
    b.margin(10);
    if text {
        b.caption(caption, ("sans-serif", 20))
            .x_label_area_size(30)
            .y_label_area_size(45);
    }
    let mut chart = b.build_cartesian_2d(0.0..max_step, 0.0..1.0).map_err(err)?;
    if text {
        chart.configure_mesh().x_desc("step").draw().map_err(err)?;
    }
    chart
        .draw_series(LineSeries::new(val.iter().copied(), BLACK.stroke_width(2)))
        .map_err(err)?;
    chart
        .draw_series(val.iter().map(|&p| Circle::new(p, 3, BLACK.filled())))
        .map_err(err)?;
    area.present().map_err(err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_png_and_svg_from_a_log() {
        let dir = tempfile::tempdir().unwrap();
        let mut log = String::new();
        for step in 1..=50 {
            let mut r = serde_json::json!({"step": step, "loss": 3.0 / step as f64, "chamfer": 2.9 / step as f64,
                "point_to_point": 1.0, "mean_sigma": 0.5});
            if step % 10 == 0 {
                r["val_repeatability"] = (step as f64 / 100.0).into();
            }
            log += &format!("{r}\n");
        }
        std::fs::write(dir.path().join("log.jsonl"), log).unwrap();
        write_loss_curves(dir.path()).unwrap();
        let svg = std::fs::read_to_string(dir.path().join("loss.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("polyline"));
        let png = std::fs::read(dir.path().join("loss.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
