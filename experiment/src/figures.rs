//! The report's figures, drawn with plotters into an RGB buffer and written as PNG; text uses an
//! embedded font so the figures look the same on a machine without fonts.

use std::path::{Path, PathBuf};
use std::sync::Once;

use plotters::prelude::*;

use super::report::{EvalRow, Results};
use super::{ExperimentError, Line, Outcome, StepOutput, study_betas};
use crate::episode::{OMEGA_BINS, P_RECORD_BINS};

static FONT: &[u8] = include_bytes!("../assets/DejaVuSansMono.ttf");
static REGISTER: Once = Once::new();

const COLOURS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];

fn fig_error(path: &Path, e: impl std::fmt::Display) -> ExperimentError {
    ExperimentError::File { path: path.into(), why: format!("drawing: {e}") }
}

fn register_font() {
    REGISTER.call_once(|| {
        // The font is part of the binary; a failure here would be a build defect, and text then
        // simply does not render.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Draws into a fresh white `w`×`h` canvas with `draw` and writes it to `path`.
fn figure(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<(), ExperimentError> {
    register_font();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        draw(&root).map_err(|e| fig_error(path, e))?;
        root.present().map_err(|e| fig_error(path, e))?;
    }
    write_png(path, &buf, (w, h))
}

fn write_png(path: &Path, rgb: &[u8], (w, h): (u32, u32)) -> Result<(), ExperimentError> {
    let file = std::fs::File::create(path).map_err(|e| fig_error(path, e))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| fig_error(path, e))?;
    writer.write_image_data(rgb).map_err(|e| fig_error(path, e))?;
    writer.finish().map_err(|e| fig_error(path, e))
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn finite_or(v: f64, or: f64) -> f64 {
    if v.is_finite() { v } else { or }
}

/// A named series of (x, mean, ± half-width) points.
type Series = (String, Vec<(f64, f64, f64)>);

/// One panel: lines with error bars over x = 0, 1, …; `series`: (name, points (x, mean, ±)).
fn line_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
) -> Result<(), String> {
    let xmax = series.iter().flat_map(|(_, p)| p.iter().map(|q| q.0)).fold(1.0, f64::max);
    let ymax = series
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| finite_or(q.1, 0.0) + finite_or(q.2, 0.0)))
        .fold(1e-6, f64::max)
        * 1.15;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.3..xmax + 0.3, 0.0..ymax)
        .map_err(s)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .x_labels(xmax as usize + 1)
        .x_label_formatter(&|x| format!("{:.0}", x))
        .draw()
        .map_err(s)?;
    for (k, (name, points)) in series.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let pts: Vec<(f64, f64)> =
            points.iter().filter(|p| p.1.is_finite()).map(|p| (p.0, p.1)).collect();
        chart
            .draw_series(LineSeries::new(pts.clone(), c.stroke_width(2)))
            .map_err(s)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(pts.iter().map(|&p| Circle::new(p, 4, c.filled()))).map_err(s)?;
        chart
            .draw_series(points.iter().filter(|p| p.1.is_finite() && p.2.is_finite()).map(|p| {
                ErrorBar::new_vertical(
                    p.0,
                    (p.1 - p.2).max(0.0),
                    p.1,
                    p.1 + p.2,
                    c.stroke_width(1),
                    8,
                )
            }))
            .map_err(s)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(s)?;
    Ok(())
}

