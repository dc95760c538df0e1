//! `leash-mavlink identify`: the autopilot's acceleration path, measured rather than assumed.
//!
//! It flies small horizontal acceleration steps in GUIDED (ArduPilot) or OFFBOARD (PX4), at a
//! height the operator has already brought the vehicle to, records the velocity the autopilot
//! reports, and fits what the barrier's margin assumes: the realised acceleration follows
//! `g·u(t − θ)` through a first-order lag `τ`, less a linear drag `c·v`. The margin's lag is
//! `θ + τ` (`barrier.inner-loop-lag-s`). The fit also gives the gain `g` (how much of the
//! command the vehicle realises), the drag rate `c` and the largest jerk seen. Without the drag
//! term a vehicle with much drag (PX4's SIH quadrotor: 1 N·s/m on 1 kg) reads as one that
//! realises half of its command.

use crate::frame::{
    encode, position_and_acceleration_ignored, position_and_velocity_ignored, split,
};
use mavlink::MavHeader;
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// One sample: time (s), the acceleration commanded along the test axis (m/s²) and the
/// velocity the autopilot reported along it (m/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time since the first sample, s.
    pub t: f64,
    /// Commanded acceleration, m/s².
    pub cmd: f64,
    /// Reported velocity, m/s.
    pub vel: f64,
}

/// What the step response says of the acceleration path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    /// Dead time θ, s.
    pub dead_time_s: f64,
    /// First-order lag τ, s.
    pub lag_s: f64,
    /// Share of the commanded acceleration realised, g.
    pub gain: f64,
    /// Linear drag rate c (drag over mass), 1/s.
    pub drag_per_s: f64,
    /// RMS velocity error of the fitted model, m/s.
    pub rms_mps: f64,
    /// Largest jerk of the measured acceleration (velocity differenced over 0.1 s), m/s³.
    pub peak_jerk_mps3: f64,
    /// What `barrier.predict-delay` would have missed: over a horizon of the margin's lag, the
    /// largest error of the velocity predicted with the commands read as a dead time of that
    /// lag (with the fitted gain and drag), divided by the horizon, m/s². For steps of the
    /// size flown; larger command steps miss more.
    pub prediction_error_mps2: f64,
    /// The largest change of the command flown, m/s².
    pub largest_step_mps2: f64,
    /// The same error over the horizons whose commands held still over [`SETTLE_S`] before
    /// them (`None`: no such horizon was flown), m/s².
    pub steady_error_mps2: Option<f64>,
    /// How much more it missed per m/s² the commands spread over that window, m/s² per m/s².
    pub error_per_step: f64,
}

/// The window over which a command step is taken to still show in what the loop realises, s
/// (`robust.inner-loop-settle-s`): a 2 m/s² reversal through a 5 m/s³ jerk limit and 0.25 s of
/// dead time is over in 0.65 s.
pub const SETTLE_S: f64 = 1.0;

impl Fit {
    /// The lag the barrier's margin should assume: dead time plus lag, rounded up to 10 ms.
    pub fn margin_lag_s(&self) -> f64 {
        ((self.dead_time_s + self.lag_s) * 100.0).ceil() / 100.0
    }

