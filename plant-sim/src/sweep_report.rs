//! The sweep's report: `sweep.json`, `sweep.md` and the heat maps, from the cells that
//! `sweep::run_grid` returns.

use crate::sweep::{Cell, CellParams, Grid, TetherCell, Totals, WinchCase, totals, worst_cell};
use plotters::prelude::*;
use std::path::Path;

/// Writes sweep.json, sweep.md and the heat maps into `dir`; returns the Markdown.
pub fn write_report(grid: &Grid, cells: &[Cell], dir: &Path) -> anyhow::Result<String> {
    std::fs::create_dir_all(dir)?;
    let inside = totals(cells.iter().filter(|c| c.inside_bounds));
    let beyond = totals(cells.iter().filter(|c| !c.inside_bounds));
    let json = serde_json::json!({
        "grid": grid,
        "inside_bounds": inside,
        "beyond_bounds": beyond,
        "worst_cell": worst_cell(cells),
        "cells": cells,
    });
    std::fs::write(dir.join("sweep.json"), serde_json::to_string_pretty(&json)?)?;
    let mut md = format!(
        "# Sweep `{}`: {} cells, L_max {} m, {} s each\n\n",
        grid.name,
        cells.len(),
        grid.l_max_m,
        grid.duration_s
    );
    md.push_str("| cells | count | outside L_max | below ground | worst max ‖p‖ − L_max [m] | lowest z [m] | worst unused tether [m] | with fallback | flagged beyond bounds | failed |\n|---|---|---|---|---|---|---|---|---|---|\n");
    for (label, t) in [
        ("inside the declared bounds", &inside),
        ("beyond them", &beyond),
    ] {
        md.push_str(&format!(
            "| {label} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {} | {} | {} |\n",
            t.cells,
            t.cells_outside_sphere,
            t.cells_below_ground,
            t.worst_excess_m,
            t.lowest_altitude_m,
            t.worst_unused_tether_m,
            t.cells_with_fallback,
            t.cells_flagged,
            t.failed
        ));
    }
    if grid.tether.is_some() {
        md.push_str(&tether_table(cells));
    }
    if let Some(w) = worst_cell(cells) {
        md.push_str(&format!(
            "\nWorst cell inside the bounds: max ‖p‖ − L_max = {:.3} m, min z = {:.3} m, with {}\n",
            w.max_excess_m,
            w.min_altitude_m,
            serde_json::to_string(&w.params)?
        ));
    }
    let silent = cells
        .iter()
        .filter(|c| {
            !c.inside_bounds
                && (c.violation_ticks > 0 || c.ground_violation_ticks > 0)
                && c.bound_exceeded_ticks == 0
                && c.fallback_ticks == 0
        })
        .count();
    md.push_str(&format!(
        "\nCells beyond the bounds that left the sphere or hit the ground without a flag or a fallback: {silent}\n"
    ));
    md.push_str("\nHeat maps (worst over the other axes): `heat-*.svg`.\n");
    std::fs::write(dir.join("sweep.md"), &md)?;
    heat_maps(cells, dir)?;
    Ok(md)
}

/// The tether's limits, one section per case of the winch (its own controller's, or Leash's):
/// the totals, then one row per combination of the tether's axes over the cells inside the
/// declared bounds.
fn tether_table(cells: &[Cell]) -> String {
    let mut md = String::new();
    for commanded in [false, true] {
        let of: Vec<&Cell> = cells
            .iter()
            .filter(|c| c.params.tether.is_some_and(|t| t.commanded == commanded))
            .collect();
        if of.is_empty() {
            continue;
        }
        let inside = totals(of.iter().copied().filter(|c| c.inside_bounds));
        let beyond = totals(of.iter().copied().filter(|c| !c.inside_bounds));
        md.push_str(&tether_section(&of, commanded, &inside, &beyond));
    }
    md
}