/// Grouped bars: `groups` along x, one bar per series in each, with ± whiskers.
fn bar_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_desc: &str,
    groups: &[String],
    series: &[(String, Vec<(f64, f64)>)],
) -> Result<(), String> {
    let n = series.len().max(1) as f64;
    let ymax = series
        .iter()
        .flat_map(|(_, v)| v.iter().map(|q| finite_or(q.0, 0.0) + finite_or(q.1, 0.0)))
        .fold(1e-6, f64::max)
        * 1.4; // room for the legend above the bars
    let labels = groups.to_vec();
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(-0.5..groups.len() as f64 - 0.5, 0.0..ymax)
        .map_err(s)?;
    chart
        .configure_mesh()
        .disable_x_mesh()
        .y_desc(y_desc)
        .x_labels(groups.len() * 2 + 1)
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 0.01 && i >= 0.0 {
                labels.get(i as usize).cloned().unwrap_or_default()
            } else {
                String::new()
            }
        })
        .draw()
        .map_err(s)?;
    let width = 0.8 / n;
    for (k, (name, values)) in series.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let x0 = |g: usize| g as f64 - 0.4 + k as f64 * width;
        chart
            .draw_series(values.iter().enumerate().filter(|(_, v)| v.0.is_finite()).map(
                |(g, v)| {
                    Rectangle::new([(x0(g) + 0.01, 0.0), (x0(g) + width - 0.01, v.0)], c.filled())
                },
            ))
            .map_err(s)?
            .label(name.as_str())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], c.filled()));
        chart
            .draw_series(
                values.iter().enumerate().filter(|(_, v)| v.0.is_finite() && v.1.is_finite()).map(
                    |(g, v)| {
                        let xm = x0(g) + width / 2.0;
                        ErrorBar::new_vertical(
                            xm,
                            (v.0 - v.1).max(0.0),
                            v.0,
                            v.0 + v.1,
                            BLACK.stroke_width(1),
                            6,
                        )
                    },
                ),
            )
            .map_err(s)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(s)?;
    Ok(())
}

/// Histograms as step outlines of fractions over `bins` equal bins on [lo, hi].
/// A histogram figure on its own (the latency harness draws one per variant): `series` are
/// (name, counts per equal-width bin over `range`).
pub fn histogram_png(
    path: &Path,
    title: &str,
    x_desc: &str,
    range: (f64, f64),
    series: &[(String, Vec<u64>)],
) -> Result<(), ExperimentError> {
    figure(path, (900, 500), |root| hist_panel(root, title, x_desc, range, series))
}