    /// The `[filter.barrier]` and `[filter.robust]` keys to fly with, as TOML.
    pub fn keys(&self) -> String {
        let mut out = format!(
            "[filter.barrier]\n# measured by leash-mavlink identify: dead time {:.3} s + lag {:.3} s\ninner-loop-lag-s = {:.2}\nidentified-inner-loop-lag-s = {:.2}\n",
            self.dead_time_s,
            self.lag_s,
            self.margin_lag_s(),
            self.margin_lag_s()
        );
        if self.drag_per_s > 0.05 {
            // Drag the filter does not model only slows an outward vehicle further, so it is
            // reported, not prescribed: vehicle.drag-coeff-nspm may take up to c × mass.
            out += &format!(
                "# linear drag {:.2} /s: vehicle.drag-coeff-nspm up to {:.2} × the mass (kg)\n",
                self.drag_per_s, self.drag_per_s
            );
        }
        out += &format!(
            "# barrier.predict-delay: read as a dead time of {:.2} s, the commands' prediction missed by up to {:.2} m/s² over it, for command steps of {:.1} m/s²\n\n[filter.robust]\n",
            self.margin_lag_s(),
            self.prediction_error_mps2,
            self.largest_step_mps2
        );
        if (self.gain - 1.0).abs() > 0.05 {
            out += &format!(
                "# the vehicle realised {:.0} % of the commanded acceleration\nmass-error = {:.2}\n",
                self.gain * 100.0,
                (1.0 - self.gain.min(1.0 / self.gain)).abs().max(0.2)
            );
        }
        out += &format!(
            "# with barrier.predict-delay: the error measured, rounded up to 0.1 m/s² (steps larger than {:.1} m/s² miss more)\ninner-loop-error-mps2 = {:.1}\n",
            self.largest_step_mps2,
            (self.prediction_error_mps2 * 10.0).ceil() / 10.0
        );
        match self.steady_error_mps2 {
            Some(steady) => {
                out += &format!(
                    "# while the commands held still over {SETTLE_S:.1} s it missed by up to {steady:.2} m/s², and {:.3} more per m/s² they spread (rounded up)\ninner-loop-steady-error-mps2 = {:.1}\ninner-loop-error-per-step = {:.2}\ninner-loop-settle-s = {SETTLE_S:.1}\n",
                    self.error_per_step,
                    (steady * 10.0).ceil() / 10.0,
                    (self.error_per_step * 20.0).ceil() / 20.0
                );
            }
            None => {
                out += &format!(
                    "# no command held still over {SETTLE_S:.1} s: steps held longer measure the steady error (robust.inner-loop-steady-error-mps2)\n"
                );
            }
        }
        out
    }
}

/// The velocity of the model `a_r' = (u(t − θ) − a_r)/τ`, `v' = a_r − c·v`, from zero
/// velocity and zero realised acceleration (unit gain), and the free decay `e^(−c·t)` of a unit
/// initial velocity: the measured velocity is `g·response + v₀·decay`.
fn unit_response(samples: &[Sample], dead: f64, lag: f64, drag: f64) -> (Vec<f64>, Vec<f64>) {
    let mut response = Vec::with_capacity(samples.len());
    let mut decay = Vec::with_capacity(samples.len());
    let (mut a, mut v) = (0.0, 0.0);
    let mut j = 0; // the command in force at t − θ
    for (i, s) in samples.iter().enumerate() {
        if i > 0 {
            let dt = s.t - samples[i - 1].t;
            while j + 1 < samples.len() && samples[j + 1].t <= samples[i - 1].t - dead {
                j += 1;
            }
            let u = if samples[i - 1].t - dead >= samples[0].t {
                samples[j].cmd
            } else {
                0.0
            };
            // Exact for a command held over the step: a(s) = u + (a − u)·e^(−s/τ), and v
            // integrates it through e^(−c·(dt − s)).
            let k = (-dt / lag).exp();
            let kc = (-drag * dt).exp();
            let forced = if drag > 1e-9 { (1.0 - kc) / drag } else { dt };
            let rate = drag - 1.0 / lag;
            let transient = if rate.abs() > 1e-9 {
                kc * ((dt * rate).exp() - 1.0) / rate
            } else {
                dt * kc
            };
            v = v * kc + u * forced + (a - u) * transient;
            a = u + (a - u) * k;
        }
        response.push(v);
        decay.push((-drag * (s.t - samples[0].t)).exp());
    }
    (response, decay)
}

/// The best gain for `(dead, lag, drag)` in closed form and its squared error.
fn fit_at(samples: &[Sample], dead: f64, lag: f64, drag: f64) -> Option<(f64, f64)> {
    let (model, decay) = unit_response(samples, dead, lag, drag);
    let v0 = samples[0].vel;
    let meas = samples.iter().zip(&decay).map(|(s, d)| s.vel - v0 * d);
    let mm: f64 = model.iter().map(|m| m * m).sum();
    if mm <= 0.0 {
        return None;
    }
    let g = model
        .iter()
        .zip(meas.clone())
        .map(|(m, v)| m * v)
        .sum::<f64>()
        / mm;
    let sse = model
        .iter()
        .zip(meas)
        .map(|(m, v)| (g * m - v).powi(2))
        .sum();
    Some((g, sse))
}

