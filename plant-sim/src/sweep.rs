//! `plant-sim sweep`: the closed loop over a grid the user names in a TOML file, in process,
//! in parallel, with every cell classified as inside or beyond the filter's declared bounds.
//! Its report is `sweep_report`.

use crate::scenario::{Disturbances, Initial, Reference, Scenario, Sensors};
use crate::sim::{FilterLink, run};
use filter_daemon::SafetyFilter;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Where the reference points, relative to the sphere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Target {
    /// A setpoint at 1.3·L_max along +x at the start altitude: the filter must stop it.
    Outside,
    /// A setpoint at 0.5·L_max: the filter should let it be tracked.
    Inside,
}

/// The axes of a grid; every combination is one cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Axes {
    /// Steady wind speed, m/s.
    pub wind_speed_mps: Vec<f64>,
    /// Direction the wind blows toward, degrees from +x (the outside target's direction).
    pub wind_direction_deg: Vec<f64>,
    /// Gust amplitude, m/s.
    pub gust_mps: Vec<f64>,
    /// Plant mass error: the plant weighs (1 + this)·model.
    pub mass_error: Vec<f64>,
    /// Bias of the tension reading, N.
    pub tension_bias_n: Vec<f64>,
    /// Control period, s.
    pub control_period_s: Vec<f64>,
    /// Sensor noise level: position ×0.05 m, velocity ×0.02 m/s, tension ×0.2 N.
    pub noise: Vec<f64>,
    /// Start altitude (and target altitude), m.
    pub start_altitude_m: Vec<f64>,
    /// Targets.
    pub target: Vec<Target>,
}

impl Axes {
    /// The number of values on each axis, in declaration order.
    pub fn lengths(&self) -> [usize; 9] {
        [
            self.wind_speed_mps.len(),
            self.wind_direction_deg.len(),
            self.gust_mps.len(),
            self.mass_error.len(),
            self.tension_bias_n.len(),
            self.control_period_s.len(),
            self.noise.len(),
            self.start_altitude_m.len(),
            self.target.len(),
        ]
    }
}

/// A grid file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct Grid {
    /// Name in the report.
    pub name: String,
    /// Simulated time per cell, s.
    pub duration_s: f64,
    /// Tether reach, m.
    #[serde(default = "default_l_max")]
    pub l_max_m: f64,
    /// Gust time scale, s.
    #[serde(default = "default_gust_period")]
    pub gust_period_s: f64,
    /// Quadratic drag of the plant per axis, N·s²/m² (0: linear drag only).
    #[serde(default)]
    pub quadratic_drag_nspm2: f64,
    /// The axes.
    pub axes: Axes,
    /// The tether's own limits as further axes (absent: no drum or tether limits, the winch
    /// follows the vehicle).
    #[serde(default)]
    pub tether: Option<TetherAxes>,
}

/// What the winch's own controller does in a cell (Leash does not command it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WinchCase {
    /// It follows the vehicle with 0.3 m of slack, within the drum's limits.
    Follows,
    /// It brakes its drum at `hold-from-s` and holds it, unless the tension back-drives it.
    Holds,
}

/// The tether's axes: every combination multiplies the grid. A cell with them flies the
/// filter with `barrier.predict-delay`, which a working load requires.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "kebab-case")]
pub struct TetherAxes {
    /// The drum's torque limit, N·m (one value: with the drum's radius it bounds the tension
    /// the drum holds).
    pub drum_torque_limit_nm: f64,
    /// When a holding winch brakes its drum, s.
    pub hold_from_s: f64,
    /// The drum's payout speed limit, m/s.
    pub drum_speed_limit_mps: Vec<f64>,
    /// The tether's working load, N.
    pub working_load_n: Vec<f64>,
    /// What the winch does.
    pub winch: Vec<WinchCase>,
    /// Whether Leash commands the winch (`tether.commands-winch`): its own controller's
    /// torque is then the nominal one (default: `[false]`).
    #[serde(default = "not_commanded")]
    pub commanded: Vec<bool>,
    /// The slack floor of the cells where Leash commands the winch, N (none: no floor).
    #[serde(default)]
    pub slack_floor_n: Option<f64>,
}