fn hist_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    title: &str,
    x_desc: &str,
    (lo, hi): (f64, f64),
    series: &[(String, Vec<u64>)],
) -> Result<(), String> {
    let fractions: Vec<(String, Vec<f64>)> = series
        .iter()
        .map(|(n, h)| {
            let t = h.iter().sum::<u64>().max(1) as f64;
            (n.clone(), h.iter().map(|&c| c as f64 / t).collect())
        })
        .collect();
    let ymax = fractions.iter().flat_map(|(_, f)| f.iter().copied()).fold(1e-3, f64::max) * 1.1;
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(60)
        .build_cartesian_2d(lo..hi, 0.0..ymax)
        .map_err(s)?;
    chart.configure_mesh().x_desc(x_desc).y_desc("fraction of samples").draw().map_err(s)?;
    for (k, (name, f)) in fractions.iter().enumerate() {
        let c = COLOURS[k % COLOURS.len()];
        let w = (hi - lo) / f.len().max(1) as f64;
        let mut pts = vec![(lo, 0.0)];
        for (i, &v) in f.iter().enumerate() {
            pts.push((lo + i as f64 * w, v));
            pts.push((lo + (i + 1) as f64 * w, v));
        }
        pts.push((hi, 0.0));
        chart
            .draw_series(LineSeries::new(pts, c.stroke_width(2)))
            .map_err(s)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(s)?;
    Ok(())
}

fn eval_points(rows: &[EvalRow], who: &str, f: fn(&EvalRow) -> (f64, f64)) -> Vec<(f64, f64, f64)> {
    rows.iter()
        .filter(|e| e.who == who)
        .map(|e| {
            let (mean, ci) = f(e);
            (f64::from(e.iteration), mean, ci)
        })
        .collect()
}

/// Draws every figure; returns the files written.
pub(super) fn draw_all(outcome: &Outcome, r: &Results) -> Result<Vec<PathBuf>, ExperimentError> {
    let out = &outcome.out;
    let mut written = vec![];
    let mut lines = vec!["ms3l"];
    if r.config.dagger {
        lines.push("dagger");
    }
    if r.config.controls {
        lines.extend(["no-new-data", "random-subset", "head-operator"]);
    }

    // Fig. 4a: validation losses per iteration.
    let path = out.join("fig4a_losses.png");
    figure(&path, (1100, 420), |root| {
        let panels = root.split_evenly((1, 2));
        let loss = |f: fn(&super::report::LossRow) -> f64| {
            lines
                .iter()
                .map(|&l| {
                    let pts = r
                        .losses
                        .iter()
                        .filter(|x| x.line == l || (x.iteration == 0 && x.line == "ms3l"))
                        .map(|x| (f64::from(x.iteration), f(x), 0.0))
                        .collect();
                    (l.to_string(), pts)
                })
                .collect::<Vec<_>>()
        };
        line_panel(&panels[0], "π_θn validation MSE", "iteration", "MSE", &loss(|x| x.nav_val))?;
        line_panel(&panels[1], "π_θr validation BCE", "iteration", "BCE", &loss(|x| x.record_val))
    })?;
    written.push(path);

    // Fig. 4b: distance and time to the first collision per iteration.
    let path = out.join("fig4b_collision.png");
    figure(&path, (1100, 420), |root| {
        let panels = root.split_evenly((1, 2));
        let series = |f: fn(&EvalRow) -> (f64, f64)| {
            lines
                .iter()
                .map(|&l| (l.to_string(), eval_points(&r.per_iteration, l, f)))
                .collect::<Vec<_>>()
        };
        line_panel(
            &panels[0],
            "distance to first collision (hallway)",
            "iteration",
            "m",
            &series(|e| (e.distance_m.mean, e.distance_m.ci95)),
        )?;
        line_panel(
            &panels[1],
            "time to first collision (hallway)",
            "iteration",
            "s",
            &series(|e| (e.time_s.mean, e.time_s.ci95)),
        )
    })?;
    written.push(path);

    // Fig. 5: ω of the training data.
    let path = out.join("fig5_omega.png");
    figure(&path, (1100, 420), |root| {
        let panels = root.split_evenly((1, 2));
        let first: Vec<(String, Vec<u64>)> =
            r.omega.iter().take(1).map(|(n, h, _)| (n.clone(), h.clone())).collect();
        hist_panel(&panels[0], "ω, demonstration", "ω / 4.25 rad/s", (-1.0, 1.0), &first)?;
        let rest: Vec<(String, Vec<u64>)> =
            r.omega.iter().skip(1).map(|(n, h, _)| (n.clone(), h.clone())).collect();
        hist_panel(
            &panels[1],
            "ω, self-supervised iterations",
            "ω / 4.25 rad/s",
            (-1.0, 1.0),
            &rest,
        )
    })?;
    written.push(path);
    debug_assert_eq!(OMEGA_BINS % 2, 1);

    // p_record per iteration.
    let path = out.join("p_record.png");
    figure(&path, (700, 420), |root| {
        let series: Vec<(String, Vec<u64>)> = r
            .recording
            .iter()
            .map(|x| (format!("iteration {}", x.iteration), x.p_record_histogram.clone()))
            .collect();
        hist_panel(root, &format!("p_record (β = {})", r.beta), "p_record", (0.0, 1.0), &series)
    })?;
    written.push(path);
    debug_assert_eq!(P_RECORD_BINS, 20);

    // β: distance per β.
    if !r.beta_study.is_empty() {
        let path = out.join("beta.png");
        figure(&path, (700, 420), |root| {
            let groups: Vec<String> =
                r.beta_study.iter().map(|b| format!("β = {}", b.beta)).collect();
            let series = vec![(
                "distance to first collision".to_string(),
                r.beta_study
                    .iter()
                    .map(|b| (b.eval.distance_m.mean, b.eval.distance_m.ci95))
                    .collect(),
            )];
            bar_panel(
                root,
                &format!("after iteration {} (hallway)", r.config.beta_iteration),
                "m",
                &groups,
                &series,
            )
        })?;
        written.push(path);
        if let Some(p) = beta_samples(outcome, r)? {
            written.push(p);
        }
    }

    // Fig. 7: the comparison.
    let path = out.join("fig7_comparison.png");
    figure(&path, (1200, 460), |root| {
        let panels = root.split_evenly((1, 2));
        let tasks: Vec<String> =
            crate::eval::Task::ALL.iter().map(|t| t.name().to_string()).collect();
        let series = |f: fn(&EvalRow) -> (f64, f64)| {
            super::drivers(&r.config)
                .iter()
                .map(|&d| {
                    let v = tasks
                        .iter()
                        .map(|t| {
                            r.comparison
                                .iter()
                                .find(|e| e.who == d && &e.task == t)
                                .map_or((f64::NAN, f64::NAN), f)
                        })
                        .collect();
                    (d.to_string(), v)
                })
                .collect::<Vec<_>>()
        };
        bar_panel(
            &panels[0],
            "distance to first collision",
            "m",
            &tasks,
            &series(|e| (e.distance_m.mean, e.distance_m.ci95)),
        )?;
        bar_panel(
            &panels[1],
            "time to first collision",
            "s",
            &tasks,
            &series(|e| (e.time_s.mean, e.time_s.ci95)),
        )
    })?;
    written.push(path);
    Ok(written)
}

/// Fig. 6: frames recorded in the β study's iteration under each β, evenly sampled, one row per
/// β (seed 0's datasets).
fn beta_samples(outcome: &Outcome, r: &Results) -> Result<Option<PathBuf>, ExperimentError> {
    const PER_ROW: usize = 8;
    let side = outcome.options.profile.train.input as usize;
    let scale = (128 / side).max(1);
    let cell = side * scale;
    let label_w = 190;
    let mut rows: Vec<(String, Vec<Vec<u8>>)> = vec![];
    let bi = r.config.beta_iteration;
    let mut study = vec![(r.beta, Line::Ms3l)];
    study.extend(study_betas(&r.config, r.beta).into_iter().map(|b| (b, Line::Beta(b))));
    for (beta, line) in study {
        let step = format!("seed-0/{}/iter-{bi}", line.name());
        let Some(StepOutput::Episodes(e)) = outcome.get(&step) else { continue };
        let dir = outcome.out.join(&e.dataset);
        let mut images = vec![];
        match ms3l_formats::dataset::SampleSet::load(std::slice::from_ref(&dir), side) {
            Ok(set) => {
                let n = set.len();
                let take = n.min(PER_ROW);
                let plane = side * side;
                for j in 0..take {
                    let i = j * n / take;
                    images.push(set.images[i * 3 * plane..(i + 1) * 3 * plane].to_vec());
                }
            }
            // Nothing kept under this β (or no episode at all): an empty row.
            Err(ms3l_formats::dataset::DatasetError::Empty(_)) => {}
            Err(e) => return Err(ExperimentError::File { path: dir.clone(), why: e.to_string() }),
        }
        rows.push((format!("β {beta}: {} kept", e.recorded), images));
    }
    if rows.is_empty() {
        return Ok(None);
    }
    let (w, h) = ((label_w + PER_ROW * (cell + 4)) as u32, (rows.len() * (cell + 4) + 4) as u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    for (ri, (_, images)) in rows.iter().enumerate() {
        for (ci, chw) in images.iter().enumerate() {
            let (x0, y0) = (label_w + ci * (cell + 4), 4 + ri * (cell + 4));
            for y in 0..cell {
                for x in 0..cell {
                    let (sx, sy) = (x / scale, y / scale);
                    let o = ((y0 + y) * w as usize + x0 + x) * 3;
                    for c in 0..3 {
                        buf[o + c] = chw[c * side * side + sy * side + sx];
                    }
                }
            }
        }
    }
    register_font();
    let path = outcome.out.join("fig6_beta_samples.png");
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        for (ri, (label, _)) in rows.iter().enumerate() {
            root.draw_text(
                label,
                &("sans-serif", 16).into_font().color(&BLACK),
                (8, (4 + ri * (cell + 4) + cell / 2) as i32),
            )
            .map_err(|e| fig_error(&path, e))?;
        }
        root.present().map_err(|e| fig_error(&path, e))?;
    }
    write_png(&path, &buf, (w, h))?;
    Ok(Some(path))
}