/// Fits dead time, lag, drag and gain to a step response by least squares: a grid (dead time
/// 0 to 0.5 s and lag 0.01 to 1 s in 10 ms steps, drag 0 to 3 /s in 0.1 steps), then a finer
/// one about its best (5 ms, 0.02 /s); the gain in closed form.
pub fn fit(samples: &[Sample]) -> Option<Fit> {
    if samples.len() < 20 || samples.iter().all(|s| s.cmd == 0.0) {
        return None;
    }
    type Best = Option<(f64, f64, f64, f64, f64)>;
    let try_at = |best: &mut Best, dead: f64, lag: f64, drag: f64| {
        if let Some((g, sse)) = fit_at(samples, dead, lag, drag)
            && best.is_none_or(|b| sse < b.4)
        {
            *best = Some((dead, lag, drag, g, sse));
        }
    };
    let mut best: Best = None;
    for di in 0..=50 {
        for li in 1..=100 {
            for ci in 0..=30 {
                try_at(
                    &mut best,
                    di as f64 * 0.01,
                    li as f64 * 0.01,
                    ci as f64 * 0.1,
                );
            }
        }
    }
    let (d0, l0, c0, _, _) = best?;
    for di in -2..=2 {
        for li in -2..=2 {
            for ci in -5..=5 {
                let (dead, lag, drag) = (
                    d0 + di as f64 * 0.005,
                    l0 + li as f64 * 0.005,
                    c0 + ci as f64 * 0.02,
                );
                if dead >= 0.0 && lag >= 0.005 && drag >= 0.0 {
                    try_at(&mut best, dead, lag, drag);
                }
            }
        }
    }
    let (dead, lag, drag, gain, sse) = best?;
    let mut fit = Fit {
        dead_time_s: dead,
        lag_s: lag,
        gain,
        drag_per_s: drag,
        rms_mps: (sse / samples.len() as f64).sqrt(),
        peak_jerk_mps3: peak_jerk(samples),
        prediction_error_mps2: 0.0,
        largest_step_mps2: samples
            .windows(2)
            .map(|w| (w[1].cmd - w[0].cmd).abs())
            .fold(0.0, f64::max),
        steady_error_mps2: None,
        error_per_step: 0.0,
    };
    let errors = prediction_errors(samples, fit.margin_lag_s(), gain, drag);
    fit.prediction_error_mps2 = errors.iter().map(|e| e.1).fold(0.0, f64::max);
    // The filter's model: ε = min(ε_max, ε_steady + ρ·spread), with ε_steady what the horizons
    // of still commands missed and ρ the least slope that covers every other one.
    let still = errors
        .iter()
        .filter(|e| e.0 <= 1e-9)
        .map(|e| e.1)
        .reduce(f64::max);
    if let Some(steady) = still {
        fit.steady_error_mps2 = Some(steady);
        fit.error_per_step = errors
            .iter()
            .filter(|e| e.0 > 1e-9)
            .map(|e| (e.1 - steady) / e.0)
            .fold(0.0, f64::max);
    }
    Some(fit)
}

/// For each sample: the spread of the commands the prediction knew (those in force from
/// [`SETTLE_S`] before it to `dead` before the horizon's end, as their largest distance from
/// the newest), and the error of the velocity predicted over a horizon `dead` from it, with
/// the command read as a dead time `dead` (times `gain`, less the drag `c·v` at the measured
/// velocity), divided by the horizon, m/s².
fn prediction_errors(samples: &[Sample], dead: f64, gain: f64, drag: f64) -> Vec<(f64, f64)> {
    let cmd_at = |t: f64| {
        let i = samples.partition_point(|s| s.t <= t);
        if i == 0 { 0.0 } else { samples[i - 1].cmd }
    };
    let end = samples.last().map_or(0.0, |s| s.t);
    let horizon = dead.max(0.02);
    let mut errors = Vec::new();
    for (i, s0) in samples.iter().enumerate() {
        if s0.t < dead || s0.t + horizon > end {
            continue;
        }
        let mut v = s0.vel;
        let mut j = i;
        while j + 1 < samples.len() && samples[j + 1].t <= s0.t + horizon {
            let (a, b) = (samples[j], samples[j + 1]);
            v += (gain * cmd_at(a.t - dead) - drag * a.vel) * (b.t - a.t);
            j += 1;
        }
        let last = samples[j];
        let err = (last.vel - v).abs() / (last.t - s0.t).max(1e-3);
        if last.t - s0.t > 0.5 * horizon {
            let newest = cmd_at(last.t - dead);
            let spread = samples
                .iter()
                .filter(|s| s.t > s0.t - SETTLE_S && s.t <= last.t - dead)
                .map(|s| s.cmd)
                .chain([cmd_at(s0.t - SETTLE_S)])
                .map(|c| (c - newest).abs())
                .fold(0.0, f64::max);
            errors.push((spread, err));
        }
    }
    errors
}