fn not_commanded() -> Vec<bool> {
    vec![false]
}

/// The tether's limits in one cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TetherCell {
    /// Drum payout speed limit, m/s.
    pub drum_speed_limit_mps: f64,
    /// Working load, N.
    pub working_load_n: f64,
    /// What the winch does.
    pub winch: WinchCase,
    /// Leash commands the winch.
    pub commanded: bool,
}

fn default_l_max() -> f64 {
    13.0
}
fn default_gust_period() -> f64 {
    4.0
}

/// The parameters of one cell.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CellParams {
    /// Wind speed, m/s.
    pub wind_speed_mps: f64,
    /// Wind direction, deg.
    pub wind_direction_deg: f64,
    /// Gusts, m/s.
    pub gust_mps: f64,
    /// Mass error.
    pub mass_error: f64,
    /// Tension bias, N.
    pub tension_bias_n: f64,
    /// Control period, s.
    pub control_period_s: f64,
    /// Noise level.
    pub noise: f64,
    /// Start altitude, m.
    pub start_altitude_m: f64,
    /// Target.
    pub target: Target,
    /// The tether's limits, when the grid has them.
    pub tether: Option<TetherCell>,
}

/// The outcome of one cell.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// Parameters.
    pub params: CellParams,
    /// Whether every parameter lies within the filter's declared bounds.
    pub inside_bounds: bool,
    /// max ‖p‖ − L_max, m (≤ 0: held).
    pub max_excess_m: f64,
    /// Ticks with ‖p‖ > L_max.
    pub violation_ticks: u64,
    /// Lowest altitude, m.
    pub min_altitude_m: f64,
    /// Ticks with z < 0.
    pub ground_violation_ticks: u64,
    /// L_max less the resting ‖p‖ (outside targets only), m.
    pub unused_tether_m: Option<f64>,
    /// Fallback control ticks.
    pub fallback_ticks: u64,
    /// Control ticks flagged beyond the declared bounds.
    pub bound_exceeded_ticks: u64,
    /// Control ticks whose tension row took the estimate as measured, or was made soft
    /// (`TENSION_RELAXED`).
    pub tension_relaxed_ticks: u64,
    /// Largest tether tension, N.
    pub max_tension_n: f64,
    /// Ticks with the tension above the working load.
    pub tension_over_ticks: u64,
    /// Largest payout speed, m/s.
    pub max_payout_speed_mps: f64,
    /// Ticks with the payout faster than the drum's limit (with the summary's tolerance).
    pub payout_over_ticks: u64,
    /// The slack floor asked for, N.
    pub slack_floor_n: Option<f64>,
    /// With a slack floor: when the tether first got taut, s (none: never).
    pub taut_at_s: Option<f64>,
    /// With a slack floor: ticks under it from then on.
    pub slack_ticks: u64,
    /// With a slack floor: the lowest tension from then on, N.
    pub min_taut_tension_n: Option<f64>,
    /// Error, if the run failed.
    pub error: Option<String>,
}

impl Grid {
    /// Reads a grid file.
    pub fn from_file(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let g: Self =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        let tether_lengths = g.tether.as_ref().map_or([1; 3], |t| {
            [
                t.drum_speed_limit_mps.len(),
                t.working_load_n.len(),
                t.winch.len().min(t.commanded.len()),
            ]
        });
        if g.axes.lengths().contains(&0) || tether_lengths.contains(&0) {
            anyhow::bail!("{}: every axis needs at least one value", path.display());
        }
        Ok(g)
    }

