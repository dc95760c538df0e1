//! The tick schema, and offline replay of recorded ticks through the same filter.
//!
//! One CSV schema for every record of what the filter saw and answered: `plant-sim` writes its
//! telemetry in it, `filter-daemon record` writes live traffic in it, and `filter-daemon replay`
//! reads it back. A row is one control tick: the state and the nominal command the filter was
//! given (the [`INPUT_COLUMNS`], some optional, see [`OPTIONAL_COLUMNS`]), and the command it
//! answered ([`OUTPUT_COLUMNS`]). Other columns (a simulator's ground truth, say) pass through.
//! Floats are written in Rust's shortest round-trip form, so a replay reads exactly the bits
//! that were recorded.

use crate::SafetyFilter;
use leash_contract::{
    CommandStatus, FallbackReason, FilteredCommand, NominalCommand, VehicleState,
};
use std::io::{Read, Write};

/// Required input columns, in the order they fill the state and the nominal command.
pub const INPUT_COLUMNS: [&str; 15] = [
    "stamp_ns",
    "px_m",
    "py_m",
    "pz_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "roll_rad",
    "pitch_rad",
    "yaw_rad",
    "tether_length_m",
    "tether_tension_n",
    "ax_nom_mps2",
    "ay_nom_mps2",
    "az_nom_mps2",
];

/// Input columns a recording carries and a hand-written file may leave out, with what their
/// absence means: the row number for the sequence numbers, `stamp_ns` for the nominal stamp,
/// `yaw_rad` for the yaw setpoint, zero for the rest.
pub const OPTIONAL_COLUMNS: [&str; 13] = [
    "state_seq",
    "nominal_seq",
    "nominal_stamp_ns",
    "roll_rate_radps",
    "pitch_rate_radps",
    "yaw_rate_radps",
    "state_flags",
    "ax_meas_mps2",
    "ay_meas_mps2",
    "az_meas_mps2",
    "yaw_nom_rad",
    "winch_torque_nom_nm",
    "tether_rate_mps",
];

/// The answer's columns. A replay writes them after the input's other columns; a recording
/// carries them, and a replay of a recording compares against them.
pub const OUTPUT_COLUMNS: [&str; 14] = [
    "ax_mps2",
    "ay_mps2",
    "az_mps2",
    "status",
    "reason",
    "tether_barrier",
    "solve_ns",
    "flags",
    "yaw_cmd_rad",
    "winch_torque_nm",
    "dx_mps2",
    "dy_mps2",
    "dz_mps2",
    "observer_error_mps2",
];

/// Every column of a tick row, inputs first: the header [`tick_fields`] fills.
pub fn tick_columns() -> impl Iterator<Item = &'static str> {
    INPUT_COLUMNS
        .iter()
        .chain(&OPTIONAL_COLUMNS)
        .chain(&OUTPUT_COLUMNS)
        .copied()
}

/// The fields of one tick row, in the order of [`tick_columns`].
pub fn tick_fields(
    state: &VehicleState,
    nominal: &NominalCommand,
    out: &FilteredCommand,
) -> Vec<String> {
    let f = |x: f64| x.to_string();
    let [px, py, pz] = state.position_m;
    let [vx, vy, vz] = state.velocity_mps;
    let [roll, pitch, yaw] = state.attitude_rad;
    let [wr, wp, wy] = state.body_rates_radps;
    let [ax, ay, az] = state.accel_mps2;
    let [nx, ny, nz] = nominal.accel_mps2;
    let mut row = vec![
        state.stamp_ns.to_string(),
        f(px),
        f(py),
        f(pz),
        f(vx),
        f(vy),
        f(vz),
        f(roll),
        f(pitch),
        f(yaw),
        f(state.tether_length_m),
        f(state.tether_tension_n),
        f(nx),
        f(ny),
        f(nz),
        state.seq.to_string(),
        nominal.seq.to_string(),
        nominal.stamp_ns.to_string(),
        f(wr),
        f(wp),
        f(wy),
        state.flags.to_string(),
        f(ax),
        f(ay),
        f(az),
        f(nominal.yaw_rad),
        f(nominal.winch_torque_nm),
        f(state.tether_rate_mps),
    ];
    row.extend(output_fields(out));
    row
}

