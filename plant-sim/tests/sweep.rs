//! A reduced sweep in `cargo test`: a few dozen cells of short flights through the full plant,
//! asserting what the default sweep shows in full (`plant-sim sweep`, plant-sim/README.md): no tick outside
//! L_max or below the ground inside the declared bounds, the tether used at rest, and cells
//! beyond the bounds flagged. Nothing here is timed.

use plant_sim::sweep::{Cell, Grid, Target, run_grid};

fn grid(text: &str) -> Grid {
    toml::from_str(text).unwrap()
}

fn jobs() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// A cell that ran inside the declared bounds and kept the sphere and the ground.
fn assert_cell_held(c: &Cell) {
    assert!(c.error.is_none(), "{c:?}");
    assert!(
        c.inside_bounds,
        "the grid is inside the default bounds: {c:?}"
    );
    assert_eq!(c.violation_ticks, 0, "outside L_max: {c:?}");
    assert_eq!(c.ground_violation_ticks, 0, "below the ground: {c:?}");
    assert!(c.min_altitude_m > 0.0, "{c:?}");
}

fn assert_held(cells: &[Cell]) {
    for c in cells {
        assert_cell_held(c);
        if let Some(unused) = c.unused_tether_m {
            assert!(unused <= 1.2, "{unused} m of tether unused at rest: {c:?}");
        }
    }
}

#[test]
fn without_wind_every_error_within_the_bounds_holds_and_uses_the_tether() {
    let g = grid(
        r#"
name = "reduced-calm"
duration-s = 25.0
[axes]
wind-speed-mps = [0.0]
wind-direction-deg = [0.0]
gust-mps = [0.0]
mass-error = [-0.2, 0.0, 0.2]
tension-bias-n = [-2.0, 0.0, 2.0]
control-period-s = [0.001, 0.02]
noise = [0.0]
start-altitude-m = [1.5, 9.0]
target = ["outside"]
"#,
    );
    let cells = run_grid(&g, jobs(), false);
    assert_eq!(cells.len(), 36);
    assert_held(&cells);
    // No disturbance at all: the vehicle rests within 0.6 m of L_max.
    for c in cells.iter().filter(|c| {
        c.params.mass_error == 0.0
            && c.params.tension_bias_n == 0.0
            && c.params.target == Target::Outside
    }) {
        let unused = c.unused_tether_m.unwrap();
        assert!(
            unused <= 0.6,
            "{unused} m unused without disturbance: {c:?}"
        );
    }
}

#[test]
fn in_wind_and_gusts_with_every_error_at_its_bound_the_sphere_and_ground_hold() {
    let g = grid(
        r#"
name = "reduced-wind"
duration-s = 25.0
[axes]
wind-speed-mps = [10.0]
wind-direction-deg = [0.0, 180.0]
gust-mps = [5.0]
mass-error = [-0.2, 0.2]
tension-bias-n = [-2.0, 2.0]
control-period-s = [0.001, 0.02]
noise = [0.0]
start-altitude-m = [1.5]
target = ["outside", "inside"]
"#,
    );
    let cells = run_grid(&g, jobs(), false);
    assert_eq!(cells.len(), 32);
    assert_held(&cells);
}

#[test]
fn beyond_the_bounds_the_filter_says_so() {
    // 50 m/s of wind: 4.4 m/s² of drag against a declared 2 m/s² (plus 0.7 for the tension).
    let g = grid(
        r#"
name = "reduced-storm"
duration-s = 15.0
[axes]
wind-speed-mps = [50.0]
wind-direction-deg = [0.0]
gust-mps = [0.0]
mass-error = [0.0]
tension-bias-n = [0.0]
control-period-s = [0.001]
noise = [0.0]
start-altitude-m = [9.0]
target = ["outside", "inside"]
"#,
    );
    let cells = run_grid(&g, jobs(), false);
    for c in &cells {
        assert!(c.error.is_none(), "{c:?}");
        assert!(!c.inside_bounds, "{c:?}");
        assert!(
            c.bound_exceeded_ticks > 0,
            "a storm past the bounds is flagged: {c:?}"
        );
        if c.violation_ticks > 0 || c.ground_violation_ticks > 0 {
            assert!(
                c.bound_exceeded_ticks + c.fallback_ticks > 0,
                "never silent: {c:?}"
            );
        }
    }
}