/// `–` without a slack floor, else the cells never taut / slack after, the latest taut and
/// the lowest tension after over the floor.
fn floor_cells(t: &Totals) -> String {
    if t.cells_with_floor == 0 {
        return "– | – | –".into();
    }
    format!(
        "{} / {} | {:.2} | {:.3}",
        t.cells_never_taut, t.cells_slack, t.latest_taut_s, t.lowest_floor_fraction
    )
}

fn tether_section(cells: &[&Cell], commanded: bool, inside: &Totals, beyond: &Totals) -> String {
    let mut md = format!(
        "\nThe tether's limits, {}:\n\n\
         | cells | tension over the working load | worst tension / working load | payout over the drum's limit | worst payout / limit | floor: never taut / slack after | latest taut [s] | lowest tension / floor | with the tension row relaxed | with fallback |\n|---|---|---|---|---|---|---|---|---|---|\n",
        if commanded {
            "Leash commanding the winch (tether.commands-winch)"
        } else {
            "the winch its own controller's (Leash does not command it)"
        }
    );
    for (label, t) in [
        ("inside the declared bounds", inside),
        ("beyond them", beyond),
    ] {
        md.push_str(&format!(
            "| {label} | {} | {:.3} | {} | {:.3} | {} | {} | {} |\n",
            t.cells_over_tension,
            t.worst_tension_fraction,
            t.cells_over_payout,
            t.worst_payout_fraction,
            floor_cells(t),
            t.cells_tension_relaxed,
            t.cells_with_fallback,
        ));
    }
    md.push_str(
        "\nInside the declared bounds, per combination:\n\n\
         | drum speed limit [m/s] | working load [N] | winch | cells | outside L_max | below ground | tension over | max tension [N] | payout over | max payout [m/s] | floor: never taut / slack after | latest taut [s] | lowest tension / floor | lowest z [m] | tension row relaxed | with fallback |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    let mut combos: Vec<TetherCell> = Vec::new();
    for c in cells {
        if let Some(t) = c.params.tether
            && !combos.contains(&t)
        {
            combos.push(t);
        }
    }
    for combo in combos {
        let of: Vec<&Cell> = cells
            .iter()
            .copied()
            .filter(|c| c.inside_bounds && c.error.is_none() && c.params.tether == Some(combo))
            .collect();
        let t = totals(of.iter().copied());
        let max = |f: fn(&Cell) -> f64| of.iter().map(|c| f(c)).fold(0.0, f64::max);
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {:.1} | {} | {:.2} | {} | {:.2} | {} | {} |\n",
            combo.drum_speed_limit_mps,
            combo.working_load_n,
            match combo.winch {
                WinchCase::Follows => "follows",
                WinchCase::Holds => "holds",
            },
            t.cells,
            t.cells_outside_sphere,
            t.cells_below_ground,
            t.cells_over_tension,
            max(|c| c.max_tension_n),
            t.cells_over_payout,
            max(|c| c.max_payout_speed_mps),
            floor_cells(&t),
            t.lowest_altitude_m,
            t.cells_tension_relaxed,
            t.cells_with_fallback,
        ));
    }
    md
}

type AxisFn = fn(&CellParams) -> f64;
type MetricFn = fn(&Cell) -> f64;

fn heat_maps(cells: &[Cell], dir: &Path) -> anyhow::Result<()> {
    let axes: [(&str, AxisFn); 5] = [
        ("wind speed + gust [m/s]", |c| c.wind_speed_mps + c.gust_mps),
        ("mass error", |c| c.mass_error),
        ("tension bias [N]", |c| c.tension_bias_n),
        ("control period [ms]", |c| c.control_period_s * 1000.0),
        ("wind direction [deg]", |c| c.wind_direction_deg),
    ];
    let pairs = [(0, 1), (2, 3), (4, 0)];
    let metrics: [(&str, &str, MetricFn); 3] = [
        ("excess", "max ‖p‖ − L_max [m]", |c| c.max_excess_m),
        ("altitude", "min z [m] (negated: higher is worse)", |c| {
            -c.min_altitude_m
        }),
        ("unused", "unused tether at rest [m]", |c| {
            c.unused_tether_m.unwrap_or(f64::NEG_INFINITY)
        }),
    ];
    for (mkey, mlabel, metric) in metrics {
        for (i, j) in pairs {
            let (xl, xf) = axes[i];
            let (yl, yf) = axes[j];
            let path = dir.join(format!("heat-{mkey}-{i}{j}.svg"));
            heat_map(&path, cells, xl, xf, yl, yf, mlabel, metric)?;
        }
    }
    Ok(())
}