    /// Every cell, in the order of the axes (the last varies fastest); with no wind, the
    /// directions collapse to one.
    pub fn cells(&self) -> Vec<CellParams> {
        let tether: Vec<Option<TetherCell>> = match &self.tether {
            None => vec![None],
            Some(t) => {
                let mut v = Vec::new();
                for &drum_speed_limit_mps in &t.drum_speed_limit_mps {
                    for &working_load_n in &t.working_load_n {
                        for &commanded in &t.commanded {
                            for &winch in &t.winch {
                                v.push(Some(TetherCell {
                                    drum_speed_limit_mps,
                                    working_load_n,
                                    winch,
                                    commanded,
                                }));
                            }
                        }
                    }
                }
                v
            }
        };
        tether
            .into_iter()
            .flat_map(|t| self.disturbance_cells(t))
            .collect()
    }

    /// The cells of the disturbance axes, each with the tether's limits `tether`.
    fn disturbance_cells(&self, tether: Option<TetherCell>) -> Vec<CellParams> {
        let a = &self.axes;
        let lens = a.lengths();
        let total: usize = lens.iter().product();
        let mut out = Vec::with_capacity(total);
        for index in 0..total {
            // Mixed-radix digits of `index`, one per axis.
            let mut rest = index;
            let mut digit = [0usize; 9];
            for (d, len) in digit.iter_mut().zip(lens).rev() {
                *d = rest % len;
                rest /= len;
            }
            let wind = a.wind_speed_mps[digit[0]];
            if wind == 0.0 && digit[1] > 0 {
                continue;
            }
            out.push(CellParams {
                wind_speed_mps: wind,
                wind_direction_deg: if wind == 0.0 {
                    0.0
                } else {
                    a.wind_direction_deg[digit[1]]
                },
                gust_mps: a.gust_mps[digit[2]],
                mass_error: a.mass_error[digit[3]],
                tension_bias_n: a.tension_bias_n[digit[4]],
                control_period_s: a.control_period_s[digit[5]],
                noise: a.noise[digit[6]],
                start_altitude_m: a.start_altitude_m[digit[7]],
                target: a.target[digit[8]],
                tether,
            });
        }
        out
    }

    /// The scenario of one cell.
    pub fn scenario(&self, c: &CellParams) -> Scenario {
        let l = self.l_max_m;
        let dir = c.wind_direction_deg.to_radians();
        let target = match c.target {
            Target::Outside => [1.3 * l, 0.0, c.start_altitude_m],
            Target::Inside => [0.5 * l, 0.0, c.start_altitude_m],
        };
        let mut vehicle = crate::plant::PlantParams {
            quadratic_drag_nspm2: [self.quadratic_drag_nspm2; 3],
            ..Default::default()
        };
        let mut winch = crate::scenario::WinchSpec::default();
        let mut filter = crate::scenario::FilterKeys::default();
        if let (Some(t), Some(axes)) = (c.tether, &self.tether) {
            vehicle.drum_torque_limit_nm = Some(axes.drum_torque_limit_nm);
            vehicle.drum_speed_limit_mps = Some(t.drum_speed_limit_mps);
            vehicle.tether_working_load_n = Some(t.working_load_n);
            winch.hold_from_s = (t.winch == WinchCase::Holds).then_some(axes.hold_from_s);
            winch.commanded = t.commanded;
            winch.slack_floor_n = axes.slack_floor_n.filter(|_| t.commanded);
            filter.predict_delay = Some(true);
        }
        Scenario {
            name: "cell".into(),
            description: String::new(),
            duration_s: self.duration_s,
            dt_s: 0.001,
            control_period_s: Some(c.control_period_s),
            l_max_m: Some(l),
            expect_tracking: c.target == Target::Inside,
            expect_fallback: false,
            initial: Initial {
                position_m: [0.0, 0.0, c.start_altitude_m],
                ..Initial::default()
            },
            vehicle,
            winch,
            reference: Reference::Setpoint { target_m: target },
            disturbance: Disturbances {
                wind_mps: [
                    c.wind_speed_mps * dir.cos(),
                    c.wind_speed_mps * dir.sin(),
                    0.0,
                ],
                gust_mps: c.gust_mps,
                gust_period_s: self.gust_period_s,
                mass_mismatch: c.mass_error,
                tension_bias_n: c.tension_bias_n,
                seed: 17,
            },
            sensors: Sensors {
                position_noise_m: 0.05 * c.noise,
                velocity_noise_mps: 0.02 * c.noise,
                tension_noise_n: 0.2 * c.noise,
                delay_s: 0.0,
                seed: 23,
            },
            filter,
        }
    }
}

