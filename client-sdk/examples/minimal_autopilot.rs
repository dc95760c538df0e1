//! A minimal autopilot loop: a point mass flown towards a target outside the tether sphere,
//! every command passed through `filter-daemon`.
//!
//! Start the daemon, then this:
//! ```text
//! cargo run --release -p filter-daemon -- run --vehicle demo &
//! cargo run --release -p client-sdk --example minimal_autopilot -- demo
//! ```

use client_sdk::prelude::*;
use std::time::{Duration, Instant};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let vehicle = std::env::args().nth(1).unwrap_or_else(|| "demo".to_owned());
    let mut client = Client::builder()
        .vehicle(&vehicle)
        .deadline(Duration::from_millis(20))
        .create()?;
    let dt = 0.001;
    let (mut p, mut v) = ([0.0f64, 0.0, 2.0], [0.0f64; 3]);
    let target = [30.0, 0.0, 5.0];
    let (mut max_r, mut fallbacks, mut unavailable) = (0.0f64, 0, 0);
    let period = Duration::from_millis(1);
    let mut next = Instant::now();
    for _ in 0..10_000 {
        // Cascaded P-PD position control with a 3 m/s speed limit: it knows nothing of the tether.
        let mut v_des = [0.0; 3];
        for i in 0..3 {
            v_des[i] = 1.2 * (target[i] - p[i]);
        }
        let n = (v_des.iter().map(|x| x * x).sum::<f64>()).sqrt();
        let scale = if n > 3.0 { 3.0 / n } else { 1.0 };
        let u_nom = [0, 1, 2].map(|i| 2.5 * (v_des[i] * scale - v[i]));
        let state = VehicleState {
            position_m: p,
            velocity_mps: v,
            tether_length_m: 13.0,
            ..Default::default()
        };
        let nominal = NominalCommand {
            accel_mps2: u_nom,
            ..Default::default()
        };
        let u = match client.filter(&state, &nominal, client.deadline()) {
            Ok(cmd) => {
                fallbacks += cmd.is_fallback() as u32;
                cmd.accel_mps2
            }
            Err(ClientError::DaemonUnavailable { .. }) => {
                unavailable += 1;
                v.map(|x| -2.0 * x) // brake on our own
            }
            Err(e) => return Err(e.into()),
        };
        for i in 0..3 {
            p[i] += v[i] * dt;
            v[i] += u[i] * dt;
        }
        max_r = max_r.max(p.iter().map(|x| x * x).sum::<f64>().sqrt());
        next += period;
        std::thread::sleep(next.saturating_duration_since(Instant::now()));
    }
    println!(
        "max radius {max_r:.3} m (L_max 13 m), fallbacks {fallbacks}, daemon unavailable {unavailable}"
    );
    Ok(())
}