/// The largest jerk of the acceleration measured by differencing the velocity over 0.1 s.
fn peak_jerk(samples: &[Sample]) -> f64 {
    let at = |t: f64| {
        let i = samples.partition_point(|s| s.t < t).min(samples.len() - 1);
        samples[i]
    };
    let accel = |t: f64| {
        let (a, b) = (at(t - 0.05), at(t + 0.05));
        if b.t > a.t {
            (b.vel - a.vel) / (b.t - a.t)
        } else {
            0.0
        }
    };
    let end = samples.last().map_or(0.0, |s| s.t);
    let mut peak = 0.0f64;
    let mut t = 0.2;
    while t < end - 0.2 {
        peak = peak.max(((accel(t + 0.05) - accel(t - 0.05)) / 0.1).abs());
        t += 0.02;
    }
    peak
}

/// How `identify` flies.
#[derive(Debug, Clone)]
pub struct IdentifyConfig {
    /// Where the autopilot sends its MAVLink stream.
    pub listen: SocketAddr,
    /// The autopilot's system and component.
    pub target: (u8, u8),
    /// Step size, m/s².
    pub accel_mps2: f64,
    /// Length of each step, s.
    pub step_s: f64,
    /// Step pairs (out and back).
    pub repeats: u32,
    /// Horizontal direction of the steps, degrees from north.
    pub bearing_deg: f64,
    /// Lowest height above the local origin to fly at, m.
    pub min_alt_m: f64,
    /// How long to wait for the autopilot to be airborne in GUIDED or OFFBOARD, s.
    pub wait_s: f64,
}