/// A heat map of `metric` (worst over the other axes) against two axes of a sweep, each cell
/// labelled with its value; cells that hold any run beyond the declared bounds are outlined.
#[allow(clippy::too_many_arguments)]
pub fn heat_map(
    path: &Path,
    cells: &[Cell],
    x_label: &str,
    x_of: fn(&CellParams) -> f64,
    y_label: &str,
    y_of: fn(&CellParams) -> f64,
    metric_label: &str,
    metric: fn(&Cell) -> f64,
) -> anyhow::Result<()> {
    let mut xs: Vec<f64> = cells.iter().map(|c| x_of(&c.params)).collect();
    let mut ys: Vec<f64> = cells.iter().map(|c| y_of(&c.params)).collect();
    for v in [&mut xs, &mut ys] {
        v.sort_by(f64::total_cmp);
        v.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    }
    let idx = |v: &[f64], x: f64| v.iter().position(|a| (a - x).abs() < 1e-9).unwrap_or(0);
    let mut grid = vec![vec![(f64::NEG_INFINITY, true); xs.len()]; ys.len()];
    for c in cells.iter().filter(|c| c.error.is_none()) {
        let slot = &mut grid[idx(&ys, y_of(&c.params))][idx(&xs, x_of(&c.params))];
        slot.0 = slot.0.max(metric(c));
        slot.1 &= c.inside_bounds;
    }
    let finite: Vec<f64> = grid
        .iter()
        .flatten()
        .map(|g| g.0)
        .filter(|v| v.is_finite())
        .collect();
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let root = SVGBackend::new(path, (720, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let (nx, ny) = (xs.len() as u32, ys.len() as u32);
    let mut chart = ChartBuilder::on(&root)
        .caption(metric_label, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(
            (0..nx.saturating_sub(1)).into_segmented(),
            (0..ny.saturating_sub(1)).into_segmented(),
        )?;
    let centre = |v: &SegmentValue<u32>, of: &[f64]| match v {
        SegmentValue::CenterOf(i) => of
            .get(*i as usize)
            .map_or(String::new(), |x| format!("{x}")),
        _ => String::new(),
    };
    chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .x_labels(xs.len())
        .y_labels(ys.len())
        .x_label_formatter(&|v| centre(v, &xs))
        .y_label_formatter(&|v| centre(v, &ys))
        .draw()?;
    let seg = |i: usize| SegmentValue::Exact(i as u32);
    for (j, row) in grid.iter().enumerate() {
        for (i, (v, inside)) in row.iter().enumerate() {
            let t = if v.is_finite() && hi > lo {
                (v - lo) / (hi - lo)
            } else {
                0.0
            };
            let color = crate::palette::heat(t);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(seg(i), seg(j)), (seg(i + 1), seg(j + 1))],
                color.filled(),
            )))?;
            if !inside {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(seg(i), seg(j)), (seg(i + 1), seg(j + 1))],
                    BLACK.stroke_width(3),
                )))?;
            }
            let label = if v.is_finite() {
                format!("{v:.2}")
            } else {
                "–".into()
            };
            chart.draw_series(std::iter::once(Text::new(
                label,
                (
                    SegmentValue::CenterOf(i as u32),
                    SegmentValue::CenterOf(j as u32),
                ),
                ("sans-serif", 12),
            )))?;
        }
    }
    root.present()?;
    Ok(())
}
