use std::path::{Path, PathBuf};

use plotters::coord::Shift;
use plotters::prelude::*;

use super::EvalError;
use super::multiseed::{SeedCurve, SeedsReport};
use super::report::{Curve, EvalReport};
use crate::plot::ensure_font as text_available;

/// One detector's line: per sweep value x, the repeatability and optionally an error bar
/// (low, high).
struct Series {
    detector: String,
    points: Vec<SeriesPoint>,
}

/// (x, repeatability, error bar (low, high)).
type SeriesPoint = (f64, f64, Option<(f64, f64)>);

fn plain(curves: &[Curve]) -> Vec<Series> {
    curves
        .iter()
        .map(|c| Series {
            detector: c.detector.clone(),
            points: c
                .points
                .iter()
                .map(|p| (p.x, p.repeatability, None))
                .collect(),
        })
        .collect()
}

/// Mean over seeds with a bar of one sample standard deviation either side (clipped to
/// [0, 1]); no bar for a single seed.
fn with_bars(curves: &[SeedCurve]) -> Vec<Series> {
    curves
        .iter()
        .map(|c| Series {
            detector: c.detector.clone(),
            points: c
                .points
                .iter()
                .map(|p| {
                    let r = p.repeatability;
                    let bar =
                        (r.n > 1).then(|| ((r.mean - r.std).max(0.0), (r.mean + r.std).min(1.0)));
                    (p.x, r.mean, bar)
                })
                .collect(),
        })
        .collect()
}

/// One figure in the style of the paper's Fig. 4-6: repeatability against a sweep, a line
/// with markers per detector.
struct Figure<'a> {
    stem: &'a str,
    title: &'a str,
    x_label: &'a str,
    y_label: &'a str,
    curves: Vec<Series>,
    /// Plot x on a logarithmic axis of this base (2 for keypoint counts 4 ... 512, 10 for
    /// RANSAC caps 100 ... 10,000).
    log_x: Option<f64>,
}

const SIZE: (u32, u32) = (800, 560);

/// Writes the three figures as PNG and SVG into `dir`; text (titles, axes, legend) only when
/// the font is available, so a machine without it still gets the curves.
pub fn write_plots(report: &EvalReport, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    write_plots_with(report, dir, text_available())
}

/// As [`write_plots`], with text drawn only when `text` is true.
pub fn write_plots_with(
    report: &EvalReport,
    dir: &Path,
    text: bool,
) -> Result<Vec<PathBuf>, EvalError> {
    let sweeps = [
        plain(&report.by_keypoints),
        plain(&report.by_noise),
        plain(&report.by_downsample),
    ];
    write_figures(sweeps, report.sweep_keypoints, "", dir, text)
}

/// As [`write_plots`] for a multi-seed report: the mean over seeds with a bar of one sample
/// standard deviation either side.
pub fn write_seed_plots(report: &SeedsReport, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    write_seed_plots_with(report, dir, text_available())
}

/// As [`write_seed_plots`], with text drawn only when `text` is true.
pub fn write_seed_plots_with(
    report: &SeedsReport,
    dir: &Path,
    text: bool,
) -> Result<Vec<PathBuf>, EvalError> {
    let sweeps = [
        with_bars(&report.by_keypoints),
        with_bars(&report.by_noise),
        with_bars(&report.by_downsample),
    ];
    let note = if report.seeds.len() > 1 {
        format!(", mean ± std of {} seeds", report.seeds.len())
    } else {
        String::new()
    };
    write_figures(sweeps, report.sweep_keypoints, &note, dir, text)
}

fn write_figures(
    [by_keypoints, by_noise, by_downsample]: [Vec<Series>; 3],
    sweep_keypoints: usize,
    note: &str,
    dir: &Path,
    text: bool,
) -> Result<Vec<PathBuf>, EvalError> {
    std::fs::create_dir_all(dir).map_err(|e| EvalError::Io {
        path: dir.display().to_string(),
        reason: e.to_string(),
    })?;
    let k_title = format!("Repeatability vs number of keypoints{note}");
    let noise_title = format!("Repeatability vs noise ({sweep_keypoints} keypoints{note})");
    let down_title = format!("Repeatability vs downsampling ({sweep_keypoints} keypoints{note})");
    let figures = [
        Figure {
            stem: "repeatability_vs_keypoints",
            title: &k_title,
            x_label: "number of keypoints",
            y_label: REPEATABILITY,
            curves: by_keypoints,
            log_x: Some(2.0),
        },
        Figure {
            stem: "repeatability_vs_noise",
            title: &noise_title,
            x_label: "noise sigma (m)",
            y_label: REPEATABILITY,
            curves: by_noise,
            log_x: None,
        },
        Figure {
            stem: "repeatability_vs_downsample",
            title: &down_title,
            x_label: "downsampling factor alpha",
            y_label: REPEATABILITY,
            curves: by_downsample,
            log_x: Some(2.0),
        },
    ];
    let mut written = Vec::new();
    for fig in figures
        .iter()
        .filter(|f| f.curves.iter().any(|c| !c.points.is_empty()))
    {
        written.extend(write_figure(fig, dir, text)?);
    }
    Ok(written)
}

const REPEATABILITY: &str = "relative repeatability";

