//! After construction and a warm-up, `SafetyFilter::filter` performs no heap allocation, on every
//! path: passthrough, exact fast path, Clarabel, infeasible, and every fallback; nor does the
//! `Supervisor` around it (states offered, refused and restarted, commands, silences, warm-ups).

mod common;
use common::{Rng, envelope_state, nominal_command};
use leash_contract::prelude::*;
use leash_filter::supervisor::{Arrival, StateAge, Supervisor};
use leash_filter::{FilterConfig, SafetyFilter};
use leash_testkit::{CountingAlloc, count_allocations};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

fn inputs(filter: &SafetyFilter) -> Vec<(VehicleState, NominalCommand)> {
    let mut rng = Rng::new(7);
    let mut v: Vec<_> = (0..2000)
        .map(|_| (envelope_state(filter, &mut rng), nominal_command(&mut rng)))
        .collect();
    // A stamped flight at 1 kHz, so that the observer updates and the period is measured (half
    // of it with a measured acceleration), then a 30 ms gap that resets the observer.
    let t0_ns = 1_000_000_000u64;
    for k in 0..3000u64 {
        let t = k as f64 * 1e-3;
        let stamp_ns = t0_ns + k * 1_000_000 + if k >= 2000 { 30_000_000 } else { 0 };
        let (s, c) = (0.3 * t).sin_cos();
        let state = VehicleState {
            seq: k + 1,
            stamp_ns,
            position_m: [9.0 * c, 9.0 * s, 4.0],
            velocity_mps: [-2.7 * s, 2.7 * c, 0.0],
            flags: if k % 2 == 0 {
                state_flags::ACCEL_VALID
            } else {
                0
            },
            accel_mps2: [-0.81 * c, -0.81 * s, 0.0],
            tether_length_m: 10.0,
            ..Default::default()
        };
        let nominal = NominalCommand {
            seq: k + 1,
            stamp_ns,
            accel_mps2: [3.0 * c, 3.0 * s, 0.5],
            ..Default::default()
        };
        v.push((state, nominal));
    }
    // Infeasible: far outside the sphere, racing outward.
    v.push((
        VehicleState {
            position_m: [20.0, 0.0, 5.0],
            velocity_mps: [10.0, 0.0, 0.0],
            ..Default::default()
        },
        NominalCommand {
            accel_mps2: [5.0, 0.0, 0.0],
            ..Default::default()
        },
    ));
    // Bad inputs of every kind.
    v.push((
        VehicleState {
            position_m: [f64::NAN, 0.0, 1.0],
            ..Default::default()
        },
        NominalCommand::default(),
    ));
    v.push((
        VehicleState {
            velocity_mps: [1e308, 0.0, 0.0],
            ..Default::default()
        },
        NominalCommand::default(),
    ));
    v.push((
        VehicleState {
            tether_length_m: -1.0,
            ..Default::default()
        },
        NominalCommand::default(),
    ));
    v.push((
        VehicleState::default(),
        NominalCommand {
            accel_mps2: [f64::INFINITY, 0.0, 0.0],
            ..Default::default()
        },
    ));
    v.push((
        VehicleState::default(),
        NominalCommand {
            yaw_rad: 1e308,
            ..Default::default()
        },
    ));
    v
}

/// The inputs with the drum's speed in every state, as a winch Leash commands reports it.
fn with_drum_rate(
    mut v: Vec<(VehicleState, NominalCommand)>,
) -> Vec<(VehicleState, NominalCommand)> {
    for (k, (s, n)) in v.iter_mut().enumerate() {
        s.flags |= state_flags::TETHER_RATE_VALID;
        s.tether_rate_mps = ((k % 7) as f64 - 3.0) * 0.3;
        n.winch_torque_nm = ((k % 5) as f64 - 2.0) * 3.0;
    }
    v
}

fn count_steady_state_allocations(config: FilterConfig) -> (u64, u32) {
    let mut filter = SafetyFilter::new(config).unwrap();
    let inputs = if filter.config().tether.commands_winch {
        with_drum_rate(inputs(&filter))
    } else {
        inputs(&filter)
    };
    let mut checksum = 0.0;
    for (s, n) in &inputs {
        checksum += filter.filter(s, n).accel_mps2[0];
    }
    let o = filter.observer();
    assert!(o.updates() >= 2900 && o.resets() > 0 && filter.measured_period_s() > 0.0);
    let updates_before = o.updates();
    let mut clarabel_ticks = 0;
    let ((), allocs) = count_allocations(|| {
        for _ in 0..3 {
            for (s, n) in &inputs {
                let out = filter.filter(s, n);
                clarabel_ticks += (out.iterations > 0) as u32;
                checksum += out.accel_mps2[0];
            }
        }
    });
    assert!(checksum.is_finite());
    assert!(
        filter.observer().updates() > updates_before,
        "the observer ran while counted"
    );
    (allocs, clarabel_ticks)
}