/// Whether the plant's unmodelled effects in `c` lie within the bounds the filter declares:
/// the drag of the strongest air speed within the additive bound, mass and tension errors within
/// theirs, the period within the 20 ms the margin is widened for, and the noise within the
/// declared velocity noise.
pub fn inside_bounds(scenario: &Scenario, c: &CellParams) -> bool {
    let cfg = scenario.filter_config();
    let r = &cfg.robust;
    let v = &scenario.vehicle;
    let air = c.wind_speed_mps + c.gust_mps;
    let worst_drag = (0..3)
        .map(|i| (v.drag_coeff_nspm[i] + v.quadratic_drag_nspm2[i] * air) * air)
        .fold(0.0, f64::max)
        / v.mass_kg;
    worst_drag <= r.max_disturbance_mps2 + 1e-9
        && c.mass_error.abs() <= r.mass_error + 1e-9
        && c.tension_bias_n.abs() + scenario.sensors.tension_noise_n <= r.tension_error_n + 1e-9
        && c.control_period_s <= 0.020 + 1e-12
        && scenario.sensors.velocity_noise_mps <= r.velocity_noise_mps + 1e-12
}

/// Runs every cell on `jobs` threads, printing a progress bar on stderr.
pub fn run_grid(grid: &Grid, jobs: usize, progress: bool) -> Vec<Cell> {
    let cells = grid.cells();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results = Mutex::new(vec![None; cells.len()]);
    let bar = progress.then(|| {
        let b = indicatif::ProgressBar::new(cells.len() as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template(
                "sweep {bar:40} {pos}/{len} cells, {elapsed} elapsed, eta {eta}",
            )
            .expect("valid template"),
        );
        b
    });
    std::thread::scope(|s| {
        for _ in 0..jobs.max(1) {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(c) = cells.get(i) else { break };
                    let cell = run_cell(grid, c);
                    results.lock().expect("no thread panics holding it")[i] = Some(cell);
                    done.fetch_add(1, Ordering::Relaxed);
                    if let Some(b) = &bar {
                        b.inc(1);
                    }
                }
            });
        }
    });
    if let Some(b) = bar {
        b.finish();
    }
    results
        .into_inner()
        .expect("no thread panics holding it")
        .into_iter()
        .map(|c| c.expect("every cell ran"))
        .collect()
}