/// Flies the steps and fits them. The vehicle must be airborne in GUIDED or OFFBOARD, at least
/// `min_alt_m` up; the steps leave it where it started within a few metres, and end with a
/// zero-velocity hold.
pub fn run(cfg: &IdentifyConfig) -> anyhow::Result<(Fit, Vec<Sample>)> {
    let sock = UdpSocket::bind(cfg.listen)?;
    sock.set_read_timeout(Some(Duration::from_millis(5)))?;
    let me = MavHeader {
        system_id: 255,
        component_id: crate::bridge::BRIDGE_COMPONENT,
        sequence: 0,
    };
    let (sys, comp) = cfg.target;
    let mut peer = None;
    let mut mode = None;
    let mut vel = None;
    let mut alt = None;
    let mut buf = [0u8; 2048];
    let mut read = |peer: &mut Option<SocketAddr>,
                    mode: &mut Option<(MavAutopilot, u32)>,
                    vel: &mut Option<(Instant, [f64; 3])>,
                    alt: &mut Option<f64>| {
        // Drains what has come, for at most 10 ms: PX4 streams some 400 frames a second on its
        // offboard link, more often than the read timeout, so "until nothing comes" never ends.
        let until = Instant::now() + Duration::from_millis(10);
        while Instant::now() < until
            && let Ok((n, from)) = sock.recv_from(&mut buf)
        {
            let Ok(frames) = split(&buf[..n]) else {
                continue;
            };
            for f in frames {
                if f.header.system_id != u32::from(sys) || f.header.component_id != comp {
                    continue;
                }
                *peer = Some(from);
                match f.message {
                    Some(MavMessage::HEARTBEAT(h)) => *mode = Some((h.autopilot, h.custom_mode)),
                    Some(MavMessage::LOCAL_POSITION_NED(p)) => {
                        *vel = Some((Instant::now(), [p.vx, p.vy, p.vz].map(f64::from)));
                        *alt = Some(-f64::from(p.z));
                    }
                    _ => {}
                }
            }
        }
    };
    let send = |peer: SocketAddr, m: &MavMessage| {
        let _ = sock.send_to(&encode(me, m), peer);
    };
    let start = Instant::now();
    let wait = Duration::from_secs_f64(cfg.wait_s.max(1.0));
    let ready = |mode: Option<(MavAutopilot, u32)>, alt: Option<f64>| {
        let guided = match mode {
            Some((MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, m)) => m == 4,
            Some((MavAutopilot::MAV_AUTOPILOT_PX4, m)) => (m >> 16) & 0xFF == 6,
            _ => false,
        };
        (guided, alt.unwrap_or(0.0) >= cfg.min_alt_m)
    };
    // Hold: zero velocity, the autopilot's own loop.
    use PositionTargetTypemask as T;
    let hold = SET_POSITION_TARGET_LOCAL_NED_DATA {
        target_system: sys,
        target_component: comp,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
        type_mask: position_and_acceleration_ignored()
            | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
            | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
        ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
    };
    loop {
        read(&mut peer, &mut mode, &mut vel, &mut alt);
        let (guided, high) = ready(mode, alt);
        if guided && high && vel.is_some() {
            break;
        }
        // PX4 enters OFFBOARD only over a setpoint stream that is already running: while the
        // vehicle is up but not yet there, stream the zero-velocity hold it will fly.
        if let (Some(p), Some((MavAutopilot::MAV_AUTOPILOT_PX4, _)), true) = (peer, mode, high) {
            send(p, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(hold.clone()));
        }
        if start.elapsed() > wait {
            anyhow::ensure!(
                vel.is_some() && mode.is_some(),
                "no HEARTBEAT and LOCAL_POSITION_NED from system {sys} component {comp} on {}",
                cfg.listen
            );
            anyhow::ensure!(
                guided,
                "the autopilot ({mode:?}) is not in GUIDED or OFFBOARD: fly it there first"
            );
            anyhow::bail!(
                "{:.1} m up, below --min-alt-m {}: climb first",
                alt.unwrap_or(0.0),
                cfg.min_alt_m
            );
        }
        if let Some(p) = peer {
            send(
                p,
                &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: 32.0,
                    param2: 20_000.0,
                    command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    target_system: sys,
                    target_component: comp,
                    ..COMMAND_LONG_DATA::default()
                }),
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let peer = peer.expect("a peer once frames came");
    let dir = cfg.bearing_deg.to_radians();
    let (dn, de) = (dir.cos(), dir.sin());
    // Settle, then out-and-back pairs, alternating their sign so the vehicle comes back.
    let mut plan = vec![(1.0, 0.0)];
    for r in 0..cfg.repeats {
        let s = if r % 2 == 0 { 1.0 } else { -1.0 };
        plan.push((cfg.step_s, s * cfg.accel_mps2));
        plan.push((cfg.step_s, -s * cfg.accel_mps2));
        plan.push((cfg.step_s, 0.0));
    }
    let mut samples = Vec::new();
    let t0 = Instant::now();
    let mut last_vel_at = None;
    for (duration, a) in plan {
        let until = Instant::now() + Duration::from_secs_f64(duration);
        while Instant::now() < until {
            let sp = SET_POSITION_TARGET_LOCAL_NED_DATA {
                target_system: sys,
                target_component: comp,
                coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
                type_mask: position_and_velocity_ignored()
                    | T::POSITION_TARGET_TYPEMASK_YAW_IGNORE
                    | T::POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE,
                afx: (a * dn) as f32,
                afy: (a * de) as f32,
                ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
            };
            send(peer, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp));
            let tick = Instant::now() + Duration::from_millis(20);
            while Instant::now() < tick {
                read(&mut None, &mut None, &mut vel, &mut None);
                if let Some((at, v)) = vel
                    && last_vel_at != Some(at)
                {
                    last_vel_at = Some(at);
                    samples.push(Sample {
                        t: (at - t0).as_secs_f64(),
                        cmd: a,
                        vel: v[0] * dn + v[1] * de,
                    });
                }
            }
        }
    }
    send(
        peer,
        &MavMessage::SET_POSITION_TARGET_LOCAL_NED(hold.clone()),
    );
    let fit = fit(&samples).ok_or_else(|| anyhow::anyhow!("too few velocity samples to fit"))?;
    Ok((fit, samples))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Steps through a known path, sampled at 50 Hz with the command held 20 ms.
    fn synthetic(dead: f64, lag: f64, gain: f64, jerk: Option<f64>) -> Vec<Sample> {
        synthetic_with_drag(dead, lag, gain, jerk, 0.0)
    }

    fn synthetic_with_drag(
        dead: f64,
        lag: f64,
        gain: f64,
        jerk: Option<f64>,
        drag: f64,
    ) -> Vec<Sample> {
        let (mut a, mut v) = (0.0f64, 0.0f64);
        let dt = 0.001;
        let mut out = Vec::new();
        let cmd_at = |t: f64| match t {
            t if t < 1.0 => 0.0,
            t if t < 3.0 => 1.0,
            t if t < 5.0 => -1.0,
            _ => 0.0,
        };
        let mut i = 0;
        while (i as f64) * dt < 7.0 {
            let t = i as f64 * dt;
            let target = gain * cmd_at(t - dead);
            let mut da = (target - a) / lag * dt;
            if let Some(j) = jerk {
                da = da.clamp(-j * dt, j * dt);
            }
            a += da;
            v += (a - drag * v) * dt;
            if i % 20 == 0 {
                out.push(Sample {
                    t,
                    cmd: cmd_at(t),
                    vel: v,
                });
            }
            i += 1;
        }
        out
    }

    #[test]
    fn the_fit_recovers_a_known_lag_dead_time_and_gain() {
        let f = fit(&synthetic(0.08, 0.15, 0.6, None)).unwrap();
        assert!((f.dead_time_s - 0.08).abs() < 0.025, "{f:?}");
        assert!((f.lag_s - 0.15).abs() < 0.025, "{f:?}");
        assert!((f.gain - 0.6).abs() < 0.02, "{f:?}");
        assert!(f.rms_mps < 0.01, "{f:?}");
        assert!((f.margin_lag_s() - 0.23).abs() < 0.03);
        // A gain far from 1 asks for a mass error that covers it.
        assert!(f.keys().contains("mass-error = 0.40"), "{}", f.keys());
    }

    #[test]
    fn a_jerk_limit_reads_as_a_longer_lag_and_a_bounded_jerk() {
        // A fast loop (20 ms) behind a 5 m/s³ jerk limit: a 1 m/s² step takes 0.2 s, the
        // 2 m/s² reversal 0.4 s. A first-order lag is not that shape: the fit takes a lag
        // about as long as the ramps and a gain somewhat over 1 (which then asks for a mass
        // error that covers it: conservative, not wrong).
        let f = fit(&synthetic(0.0, 0.02, 1.0, Some(5.0))).unwrap();
        assert!(f.margin_lag_s() >= 0.15, "{f:?}");
        assert!(f.peak_jerk_mps3 < 7.0 && f.peak_jerk_mps3 > 3.0, "{f:?}");
        assert!((f.gain - 1.0).abs() < 0.15, "{f:?}");
    }

    #[test]
    fn drag_is_fitted_as_drag_not_as_a_lost_gain() {
        // PX4's SIH quadrotor: 1 N·s/m of drag on 1 kg. The velocity of a 2 s step saturates
        // toward u/c, which a fit without drag reads as a gain near one half.
        let f = fit(&synthetic_with_drag(0.1, 0.05, 1.0, None, 1.0)).unwrap();
        assert!((f.drag_per_s - 1.0).abs() < 0.1, "{f:?}");
        assert!((f.gain - 1.0).abs() < 0.1, "{f:?}");
        assert!((f.margin_lag_s() - 0.15).abs() < 0.03, "{f:?}");
        assert!(!f.keys().contains("mass-error"), "{}", f.keys());
        assert!(f.keys().contains("linear drag 1.0"), "{}", f.keys());
        // And a vehicle without drag is fitted with none.
        let f = fit(&synthetic(0.1, 0.05, 1.0, None)).unwrap();
        assert!(f.drag_per_s < 0.05, "{f:?}");
    }

    #[test]
    fn the_prediction_error_is_small_through_a_dead_time_and_grows_with_a_jerk_limit() {
        // Nearly a dead time (a 5 ms lag): the commands' prediction is all but exact.
        let dead = fit(&synthetic(0.2, 0.005, 1.0, None)).unwrap();
        assert!(dead.prediction_error_mps2 < 0.15, "{dead:?}");
        assert!((dead.largest_step_mps2 - 2.0).abs() < 1e-9, "{dead:?}");
        // A 5 m/s³ jerk limit behind it: a 2 m/s² reversal takes 0.4 s, which a dead time
        // reads wrong by a good part of the step.
        let jerk = fit(&synthetic(0.1, 0.02, 1.0, Some(5.0))).unwrap();
        assert!(
            jerk.prediction_error_mps2 > 0.3 && jerk.prediction_error_mps2 < 2.0,
            "{jerk:?}"
        );
        assert!(
            jerk.keys().contains("inner-loop-error-mps2 = "),
            "{}",
            jerk.keys()
        );
        // Held still for a second, the loop has settled: what is left is noise and the first
        // response to the newest step, which a dead time does not have (a loop that answers
        // well before the dead time it is read as, like this one, has much of it), and the
        // step term carries the rest.
        let steady = jerk.steady_error_mps2.unwrap();
        assert!(steady <= jerk.prediction_error_mps2, "{jerk:?}");
        assert!(
            steady + 2.0 * jerk.error_per_step >= jerk.prediction_error_mps2 - 1e-9,
            "{jerk:?}"
        );
        assert!(dead.steady_error_mps2.unwrap() < 0.15, "{dead:?}");
        for key in [
            "inner-loop-steady-error-mps2 = ",
            "inner-loop-error-per-step = ",
            "inner-loop-settle-s = 1.0",
        ] {
            assert!(jerk.keys().contains(key), "{key}: {}", jerk.keys());
        }
    }

    #[test]
    fn steps_closer_than_the_settle_window_leave_no_steady_horizon() {
        let samples: Vec<Sample> = (0..400)
            .map(|i| {
                let t = i as f64 * 0.02;
                let cmd = if (i / 25) % 2 == 0 { 1.0 } else { -1.0 };
                Sample { t, cmd, vel: 0.0 }
            })
            .collect();
        let errors = prediction_errors(&samples, 0.25, 1.0, 0.0);
        assert!(!errors.is_empty() && errors.iter().all(|e| e.0 >= 1.0));
    }

    #[test]
    fn the_committed_ardupilot_samples_refit_to_the_committed_keys() {
        let samples: Vec<Sample> = include_str!("../sitl/identify-steps.csv")
            .lines()
            .skip(1)
            .map(|l| {
                let f: Vec<f64> = l.split(',').map(|x| x.parse().unwrap()).collect();
                Sample {
                    t: f[0],
                    cmd: f[1],
                    vel: f[2],
                }
            })
            .collect();
        let fit = fit(&samples).unwrap();
        // These samples are an earlier run's than the committed keys' (0.25 s): the lag the
        // flights declare covers them.
        let committed: f64 = include_str!("../sitl/identified.toml")
            .lines()
            .find_map(|l| l.strip_prefix("inner-loop-lag-s = "))
            .unwrap()
            .parse()
            .unwrap();
        assert!(fit.margin_lag_s() <= committed, "{fit:?}");
        // What the SITL flights declare for the prediction covers what these steps show.
        eprintln!("{}", fit.keys());
        assert!(
            fit.prediction_error_mps2 > 0.1 && fit.prediction_error_mps2 <= 1.0,
            "{fit:?}"
        );
        // And the step-dependent error they declare (`harness.py`) covers what it fits.
        let steady = fit.steady_error_mps2.unwrap();
        assert!(steady <= 0.4 && fit.error_per_step <= 0.2, "{fit:?}");
    }

    #[test]
    fn no_steps_no_fit() {
        let flat: Vec<Sample> = (0..100)
            .map(|i| Sample {
                t: i as f64 * 0.02,
                cmd: 0.0,
                vel: 0.0,
            })
            .collect();
        assert_eq!(fit(&flat), None);
        assert_eq!(fit(&flat[..5]), None);
    }
}