/// One pass of the supervisor over the inputs, on every path it decides: fresh, stale (every
/// 7th command 50 ms late), refused states (every 11th), refused commands (every 13th),
/// silences (every 17th), a restarted stream (every 500th) and a warm-up before each tick.
fn supervise(sup: &mut Supervisor, inputs: &[(VehicleState, NominalCommand)]) -> f64 {
    let mut checksum = 0.0;
    for (k, (s, n)) in inputs.iter().enumerate() {
        if k % 11 == 0 {
            sup.refuse_state(FallbackReason::OutOfOrder);
        } else {
            sup.offer_state(*s, k % 500 == 0);
        }
        sup.warm();
        let now = s.stamp_ns + if k % 7 == 0 { 50_000_000 } else { 1_000_000 };
        let refused = (k % 13 == 0).then_some(FallbackReason::ContractMismatch);
        let arrival = if k % 17 == 0 {
            Arrival::Silence
        } else {
            Arrival::Command {
                nominal: n,
                refused,
            }
        };
        checksum += sup.tick(arrival, now).accel_mps2[0];
    }
    checksum
}

/// All the paths, one after the other (the counter is global, so not in parallel tests).
#[test]
fn steady_state_filter_does_not_allocate() {
    let filter = SafetyFilter::new(FilterConfig::default()).unwrap();
    let supervised = inputs(&filter);
    let mut sup = Supervisor::new(filter, StateAge::default());
    let warm = supervise(&mut sup, &supervised);
    let resets = sup.filter().observer().resets();
    let (checksum, allocs) = count_allocations(|| supervise(&mut sup, &supervised));
    assert!(warm.is_finite() && checksum.is_finite());
    assert!(
        sup.filter().observer().resets() > resets,
        "restarts were supervised"
    );
    assert_eq!(allocs, 0, "{allocs} allocations in the supervisor");

    let (allocs, _) = count_steady_state_allocations(FilterConfig::default());
    assert_eq!(allocs, 0, "{allocs} allocations with the exact path on");
    // With the exact path off every modified tick goes through Clarabel.
    let mut clarabel_only = FilterConfig::default();
    clarabel_only.solver.fast_path = false;
    let (allocs, clarabel_ticks) = count_steady_state_allocations(clarabel_only);
    assert!(
        clarabel_ticks > 1000,
        "the Clarabel path must be exercised, got {clarabel_ticks}"
    );
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in {clarabel_ticks} Clarabel ticks"
    );
    // With the prediction over the delay: the command history's ring is the filter's own.
    let mut predicted = FilterConfig::default();
    predicted.barrier.predict_delay = true;
    let mut filter = SafetyFilter::new(predicted.clone()).unwrap();
    for (s, n) in &inputs(&filter) {
        filter.filter(s, n);
    }
    assert!(
        filter.prediction_stats().unwrap().predicted > 1000,
        "{:?}",
        filter.prediction_stats()
    );
    let (allocs, _) = count_steady_state_allocations(predicted.clone());
    assert_eq!(allocs, 0, "{allocs} allocations with the prediction on");
    // With the tether's tension row, binding on some of the envelope's states.
    let mut tension = predicted;
    tension.tether.working_load_n = Some(30.0);
    let mut commanded = tension.clone();
    let mut filter = SafetyFilter::new(tension.clone()).unwrap();
    let tension_inputs = inputs(&filter);
    let binding = tension_inputs
        .iter()
        .filter(|(s, n)| {
            filter.filter(s, n).active_constraints & leash_contract::constraint_bit::TENSION != 0
        })
        .count();
    assert!(binding > 10, "the tension row bound on {binding} ticks");
    let (allocs, _) = count_steady_state_allocations(tension);
    assert_eq!(allocs, 0, "{allocs} allocations with the tension row");
    // A drum Leash commands, with a slack floor: the drum's rows, its variable in the QP (the
    // exact path's slice, and Clarabel's fourth column with the exact path off).
    let t = &mut commanded.tether;
    t.commands_winch = true;
    t.drum_torque_limit_nm = Some(5.0);
    t.drum_speed_limit_mps = Some(1.0);
    t.slack_floor_n = Some(8.0);
    let (allocs, _) = count_steady_state_allocations(commanded.clone());
    assert_eq!(allocs, 0, "{allocs} allocations with a commanded drum");
    commanded.solver.fast_path = false;
    let (allocs, clarabel_ticks) = count_steady_state_allocations(commanded);
    assert!(clarabel_ticks > 1000, "{clarabel_ticks} Clarabel ticks");
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in {clarabel_ticks} Clarabel ticks with a commanded drum"
    );
}
