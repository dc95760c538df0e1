//! `report.json`, `report.md`, the percentile plot and the interval log.

use hdrhistogram::Histogram;
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

/// One configuration's result.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Configuration or peer name.
    pub name: String,
    /// Loop mode or transport.
    pub mode: String,
    /// Background load on.
    pub load: bool,
    /// Vehicles served.
    pub vehicles: usize,
    /// Tick rate, Hz (0: free-running).
    pub rate_hz: f64,
    /// Measured ticks.
    pub ticks: u64,
    /// Median, µs.
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th, µs.
    pub p999_us: f64,
    /// 99.99th, µs.
    pub p9999_us: f64,
    /// Largest, µs.
    pub max_us: f64,
    /// CPU of the serving process over the measurement, % of one core.
    pub cpu_percent: Option<f64>,
    /// CPU of the client's thread over the measurement, % of one core.
    pub client_cpu_percent: Option<f64>,
    /// Heap allocations per tick on the serving side in steady state.
    pub allocs_per_tick: Option<f64>,
    /// Remarks.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub note: String,
}

impl Row {
    /// A row from a histogram in ns.
    #[allow(clippy::too_many_arguments)]
    pub fn from_histogram(
        name: &str,
        mode: &str,
        load: bool,
        vehicles: usize,
        rate_hz: f64,
        h: &Histogram<u64>,
        cpu_percent: Option<f64>,
        allocs_per_tick: Option<f64>,
    ) -> Self {
        let us = |ns: u64| ns as f64 / 1000.0;
        Self {
            name: name.into(),
            mode: mode.into(),
            load,
            vehicles,
            rate_hz,
            ticks: h.len(),
            p50_us: us(h.value_at_quantile(0.5)),
            p99_us: us(h.value_at_quantile(0.99)),
            p999_us: us(h.value_at_quantile(0.999)),
            p9999_us: us(h.value_at_quantile(0.9999)),
            max_us: us(h.max()),
            cpu_percent,
            client_cpu_percent: None,
            allocs_per_tick,
            note: String::new(),
        }
    }
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".into(), |x| format!("{x:.digits$}"))
}

/// The rows as a Markdown table.
pub fn markdown(rows: &[Row]) -> String {
    let mut s = String::from(
        "| name | mode | load | vehicles | rate | ticks | p50 µs | p99 µs | p99.9 µs | p99.99 µs | max µs | daemon CPU % | client CPU % | allocs/tick |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let rate = if r.rate_hz > 0.0 {
            format!("{} Hz", r.rate_hz)
        } else {
            "free".into()
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {rate} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {} | {} | {} |\n",
            r.name, r.mode, if r.load { "on" } else { "off" }, r.vehicles, r.ticks, r.p50_us, r.p99_us, r.p999_us,
            r.p9999_us, r.max_us, opt(r.cpu_percent, 1), opt(r.client_cpu_percent, 1), opt(r.allocs_per_tick, 2)
        ));
    }
    s
}