/// The registration evaluation's failure rate against the RANSAC cap (the supplementary's
/// curve), one line a pipeline, as `failure_vs_ransac_cap.png` and `.svg` in `dir`.
pub fn write_cap_plot(
    caps: &[super::registration::CapCurve],
    dir: &Path,
) -> Result<Vec<PathBuf>, EvalError> {
    if caps.iter().all(|c| c.points.is_empty()) {
        return Ok(Vec::new());
    }
    let fig = Figure {
        stem: "failure_vs_ransac_cap",
        title: "Failure rate vs RANSAC iterations (paper protocol)",
        x_label: "RANSAC iterations at most",
        y_label: "failure rate",
        curves: caps
            .iter()
            .map(|c| Series {
                detector: format!("{} + {}, k {}", c.detector, c.descriptor, c.keypoints),
                points: c.points.iter().map(|&(x, y)| (x as f64, y, None)).collect(),
            })
            .collect(),
        log_x: Some(10.0),
    };
    write_figure(&fig, dir, text_available())
}

/// One figure as PNG and SVG in `dir`.
fn write_figure(fig: &Figure, dir: &Path, text: bool) -> Result<Vec<PathBuf>, EvalError> {
    let png = dir.join(format!("{}.png", fig.stem));
    let svg = dir.join(format!("{}.svg", fig.stem));
    let fail = |path: &Path, reason: String| EvalError::Plot {
        path: path.display().to_string(),
        reason,
    };
    {
        let root = BitMapBackend::new(&png, SIZE).into_drawing_area();
        draw(&root, fig, text).map_err(|r| fail(&png, r))?;
        root.present().map_err(|e| fail(&png, e.to_string()))?;
    }
    {
        let root = SVGBackend::new(&svg, SIZE).into_drawing_area();
        draw(&root, fig, text).map_err(|r| fail(&svg, r))?;
        root.present().map_err(|e| fail(&svg, e.to_string()))?;
    }
    Ok(vec![png, svg])
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    fig: &Figure,
    text: bool,
) -> Result<(), String> {
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    root.fill(&WHITE).map_err(e)?;
    let tx = |x: f64| match fig.log_x {
        Some(base) => x.max(f64::MIN_POSITIVE).log(base),
        None => x,
    };
    let xs: Vec<f64> = fig
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| tx(p.0)))
        .collect();
    let (mut x0, mut x1) = xs
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    if x0.is_nan() || x1.is_nan() || x1 <= x0 {
        (x0, x1) = (x0 - 0.5, x0 + 0.5);
    }
    let pad = 0.04 * (x1 - x0);
    let y_max = fig
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.2.map_or(p.1, |b| b.1.max(p.1))))
        .fold(0.0f64, f64::max);
    // round the top up to a tenth so small curves still fill the plot
    let y_top = ((y_max * 1.1 * 10.0).ceil() / 10.0).clamp(0.1, 1.0);
    let mut builder = ChartBuilder::on(root);
    builder.margin(20);
    if text {
        builder
            .caption(fig.title, ("sans-serif", 24))
            .x_label_area_size(50)
            .y_label_area_size(65);
    }
    let mut chart = builder
        .build_cartesian_2d((x0 - pad)..(x1 + pad), 0.0..y_top)
        .map_err(e)?;
    let mut mesh = chart.configure_mesh();
    mesh.light_line_style(WHITE.mix(0.0));
    if text {
        let log = fig.log_x;
        let formatter = move |v: &f64| match log {
            Some(base) => format!("{:.0}", base.powf(*v)),
            None => format!("{v:.1}"),
        };
        mesh.x_desc(fig.x_label)
            .y_desc(fig.y_label)
            .x_label_formatter(&formatter)
            .label_style(("sans-serif", 16))
            .axis_desc_style(("sans-serif", 18));
        if fig.log_x.is_some() {
            mesh.x_labels(((x1 - x0).round() as usize + 1).max(2));
        }
        mesh.draw().map_err(e)?;
    } else {
        mesh.x_labels(0).y_labels(0).draw().map_err(e)?;
    }
    for (i, curve) in fig.curves.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let pts: Vec<(f64, f64)> = curve.points.iter().map(|p| (tx(p.0), p.1)).collect();
        let series = chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
            .map_err(e)?;
        if text {
            series.label(curve.detector.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
        chart
            .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
            .map_err(e)?;
        // error bars: a vertical line with short caps, nudged sideways per detector so the
        // bars of nearby curves do not hide each other
        let cap = 0.012 * (x1 - x0 + 2.0 * pad);
        let nudge = (i as f64 - 0.5 * (fig.curves.len() as f64 - 1.0)) * 0.6 * cap;
        for p in &curve.points {
            let Some((lo, hi)) = p.2 else { continue };
            let x = tx(p.0) + nudge;
            let style = color.stroke_width(1);
            chart
                .draw_series([
                    PathElement::new(vec![(x, lo), (x, hi)], style),
                    PathElement::new(vec![(x - cap, lo), (x + cap, lo)], style),
                    PathElement::new(vec![(x - cap, hi), (x + cap, hi)], style),
                ])
                .map_err(e)?;
        }
    }
    if text {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font(("sans-serif", 16))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    Ok(())
}
