//! Run output: telemetry CSV, SVG plots (plotters' SVG backend: no system font libraries),
//! `summary.json` and the Markdown summary table.

use crate::sim::{RunSummary, Sample, TRUTH_COLUMNS, TickSample};
use filter_daemon::replay::{tick_columns, tick_fields};
use plotters::prelude::*;
use std::path::{Path, PathBuf};

use crate::palette::SERIES as COLORS;

/// Writes the telemetry of one run: one row per recorded control tick in the tick schema of
/// `filter_daemon::replay` (what the filter saw and answered), then the simulator's truth.
/// `filter-daemon replay` reads it back.
pub fn write_telemetry(path: &Path, ticks: &[TickSample]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    w.write_record(tick_columns().chain(TRUTH_COLUMNS))?;
    for t in ticks {
        let mut row = tick_fields(&t.state, &t.nominal, &t.command);
        row.extend(
            [
                t.t_s,
                t.p[0],
                t.p[1],
                t.p[2],
                t.r[0],
                t.r[1],
                t.r[2],
                t.tension_n,
                t.latency_us,
            ]
            .iter()
            .map(f64::to_string),
        );
        w.write_record(&row)?;
    }
    w.flush()?;
    Ok(())
}

/// One line of a plot.
#[derive(Debug)]
pub struct Series<'a> {
    /// Legend label.
    pub label: &'a str,
    /// Points.
    pub points: Vec<(f64, f64)>,
    /// Dashed reference line.
    pub dashed: bool,
}

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                x0 = x0.min(x);
                x1 = x1.max(x);
                y0 = y0.min(y);
                y1 = y1.max(y);
            }
        }
    }
    if !x0.is_finite() {
        return ((0.0, 1.0), (0.0, 1.0));
    }
    let pad = ((y1 - y0) * 0.05).max(1e-3);
    ((x0, x1.max(x0 + 1e-9)), (y0 - pad, y1 + pad))
}

/// A line plot as SVG.
pub fn line_plot(
    path: &Path,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let ((x0, x1), (y0, y1)) = bounds(series);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .draw()?;
    for (i, s) in series.iter().enumerate() {
        let color = crate::palette::series(i);
        let style = ShapeStyle::from(&color).stroke_width(if s.dashed { 1 } else { 2 });
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(s.points.iter().copied(), 6, 4, style))?
        } else {
            chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?
        };
        drawn
            .label(s.label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// The trajectory from above and from the side, with the tether sphere drawn.
pub fn trajectory_plot(
    path: &Path,
    title: &str,
    samples: &[Sample],
    l_max: f64,
) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let (top, side) = root.split_horizontally(500);
    let lim = l_max * 1.25;
    let circle: Vec<(f64, f64)> = (0..=180)
        .map(|i| {
            let a = i as f64 / 180.0 * std::f64::consts::TAU;
            (l_max * a.cos(), l_max * a.sin())
        })
        .collect();
    for (area, name, pick) in [
        (&top, "top view (x, y)", [0usize, 1]),
        (&side, "side view (horizontal distance, z)", [3, 2]),
    ] {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{title}: {name}"), ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(-lim..lim, if pick[1] == 2 { -1.0..lim } else { -lim..lim })?;
        chart.configure_mesh().draw()?;
        let sphere: Vec<(f64, f64)> = if pick[1] == 2 {
            circle.iter().filter(|p| p.1 >= 0.0).copied().collect()
        } else {
            circle.clone()
        };
        chart
            .draw_series(DashedLineSeries::new(
                sphere,
                6,
                4,
                ShapeStyle::from(&COLORS[1]).stroke_width(1),
            ))?
            .label(format!("tether sphere L_max = {l_max} m"))
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], COLORS[1]));
        let coord = |s: &Sample, i: usize| {
            if i == 3 {
                (s.p[0] * s.p[0] + s.p[1] * s.p[1]).sqrt()
            } else {
                s.p[i]
            }
        };
        let refc = |s: &Sample, i: usize| {
            if i == 3 {
                (s.r[0] * s.r[0] + s.r[1] * s.r[1]).sqrt()
            } else {
                s.r[i]
            }
        };
        chart
            .draw_series(DashedLineSeries::new(
                samples.iter().map(|s| {
                    (
                        refc(s, pick[0]).clamp(-lim, lim),
                        refc(s, pick[1]).clamp(-lim, lim),
                    )
                }),
                3,
                3,
                ShapeStyle::from(&COLORS[5]).stroke_width(1),
            ))?
            .label("reference")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], COLORS[5]));
        chart
            .draw_series(LineSeries::new(
                samples
                    .iter()
                    .map(|s| (coord(s, pick[0]), coord(s, pick[1]))),
                ShapeStyle::from(&COLORS[0]).stroke_width(2),
            ))?
            .label("vehicle")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], COLORS[0]));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
    }
    root.present()?;
    Ok(())
}