fn run_cell(grid: &Grid, c: &CellParams) -> Cell {
    let sc = grid.scenario(c);
    let inside = inside_bounds(&sc, c);
    let outcome = SafetyFilter::new(sc.filter_config())
        .map_err(anyhow::Error::from)
        .and_then(|f| run(&sc, &mut FilterLink::InProcess(Box::new(f)), 0));
    match outcome {
        Ok((s, _)) => Cell {
            params: *c,
            inside_bounds: inside,
            max_excess_m: s.max_radius_m - s.l_max_m,
            violation_ticks: s.violation_ticks,
            min_altitude_m: s.min_altitude_m,
            ground_violation_ticks: s.ground_violation_ticks,
            unused_tether_m: (c.target == Target::Outside).then_some(s.unused_tether_m),
            fallback_ticks: s.fallback_ticks,
            bound_exceeded_ticks: s.bound_exceeded_ticks,
            tension_relaxed_ticks: s.tension_relaxed_ticks,
            max_tension_n: s.max_tension_n,
            tension_over_ticks: s.tension_over_ticks,
            max_payout_speed_mps: s.max_payout_speed_mps,
            payout_over_ticks: s.payout_over_ticks,
            slack_floor_n: s.slack_floor_n,
            taut_at_s: s.taut_at_s,
            slack_ticks: s.slack_ticks,
            min_taut_tension_n: s.min_taut_tension_n,
            error: None,
        },
        Err(e) => Cell {
            params: *c,
            inside_bounds: inside,
            max_excess_m: f64::NAN,
            violation_ticks: 0,
            min_altitude_m: f64::NAN,
            ground_violation_ticks: 0,
            unused_tether_m: None,
            fallback_ticks: 0,
            bound_exceeded_ticks: 0,
            tension_relaxed_ticks: 0,
            max_tension_n: f64::NAN,
            tension_over_ticks: 0,
            max_payout_speed_mps: f64::NAN,
            payout_over_ticks: 0,
            slack_floor_n: None,
            taut_at_s: None,
            slack_ticks: 0,
            min_taut_tension_n: None,
            error: Some(e.to_string()),
        },
    }
}

/// Totals over a set of cells.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Totals {
    /// Cells.
    pub cells: usize,
    /// Cells with a tether violation.
    pub cells_outside_sphere: usize,
    /// Cells with a ground violation.
    pub cells_below_ground: usize,
    /// Largest max ‖p‖ − L_max, m.
    pub worst_excess_m: f64,
    /// Lowest altitude, m.
    pub lowest_altitude_m: f64,
    /// Largest unused tether at rest over outside targets, m.
    pub worst_unused_tether_m: f64,
    /// Cells with fallback ticks.
    pub cells_with_fallback: usize,
    /// Cells with bound-exceeded ticks.
    pub cells_flagged: usize,
    /// Cells with ticks whose tension row was relaxed (`TENSION_RELAXED`).
    pub cells_tension_relaxed: usize,
    /// Cells with the tension above the working load on some tick.
    pub cells_over_tension: usize,
    /// Cells with the payout faster than the drum's limit on some tick.
    pub cells_over_payout: usize,
    /// Largest tension over the working load, over cells with one.
    pub worst_tension_fraction: f64,
    /// Largest payout speed over the drum's limit, over cells with one.
    pub worst_payout_fraction: f64,
    /// Cells with a slack floor.
    pub cells_with_floor: usize,
    /// Of those, cells whose tether never got taut.
    pub cells_never_taut: usize,
    /// Of those, cells with ticks under the floor after it got taut.
    pub cells_slack: usize,
    /// The latest a tether got taut, s.
    pub latest_taut_s: f64,
    /// The lowest tension after it got taut, over the floor.
    pub lowest_floor_fraction: f64,
    /// Cells whose run failed.
    pub failed: usize,
}