fn output_fields(out: &FilteredCommand) -> [String; OUTPUT_COLUMNS.len()] {
    let status = out.status().map_or("unknown", CommandStatus::as_str);
    let reason = out.reason().map_or("unknown", FallbackReason::as_str);
    let [dx, dy, dz] = out.disturbance_mps2;
    [
        out.accel_mps2[0].to_string(),
        out.accel_mps2[1].to_string(),
        out.accel_mps2[2].to_string(),
        status.to_owned(),
        reason.to_owned(),
        out.tether_barrier_m2.to_string(),
        out.solve_ns.to_string(),
        out.flags.to_string(),
        out.yaw_rad.to_string(),
        out.winch_torque_nm.to_string(),
        dx.to_string(),
        dy.to_string(),
        dz.to_string(),
        out.observer_error_mps2.to_string(),
    ]
}

/// What a replay did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplaySummary {
    /// Rows read and written.
    pub rows: u64,
    /// Rows whose fields could not all be parsed (they come out as fallbacks).
    pub unparsable_rows: u64,
    /// Fallback rows.
    pub fallback_rows: u64,
    /// Rows that carried a recorded answer (the input had the [`OUTPUT_COLUMNS`]).
    pub recorded_rows: u64,
    /// Of those, rows whose replayed command differs from the recorded one in any bit of the
    /// acceleration, yaw or winch torque, or in status, reason or flags.
    pub differing_rows: u64,
    /// The first differing row (1-based), if any.
    pub first_difference: Option<u64>,
}