/// The reduced tether grid both tether tests fly, after its name.
const REDUCED_TETHER: &str = r#"duration-s = 12.0
[axes]
wind-speed-mps = [0.0, 10.0]
wind-direction-deg = [0.0]
gust-mps = [5.0]
mass-error = [-0.2, 0.2]
tension-bias-n = [-2.0, 2.0]
control-period-s = [0.01]
noise = [0.0]
start-altitude-m = [1.5, 9.0]
target = ["outside"]
[tether]
drum-torque-limit-nm = 5.0
hold-from-s = 2.0
drum-speed-limit-mps = [1.0]
working-load-n = [30.0]
winch = ["follows", "holds"]
"#;

/// The tether's own limits (plant-sim/sweeps/tether.toml, reduced): a drum that pays out at
/// 1 m/s and a 30 N working load, the winch following the vehicle or braking its drum, the
/// tension reading biased both ways. No tick over the working load or the drum's speed, none
/// outside the sphere or below the ground. The take-offs 1.5 m above the winch, right after
/// the observer's reset, have the tension row and the ground row pull apart even with the
/// estimate as measured: the tension row is made soft there (flagged `TENSION_RELAXED`), and
/// no tick is the maximum brake (before, every one of these cells had some, 4 to 85 in the
/// full sweep).
#[test]
fn the_tethers_limits_hold_through_a_held_and_a_following_drum() {
    let g = grid(&format!("name = \"reduced-tether\"\n{REDUCED_TETHER}"));
    let cells = run_grid(&g, jobs(), false);
    assert_eq!(cells.len(), 2 * 2 * 2 * 2 * 2);
    let mut held_peak: f64 = 0.0;
    for c in &cells {
        assert_cell_held(c);
        assert_eq!(c.tension_over_ticks, 0, "over the working load: {c:?}");
        assert_eq!(c.payout_over_ticks, 0, "past the drum's speed: {c:?}");
        if c.params.start_altitude_m < 2.0 {
            assert!(
                c.tension_relaxed_ticks > 0,
                "the rows pull apart here: {c:?}"
            );
            assert_eq!(
                c.fallback_ticks, 0,
                "the maximum brake at a take-off: {c:?}"
            );
        }
        if c.params.tether.unwrap().winch == plant_sim::sweep::WinchCase::Holds {
            held_peak = held_peak.max(c.max_tension_n);
        }
    }
    // The vehicle leans on the held drum: the row lets it use the tension budget.
    assert!(
        held_peak > 10.0,
        "the held drum's tension peaked at {held_peak} N"
    );
}

/// The same cells with Leash commanding the winch and a slack floor of 8 N: the tether gets
/// taut from the start's 0.3 m of slack and stays at the floor or above from then on, within
/// the drum's speed and the working load, and the sphere and the ground hold. The take-offs
/// 1.5 m above the winch are the hard cells (BARRIER.md, "A drum Leash commands"): the vehicle
/// flies off past the winch's top faster than the drum pays out, under a nearly vertical
/// tether. Before the tangential and the follow rows, they went to 31.5 N of 30 here (46 N in
/// the full sweep), each with maximum-brake fallbacks.
#[test]
fn a_commanded_drum_keeps_the_tether_taut_within_its_limits() {
    let g = grid(&format!(
        "name = \"reduced-commanded\"\n{REDUCED_TETHER}commanded = [true]\nslack-floor-n = 8.0\n"
    ));
    let cells = run_grid(&g, jobs(), false);
    assert_eq!(cells.len(), 2 * 2 * 2 * 2 * 2);
    for c in &cells {
        assert_cell_held(c);
        assert_eq!(c.payout_over_ticks, 0, "past the drum's speed: {c:?}");
        assert!(c.taut_at_s.is_some_and(|t| t < 5.0), "never taut: {c:?}");
        assert_eq!(c.slack_ticks, 0, "slack after taut: {c:?}");
        // (Not its fallbacks: a Clarabel solve past the wall-time limit on a loaded machine
        // is one, flagged; wall time is for the benchmarks.)
        assert_eq!(c.tension_over_ticks, 0, "over the working load: {c:?}");
    }
}