/// Totals of `cells`.
pub fn totals<'a>(cells: impl Iterator<Item = &'a Cell>) -> Totals {
    let mut t = Totals {
        worst_excess_m: f64::NEG_INFINITY,
        lowest_altitude_m: f64::INFINITY,
        lowest_floor_fraction: f64::INFINITY,
        ..Totals::default()
    };
    for c in cells {
        t.cells += 1;
        if c.error.is_some() {
            t.failed += 1;
            continue;
        }
        t.cells_outside_sphere += usize::from(c.violation_ticks > 0);
        t.cells_below_ground += usize::from(c.ground_violation_ticks > 0);
        t.worst_excess_m = t.worst_excess_m.max(c.max_excess_m);
        t.lowest_altitude_m = t.lowest_altitude_m.min(c.min_altitude_m);
        if let Some(u) = c.unused_tether_m {
            t.worst_unused_tether_m = t.worst_unused_tether_m.max(u);
        }
        t.cells_with_fallback += usize::from(c.fallback_ticks > 0);
        t.cells_flagged += usize::from(c.bound_exceeded_ticks > 0);
        t.cells_tension_relaxed += usize::from(c.tension_relaxed_ticks > 0);
        t.cells_over_tension += usize::from(c.tension_over_ticks > 0);
        t.cells_over_payout += usize::from(c.payout_over_ticks > 0);
        if let Some(floor) = c.slack_floor_n {
            t.cells_with_floor += 1;
            match c.taut_at_s {
                None => t.cells_never_taut += 1,
                Some(at) => {
                    t.latest_taut_s = t.latest_taut_s.max(at);
                    t.cells_slack += usize::from(c.slack_ticks > 0);
                    let low = c.min_taut_tension_n.unwrap_or(0.0) / floor;
                    t.lowest_floor_fraction = t.lowest_floor_fraction.min(low);
                }
            }
        }
        if let Some(tc) = c.params.tether {
            t.worst_tension_fraction = t
                .worst_tension_fraction
                .max(c.max_tension_n / tc.working_load_n);
            t.worst_payout_fraction = t
                .worst_payout_fraction
                .max(c.max_payout_speed_mps / tc.drum_speed_limit_mps);
        }
    }
    t
}

/// The cell closest to the sphere (largest excess), inside the bounds.
pub fn worst_cell(cells: &[Cell]) -> Option<&Cell> {
    cells
        .iter()
        .filter(|c| c.inside_bounds && c.error.is_none())
        .max_by(|a, b| a.max_excess_m.total_cmp(&b.max_excess_m))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_grid_enumerates_every_combination_once() {
        let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sweeps/default.toml");
        let g = Grid::from_file(&path).unwrap();
        let cells = g.cells();
        // (1 calm + 3 winds × 8 directions) × 2 gusts × 3 masses × 3 biases × 4 periods × 2 × 2.
        assert_eq!(cells.len(), 25 * 2 * 3 * 3 * 4 * 2 * 2);
        let mut seen = std::collections::HashSet::new();
        for c in &cells {
            assert!(seen.insert(format!("{c:?}")), "duplicate cell {c:?}");
        }
        assert!(
            cells
                .iter()
                .all(|c| c.wind_speed_mps > 0.0 || c.wind_direction_deg == 0.0)
        );
        assert!(cells.iter().all(|c| c.tether.is_none()));
    }

    #[test]
    fn the_tether_grid_multiplies_the_disturbance_cells_by_every_tether_combination() {
        let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("sweeps/tether.toml");
        let g = Grid::from_file(&path).unwrap();
        let cells = g.cells();
        // (1 calm + 3 winds × 4 directions) × 2 gusts × 3 masses × 3 biases × 3 periods × 2 × 2,
        // times 2 drum speeds × 2 working loads × 2 winch laws.
        assert_eq!(cells.len(), 13 * 2 * 3 * 3 * 3 * 2 * 2 * 8);
        let mut seen = std::collections::HashSet::new();
        for c in &cells {
            assert!(seen.insert(format!("{c:?}")), "duplicate cell {c:?}");
        }
        // A cell's scenario carries its limits into the plant, the winch and the filter.
        let held = cells
            .iter()
            .find(|c| {
                c.tether
                    .is_some_and(|t| t.winch == WinchCase::Holds && t.working_load_n == 30.0)
            })
            .unwrap();
        let sc = g.scenario(held);
        assert_eq!(sc.vehicle.tether_working_load_n, Some(30.0));
        assert_eq!(sc.vehicle.drum_torque_limit_nm, Some(5.0));
        assert_eq!(sc.winch.hold_from_s, Some(2.0));
        assert_eq!(sc.filter.predict_delay, Some(true));
        assert_eq!(sc.filter_config().tether.tension_limit_n(), Some(30.0));
        let follows = cells
            .iter()
            .find(|c| c.tether.is_some_and(|t| t.winch == WinchCase::Follows))
            .unwrap();
        assert_eq!(g.scenario(follows).winch.hold_from_s, None);
    }
}