/// Why a replay could not run at all (bad rows never stop it).
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The header lacks a required column.
    #[error("input header lacks column `{0}`")]
    MissingColumn(&'static str),
    /// Reading or writing failed.
    #[error("csv: {0}")]
    Csv(#[from] csv::Error),
    /// Writing failed.
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
}

fn parse_u64(field: Option<&str>) -> Option<u64> {
    field.and_then(|v| v.parse::<u64>().ok())
}

fn parse_f64(field: Option<&str>) -> Option<f64> {
    field.and_then(|v| v.parse::<f64>().ok())
}

/// Replays `input` into `output`. A row that cannot be parsed, or holds NaN or Inf, becomes a
/// fallback row with its reason; it is never dropped and never aborts the run. When the input
/// is a recording (it has the [`OUTPUT_COLUMNS`]), those columns are replaced by the replayed
/// answer and the summary counts the rows that differ from what was recorded.
pub fn replay<R: Read, W: Write>(
    filter: &mut SafetyFilter,
    input: R,
    output: W,
) -> Result<ReplaySummary, ReplayError> {
    let mut reader = csv::ReaderBuilder::new()
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(input);
    let headers = reader.headers()?.clone();
    let find = |name: &str| headers.iter().position(|h| h == name);
    let mut index = [0usize; INPUT_COLUMNS.len()];
    for (slot, name) in index.iter_mut().zip(INPUT_COLUMNS) {
        *slot = find(name).ok_or(ReplayError::MissingColumn(name))?;
    }
    let optional = OPTIONAL_COLUMNS.map(find);
    let recorded = OUTPUT_COLUMNS.map(find);
    let is_recording = recorded.iter().all(Option::is_some);
    // Pass-through columns: everything but a recording's answer, which the replay rewrites.
    let keep: Vec<usize> = (0..headers.len())
        .filter(|i| !recorded.contains(&Some(*i)))
        .collect();
    let mut writer = csv::WriterBuilder::new().flexible(true).from_writer(output);
    let mut out_header: Vec<&str> = keep.iter().map(|&i| &headers[i]).collect();
    out_header.extend(OUTPUT_COLUMNS);
    writer.write_record(&out_header)?;
    let mut summary = ReplaySummary::default();
    let mut record = csv::StringRecord::new();
    loop {
        match reader.read_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            // A malformed line (e.g. invalid UTF-8) still yields one fallback row.
            Err(_) => record = csv::StringRecord::from(vec![""; headers.len()]),
        }
        summary.rows += 1;
        let mut values = [f64::NAN; INPUT_COLUMNS.len()];
        let mut parsed_all = true;
        for (v, &i) in values.iter_mut().zip(&index).skip(1) {
            match parse_f64(record.get(i)) {
                Some(x) => *v = x,
                None => parsed_all = false,
            }
        }
        let stamp_ns = parse_u64(record.get(index[0]));
        parsed_all &= stamp_ns.is_some();
        summary.unparsable_rows += u64::from(!parsed_all);
        let stamp_ns = stamp_ns.unwrap_or(0);
        let opt = |k: usize| optional[k].and_then(|i| record.get(i));
        let opt_f64 = |k: usize, default: f64| opt(k).map_or(Some(default), |v| v.parse().ok());
        let opt_u64 = |k: usize, default: u64| opt(k).map_or(Some(default), |v| v.parse().ok());
        // An optional column that is present but unparsable poisons the row like a required one.
        let rates = [opt_f64(3, 0.0), opt_f64(4, 0.0), opt_f64(5, 0.0)];
        let accel = [opt_f64(7, 0.0), opt_f64(8, 0.0), opt_f64(9, 0.0)];
        let yaw_default = if values[9].is_finite() {
            values[9]
        } else {
            0.0
        };
        let (yaw_nom, winch) = (opt_f64(10, yaw_default), opt_f64(11, 0.0));
        let tether_rate = opt_f64(12, 0.0);
        let seqs = [opt_u64(0, summary.rows), opt_u64(1, summary.rows)];
        let (nominal_stamp, flags) = (opt_u64(2, stamp_ns), opt_u64(6, 0));
        let optional_ok = rates.iter().chain(&accel).all(Option::is_some)
            && yaw_nom.is_some()
            && winch.is_some()
            && tether_rate.is_some()
            && seqs.iter().all(Option::is_some)
            && nominal_stamp.is_some()
            && flags.is_some_and(|f| f <= u64::from(u32::MAX));
        if parsed_all && !optional_ok {
            summary.unparsable_rows += 1;
        }
        let nan_if_bad = |x: Option<f64>| {
            if optional_ok {
                x.unwrap_or(f64::NAN)
            } else {
                f64::NAN
            }
        };
        let state = VehicleState {
            seq: seqs[0].unwrap_or(summary.rows),
            stamp_ns,
            flags: flags.unwrap_or(0) as u32,
            position_m: [values[1], values[2], values[3]],
            velocity_mps: [values[4], values[5], values[6]],
            attitude_rad: [values[7], values[8], values[9]],
            body_rates_radps: rates.map(nan_if_bad),
            tether_length_m: values[10],
            tether_tension_n: values[11],
            accel_mps2: accel.map(|a| a.unwrap_or(0.0)),
            tether_rate_mps: nan_if_bad(tether_rate),
            ..VehicleState::default()
        };
        let nominal = NominalCommand {
            seq: seqs[1].unwrap_or(summary.rows),
            stamp_ns: nominal_stamp.unwrap_or(stamp_ns),
            accel_mps2: [values[12], values[13], values[14]],
            yaw_rad: nan_if_bad(yaw_nom),
            winch_torque_nm: nan_if_bad(winch),
            ..NominalCommand::default()
        };
        let out = filter.filter(&state, &nominal);
        let status = out.status().unwrap_or(CommandStatus::Fallback);
        summary.fallback_rows += u64::from(status == CommandStatus::Fallback);
        let fields = output_fields(&out);
        if is_recording {
            summary.recorded_rows += 1;
            // Every answer column but the timing (`solve_ns`) and the diagnostics that follow
            // from the same bits; text equality is bit equality for shortest round-trip floats.
            let compared = [0, 1, 2, 3, 4, 7, 8, 9];
            let same = compared.iter().all(|&k| {
                let recorded = recorded[k].and_then(|i| record.get(i)).unwrap_or("");
                match (recorded.parse::<f64>(), fields[k].parse::<f64>()) {
                    (Ok(a), Ok(b)) => a.to_bits() == b.to_bits(),
                    _ => recorded == fields[k],
                }
            });
            if !same {
                summary.differing_rows += 1;
                summary.first_difference.get_or_insert(summary.rows);
            }
        }
        let mut row: Vec<&str> = keep.iter().map(|&i| record.get(i).unwrap_or("")).collect();
        row.extend(fields.iter().map(String::as_str));
        writer.write_record(&row)?;
    }
    writer.flush()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FilterConfig;

    #[test]
    fn bad_rows_are_kept_as_fallbacks() {
        let input = "\
stamp_ns,px_m,py_m,pz_m,vx_mps,vy_mps,vz_mps,roll_rad,pitch_rad,yaw_rad,tether_length_m,tether_tension_n,ax_nom_mps2,ay_nom_mps2,az_nom_mps2,note
1,1,0,5,0,0,0,0,0,0,5,0,0.5,0,0,ok
2,12.0,0,2,0.5,0,0,0,0,0,12,0,5,0,0,outward
3,NaN,0,5,0,0,0,0,0,0,5,0,0,0,0,nan
4,1,0,5,0,0,0,0,0,0,5,0,inf,0,0,inf
5,garbage,0,5
6,1,0,5,0,0,0,0,0,0,-2,0,0,0,0,negative
";
        let mut filter = SafetyFilter::new(FilterConfig::default()).unwrap();
        let mut out = Vec::new();
        let summary = replay(&mut filter, input.as_bytes(), &mut out).unwrap();
        assert_eq!(summary.rows, 6);
        assert_eq!(summary.unparsable_rows, 1);
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 7, "{text}");
        assert!(
            lines[0]
                .ends_with("note,ax_mps2,ay_mps2,az_mps2,status,reason,tether_barrier,solve_ns,flags,yaw_cmd_rad,winch_torque_nm,dx_mps2,dy_mps2,dz_mps2,observer_error_mps2")
        );
        assert!(lines[1].contains(",ok,") && lines[1].contains("passthrough,none"));
        assert!(lines[2].contains("modified,none"));
        assert!(lines[3].contains("fallback,non-finite-state"));
        assert!(lines[4].contains("fallback,non-finite-nominal"));
        assert!(
            lines[5].starts_with("5,garbage,0,5,")
                && lines[5].contains("fallback,non-finite-state")
        );
        assert!(lines[6].contains("fallback,negative-tether-length"));
    }

    #[test]
    fn missing_column_is_a_clear_error() {
        let mut filter = SafetyFilter::new(FilterConfig::default()).unwrap();
        let err = replay(&mut filter, "stamp_ns,px_m\n1,2\n".as_bytes(), Vec::new()).unwrap_err();
        assert!(err.to_string().contains("py_m"), "{err}");
    }

    /// Rows written with `tick_fields` replay to the same answers, bit for bit; a changed bit
    /// in a recorded answer is found.
    #[test]
    fn a_recording_replays_bit_for_bit_and_a_changed_bit_is_found() {
        let cfg = FilterConfig::default();
        let mut live = SafetyFilter::new(cfg.clone()).unwrap();
        let mut header: Vec<&str> = tick_columns().collect();
        header.push("t_s");
        let mut text = header.join(",") + "\n";
        for k in 0..400u64 {
            let t = k as f64 * 1e-3;
            let state = VehicleState {
                seq: k + 1,
                stamp_ns: 1_000_000_000 + k * 1_000_000,
                position_m: [11.0 + 0.8 * t, 0.3, 2.0],
                velocity_mps: [0.8, 0.0, 0.1 * (t * 7.0).sin()],
                attitude_rad: [0.01, -0.02, 0.3],
                body_rates_radps: [0.1, 0.0, -0.05],
                tether_length_m: 11.5,
                tether_tension_n: 0.4,
                ..VehicleState::default()
            };
            let nominal = NominalCommand {
                seq: k + 1,
                stamp_ns: state.stamp_ns,
                accel_mps2: [3.0, 0.1, 0.2],
                yaw_rad: 0.3,
                winch_torque_nm: 0.01,
                ..NominalCommand::default()
            };
            let out = live.filter(&state, &nominal);
            let mut row = tick_fields(&state, &nominal, &out);
            row.push(t.to_string());
            text += &(row.join(",") + "\n");
        }
        let mut replayed = SafetyFilter::new(cfg.clone()).unwrap();
        let mut out = Vec::new();
        let summary = replay(&mut replayed, text.as_bytes(), &mut out).unwrap();
        assert_eq!(summary.rows, 400);
        assert_eq!(summary.recorded_rows, 400);
        assert!(summary.fallback_rows < 400 && summary.unparsable_rows == 0);
        assert_eq!(summary.differing_rows, 0, "{summary:?}");
        // The answer columns are rewritten, not duplicated; extra columns pass through.
        let out = String::from_utf8(out).unwrap();
        let first = out.lines().next().unwrap();
        assert_eq!(first.matches("ax_mps2").count(), 1, "{first}");
        assert!(first.contains(",t_s,"), "{first}");

        // Flip the last bit of one recorded acceleration: the replay finds that row.
        let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
        let ax = header.iter().position(|h| *h == "ax_mps2").unwrap();
        let mut fields: Vec<String> = lines[200].split(',').map(str::to_owned).collect();
        let v: f64 = fields[ax].parse().unwrap();
        fields[ax] = f64::from_bits(v.to_bits() ^ 1).to_string();
        lines[200] = fields.join(",");
        let mut replayed = SafetyFilter::new(cfg).unwrap();
        let summary = replay(&mut replayed, lines.join("\n").as_bytes(), Vec::new()).unwrap();
        assert_eq!(summary.differing_rows, 1);
        assert_eq!(summary.first_difference, Some(200));
    }
}