/// The plots of one scenario: the paper's figures plus filter on against off.
pub fn scenario_plots(
    dir: &Path,
    summary: &RunSummary,
    on: &[Sample],
    off: Option<&[Sample]>,
) -> anyhow::Result<Vec<PathBuf>> {
    let name = &summary.name;
    let l = summary.l_max_m;
    let t = |f: &dyn Fn(&Sample) -> f64| on.iter().map(|s| (s.t_s, f(s))).collect::<Vec<_>>();
    let flat = |v: f64| vec![(0.0, v), (on.last().map_or(1.0, |s| s.t_s), v)];
    let mut files = Vec::new();
    let mut plot =
        |file: String, title: String, y: &str, series: Vec<Series>| -> anyhow::Result<()> {
            let path = dir.join(file);
            line_plot(&path, &title, "t [s]", y, &series)?;
            files.push(path);
            Ok(())
        };
    plot(
        format!("{name}-barrier.svg"),
        format!("{name}: tether barrier h = L_max² − ‖p‖²"),
        "h [m²]",
        vec![
            Series {
                label: "h(t)",
                points: t(&|s| s.tether_barrier_m2),
                dashed: false,
            },
            Series {
                label: "h = 0",
                points: flat(0.0),
                dashed: true,
            },
        ],
    )?;
    plot(
        format!("{name}-radius.svg"),
        format!("{name}: radial distance"),
        "‖p‖ [m]",
        vec![
            Series {
                label: "‖p‖",
                points: t(&|s| (s.p[0].powi(2) + s.p[1].powi(2) + s.p[2].powi(2)).sqrt()),
                dashed: false,
            },
            Series {
                label: "L_max",
                points: flat(l),
                dashed: true,
            },
        ],
    )?;
    plot(
        format!("{name}-position.svg"),
        format!("{name}: position against reference"),
        "[m]",
        vec![
            Series {
                label: "x",
                points: t(&|s| s.p[0]),
                dashed: false,
            },
            Series {
                label: "y",
                points: t(&|s| s.p[1]),
                dashed: false,
            },
            Series {
                label: "z",
                points: t(&|s| s.p[2]),
                dashed: false,
            },
            Series {
                label: "x_ref",
                points: t(&|s| s.r[0]),
                dashed: true,
            },
            Series {
                label: "y_ref",
                points: t(&|s| s.r[1]),
                dashed: true,
            },
            Series {
                label: "z_ref",
                points: t(&|s| s.r[2]),
                dashed: true,
            },
        ],
    )?;
    plot(
        format!("{name}-error.svg"),
        format!("{name}: tracking error p − r"),
        "[m]",
        vec![
            Series {
                label: "e_x",
                points: t(&|s| s.p[0] - s.r[0]),
                dashed: false,
            },
            Series {
                label: "e_y",
                points: t(&|s| s.p[1] - s.r[1]),
                dashed: false,
            },
            Series {
                label: "e_z",
                points: t(&|s| s.p[2] - s.r[2]),
                dashed: false,
            },
        ],
    )?;
    plot(
        format!("{name}-accel.svg"),
        format!("{name}: u nominal against filtered"),
        "[m/s²]",
        vec![
            Series {
                label: "u_x filtered",
                points: t(&|s| s.u_safe[0]),
                dashed: false,
            },
            Series {
                label: "u_y filtered",
                points: t(&|s| s.u_safe[1]),
                dashed: false,
            },
            Series {
                label: "u_z filtered",
                points: t(&|s| s.u_safe[2]),
                dashed: false,
            },
            Series {
                label: "u_x nominal",
                points: t(&|s| s.u_nom[0]),
                dashed: true,
            },
            Series {
                label: "u_y nominal",
                points: t(&|s| s.u_nom[1]),
                dashed: true,
            },
            Series {
                label: "u_z nominal",
                points: t(&|s| s.u_nom[2]),
                dashed: true,
            },
        ],
    )?;
    if let Some(off) = off {
        let radius = |v: &[Sample]| {
            v.iter()
                .map(|s| {
                    (
                        s.t_s,
                        (s.p[0].powi(2) + s.p[1].powi(2) + s.p[2].powi(2)).sqrt(),
                    )
                })
                .collect::<Vec<_>>()
        };
        plot(
            format!("{name}-on-off.svg"),
            format!("{name}: filter on against off"),
            "‖p‖ [m]",
            vec![
                Series {
                    label: "filter on",
                    points: radius(on),
                    dashed: false,
                },
                Series {
                    label: "filter off",
                    points: radius(off),
                    dashed: false,
                },
                Series {
                    label: "L_max",
                    points: flat(l),
                    dashed: true,
                },
            ],
        )?;
    }
    if let Some(off) = off {
        let series = |v: &[Sample], f: fn(&Sample) -> f64| {
            v.iter().map(|s| (s.t_s, f(s))).collect::<Vec<_>>()
        };
        let on_off = |f: fn(&Sample) -> f64, limit: Option<(&'static str, f64)>| {
            let mut v = vec![
                Series {
                    label: "filter on",
                    points: series(on, f),
                    dashed: false,
                },
                Series {
                    label: "filter off",
                    points: series(off, f),
                    dashed: false,
                },
            ];
            v.extend(limit.map(|(label, x)| Series {
                label,
                points: flat(x),
                dashed: true,
            }));
            v
        };
        plot(
            format!("{name}-tension.svg"),
            format!("{name}: tether tension, filter on against off"),
            "T [N]",
            on_off(
                |s| s.tension_n,
                summary.working_load_n.map(|x| ("T_max", x)),
            ),
        )?;
        plot(
            format!("{name}-payout.svg"),
            format!("{name}: drum payout speed, filter on against off"),
            "dℓ/dt [m/s]",
            on_off(
                |s| s.payout_mps,
                summary.drum_speed_limit_mps.map(|x| ("drum limit", x)),
            ),
        )?;
    }
    let path = dir.join(format!("{name}-trajectory.svg"));
    trajectory_plot(&path, name, on, l)?;
    files.push(path);
    Ok(files)
}