/// Percentile-distribution plot of the given histograms (µs, log scale).
pub fn percentile_plot(path: &Path, series: &[(String, Histogram<u64>)]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let max_us = series
        .iter()
        .map(|(_, h)| h.max() as f64 / 1000.0)
        .fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "round-trip latency distribution (x: 1 = p90, 2 = p99, 3 = p99.9, 4 = p99.99)",
            ("sans-serif", 18),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..4.5f64, (0.1..max_us * 1.2).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("-log10(1 - quantile)")
        .y_desc("latency [µs]")
        .draw()?;
    for (i, (name, h)) in series.iter().enumerate() {
        let color = plant_sim::palette::series(i);
        let points: Vec<(f64, f64)> = (0..=90)
            .map(|k| {
                let x = k as f64 * 0.05;
                let q = 1.0 - 10f64.powf(-x);
                (x, (h.value_at_quantile(q) as f64 / 1000.0).max(0.1))
            })
            .collect();
        chart
            .draw_series(LineSeries::new(
                points,
                ShapeStyle::from(&color).stroke_width(2),
            ))?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

/// Writes every histogram to an HdrHistogram interval log, one tagged interval each.
pub fn interval_log(path: &Path, series: &[(String, Histogram<u64>)]) -> anyhow::Result<()> {
    use hdrhistogram::serialization::V2DeflateSerializer;
    use hdrhistogram::serialization::interval_log::{IntervalLogWriterBuilder, Tag};
    let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
    let mut serializer = V2DeflateSerializer::new();
    let mut log = IntervalLogWriterBuilder::new()
        .add_comment("leash-bench round-trip latency, ns; one interval per configuration")
        .with_start_time(std::time::SystemTime::now())
        .begin_log_with(&mut out, &mut serializer)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    for (i, (name, h)) in series.iter().enumerate() {
        let tag: String = name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '-' || c == '.' {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        log.write_histogram(
            h,
            std::time::Duration::from_secs(i as u64),
            std::time::Duration::from_secs(1),
            Tag::new(&tag),
        )
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    Ok(())
}

const RATE_MODES: [&str; 3] = ["event", "hybrid", "spin"];

fn rate_rows<'a>(rows: &'a [Row], mode: &'a str, load: bool) -> impl Iterator<Item = &'a Row> {
    rows.iter().filter(move |r| {
        r.mode == mode
            && r.load == load
            && r.vehicles == 1
            && r.rate_hz > 0.0
            && r.rate_hz <= 1000.0
    })
}

/// The fixed-rate rows side by side: p50 / p99 / p99.9 / max and the daemon's and the client's
/// CPU per mode and rate.
pub fn rate_table(rows: &[Row]) -> String {
    let mut s = String::from(
        "| load | rate | mode | ticks | p50 µs | p99 µs | p99.9 µs | max µs | daemon CPU % | client CPU % | hybrid wait |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for load in [false, true] {
        for rate in [50.0, 100.0, 250.0, 500.0, 1000.0] {
            for mode in RATE_MODES {
                if let Some(r) = rate_rows(rows, mode, load).find(|r| r.rate_hz == rate) {
                    s.push_str(&format!(
                        "| {} | {rate} Hz | {mode} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} | {} |\n",
                        if load { "on" } else { "off" },
                        r.ticks,
                        r.p50_us,
                        r.p99_us,
                        r.p999_us,
                        r.max_us,
                        opt(r.cpu_percent, 1),
                        opt(r.client_cpu_percent, 1),
                        r.note
                    ));
                }
            }
        }
    }
    s
}

/// The floors for the wait modes, each met or missed and by how much.
pub fn wait_floors(rows: &[Row]) -> String {
    let find = |n: &str| rows.iter().find(|r| r.name == n);
    let mut s = String::new();
    let verdict = |ok: bool| if ok { "met" } else { "MISSED" };
    match (find("hybrid-1000Hz"), find("spin-1000Hz")) {
        (Some(h), Some(sp)) => {
            let cpu = h.cpu_percent.unwrap_or(f64::NAN);
            let abs = h.p99_us <= 25.0 && cpu <= 5.0;
            let rel = h.p99_us <= 2.5 * sp.p99_us && cpu <= 5.0;
            s.push_str(&format!(
                "- hybrid at 1 kHz: p99 {:.1} µs (≤ 25) with daemon CPU {cpu:.1} % (≤ 5), or p99 ≤ 2.5 × spin's {:.1} µs = {:.1} µs: {}\n",
                h.p99_us,
                sp.p99_us,
                2.5 * sp.p99_us,
                verdict(abs || rel)
            ));
        }
        _ => s.push_str("- hybrid at 1 kHz: not measured\n"),
    }
    match find("hybrid-100Hz") {
        Some(h) => s.push_str(&format!(
            "- hybrid at 100 Hz: p99 {:.1} µs against ≤ 30: {}\n",
            h.p99_us,
            verdict(h.p99_us <= 30.0)
        )),
        None => s.push_str("- hybrid at 100 Hz: not measured\n"),
    }
    match (find("spin"), find("raw-iceoryx2-spin")) {
        (Some(sp), Some(raw)) => s.push_str(&format!(
            "- spin (free-running): p99 {:.2} µs against ≤ 5: {}; p50 {:.2} µs against the raw iceoryx2 busy-poll round trip's {:.2} µs + 1.5 = {:.2}: {}\n",
            sp.p99_us,
            verdict(sp.p99_us <= 5.0),
            sp.p50_us,
            raw.p50_us,
            raw.p50_us + 1.5,
            verdict(sp.p50_us <= raw.p50_us + 1.5)
        )),
        _ => s.push_str("- spin: not measured\n"),
    }
    s
}

/// p99 and the daemon's CPU against the rate, per mode, without and with load.
pub fn rate_plot(path: &Path, rows: &[Row]) -> anyhow::Result<()> {
    let root = SVGBackend::new(path, (1100, 480)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(550);
    let max_p99 = rows
        .iter()
        .filter(|r| r.rate_hz > 0.0 && r.rate_hz <= 1000.0)
        .map(|r| r.p99_us)
        .fold(10.0, f64::max);
    let x = (40.0f64..1300.0).log_scale();
    let mut p99 = ChartBuilder::on(&left)
        .caption("round-trip p99 against rate", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x.clone(), (1.0..max_p99 * 1.5).log_scale())?;
    p99.configure_mesh()
        .x_desc("rate [Hz]")
        .y_desc("p99 [µs]")
        .draw()?;
    let mut cpu = ChartBuilder::on(&right)
        .caption("daemon CPU against rate", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(36)
        .y_label_area_size(56)
        .build_cartesian_2d(x, 0.0..105.0f64)?;
    cpu.configure_mesh()
        .x_desc("rate [Hz]")
        .y_desc("% of a core")
        .draw()?;
    for (i, mode) in RATE_MODES.iter().enumerate() {
        for load in [false, true] {
            let color = plant_sim::palette::series(i);
            let style = ShapeStyle::from(&color).stroke_width(if load { 1 } else { 3 });
            let label = format!("{mode}{}", if load { " + load" } else { "" });
            let pts: Vec<_> = rate_rows(rows, mode, load)
                .map(|r| (r.rate_hz, r.p99_us))
                .collect();
            p99.draw_series(LineSeries::new(pts, style))?
                .label(label.clone())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], style));
            let pts: Vec<_> = rate_rows(rows, mode, load)
                .filter_map(|r| r.cpu_percent.map(|c| (r.rate_hz, c)))
                .collect();
            cpu.draw_series(LineSeries::new(pts, style))?;
        }
    }
    p99.configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}
