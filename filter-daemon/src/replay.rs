//! Offline replay: recorded ticks from CSV through the same filter, one output row per input row.

use crate::SafetyFilter;
use client_sdk::{CommandStatus, FallbackReason, NominalCommand, VehicleState};
use std::io::{Read, Write};

/// Input columns, in the order they fill the state and the nominal command.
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

/// Columns appended to every row.
pub const OUTPUT_COLUMNS: [&str; 7] = [
    "ax_mps2",
    "ay_mps2",
    "az_mps2",
    "status",
    "reason",
    "tether_barrier",
    "solve_ns",
];

/// What a replay did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplaySummary {
    /// Rows read and written.
    pub rows: u64,
    /// Rows whose fields could not all be parsed (they come out as fallbacks).
    pub unparsable_rows: u64,
    /// Fallback rows.
    pub fallback_rows: u64,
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

/// Replays `input` into `output`. A row that cannot be parsed, or holds NaN or Inf, becomes a
/// fallback row with its reason; it is never dropped and never aborts the run.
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
    let mut index = [0usize; INPUT_COLUMNS.len()];
    for (slot, name) in index.iter_mut().zip(INPUT_COLUMNS) {
        *slot = headers
            .iter()
            .position(|h| h == name)
            .ok_or(ReplayError::MissingColumn(name))?;
    }
    let mut writer = csv::WriterBuilder::new().flexible(true).from_writer(output);
    let mut out_header: Vec<&str> = headers.iter().collect();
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
        for (v, &i) in values.iter_mut().zip(&index) {
            match record.get(i).map(str::parse::<f64>) {
                Some(Ok(x)) => *v = x,
                _ => parsed_all = false,
            }
        }
        summary.unparsable_rows += u64::from(!parsed_all);
        let stamp_ns = if values[0].is_finite() && values[0] >= 0.0 {
            values[0] as u64
        } else {
            0
        };
        let state = VehicleState {
            seq: summary.rows,
            stamp_ns,
            position_m: [values[1], values[2], values[3]],
            velocity_mps: [values[4], values[5], values[6]],
            attitude_rad: [values[7], values[8], values[9]],
            body_rates_radps: [0.0; 3],
            tether_length_m: values[10],
            tether_tension_n: values[11],
            ..VehicleState::default()
        };
        let nominal = NominalCommand {
            seq: summary.rows,
            stamp_ns,
            accel_mps2: [values[12], values[13], values[14]],
            yaw_rad: if values[9].is_finite() {
                values[9]
            } else {
                0.0
            },
            ..NominalCommand::default()
        };
        let out = filter.filter(&state, &nominal);
        let status = out.status().unwrap_or(CommandStatus::Fallback);
        summary.fallback_rows += u64::from(status == CommandStatus::Fallback);
        let reason = out.reason().unwrap_or(FallbackReason::SolverFailure);
        let mut row: Vec<String> = record.iter().map(str::to_owned).collect();
        row.resize(headers.len(), String::new());
        row.extend([
            out.accel_mps2[0].to_string(),
            out.accel_mps2[1].to_string(),
            out.accel_mps2[2].to_string(),
            status.as_str().to_owned(),
            reason.as_str().to_owned(),
            out.tether_barrier_m2.to_string(),
            out.solve_ns.to_string(),
        ]);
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
                .ends_with("note,ax_mps2,ay_mps2,az_mps2,status,reason,tether_barrier,solve_ns")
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
}