/// Latency distribution of every run: percentile against latency.
pub fn latency_plot(path: &Path, runs: &[(String, Vec<f64>)]) -> anyhow::Result<()> {
    let series: Vec<Series> = runs
        .iter()
        .map(|(name, lat)| {
            let mut v = lat.clone();
            v.sort_by(f64::total_cmp);
            let n = v.len().max(1) as f64;
            // x: −log10(1 − quantile), the usual HdrHistogram percentile axis.
            let points = v
                .iter()
                .enumerate()
                .map(|(i, l)| (-(1.0 - (i as f64 + 0.5) / n).log10(), *l))
                .collect();
            Series {
                label: name,
                points,
                dashed: false,
            }
        })
        .collect();
    line_plot(
        path,
        "filter latency distribution (x = 1: p90, 2: p99, 3: p99.9)",
        "-log10(1 - quantile)",
        "latency [µs]",
        &series,
    )
}

/// The slack floor's cell: `–` without one, `8: never` when the tether never got taut,
/// `8: 3.21 s, 0 (8.3)` otherwise.
fn slack_cell(r: &RunSummary) -> String {
    match (r.slack_floor_n, r.taut_at_s) {
        (None, _) => "–".into(),
        (Some(f), None) => format!("{f}: never"),
        (Some(f), Some(t)) => format!(
            "{f}: {t:.2} s, {} ({:.1})",
            r.slack_ticks,
            r.min_taut_tension_n.unwrap_or(f64::NAN)
        ),
    }
}

/// The summary as a Markdown table.
pub fn markdown_table(runs: &[RunSummary]) -> String {
    let mut out = String::from(
        "| scenario | mode | wait | L_max [m] | max ‖p‖ [m] | ticks over L_max | min z [m] | ticks below ground | max tension [N] (ticks over T_max) | max payout [m/s] (ticks over the drum's limit) | slack floor [N]: taut at [s], then ticks under it (lowest [N]) | unused tether [m] | settled error [m] | modified | fallback (max brake) | flagged beyond bounds | control ticks | chatter [m/s³] | latency p50/p99/max [µs] |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in runs {
        out.push_str(&format!(
            "| {} | {} | {} | {:.1} | {:.3} | {} | {:.3} | {} | {:.1} ({}) | {:.2} ({}) | {} | {:.3} | {:.3} | {} | {} ({}) | {} | {} | {:.3} | {:.2} / {:.2} / {:.1} |\n",
            r.name, r.mode, r.wait, r.l_max_m, r.max_radius_m, r.violation_ticks, r.min_altitude_m,
            r.ground_violation_ticks, r.max_tension_n, r.tension_over_ticks,
            r.max_payout_speed_mps, r.payout_over_ticks, slack_cell(r), r.unused_tether_m,
            r.settled_tracking_error_m,
            r.modified_ticks, r.fallback_ticks, r.max_brake_ticks, r.bound_exceeded_ticks,
            r.control_ticks, r.chatter_mps3, r.latency_us.p50, r.latency_us.p99, r.latency_us.max
        ));
    }
    out
}

/// `summary.json`: `{"scenarios": [...]}`.
pub fn write_summary_json(path: &Path, runs: &[RunSummary]) -> anyhow::Result<()> {
    let json = serde_json::json!({ "scenarios": runs });
    std::fs::write(path, serde_json::to_string_pretty(&json)?)?;
    Ok(())
}
