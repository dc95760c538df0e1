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
        "| name | mode | load | vehicles | rate | ticks | p50 µs | p99 µs | p99.9 µs | p99.99 µs | max µs | CPU % | allocs/tick |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let rate = if r.rate_hz > 0.0 {
            format!("{} Hz", r.rate_hz)
        } else {
            "free".into()
        };
        s.push_str(&format!(
            "| {} | {} | {} | {} | {rate} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {} | {} |\n",
            r.name, r.mode, if r.load { "on" } else { "off" }, r.vehicles, r.ticks, r.p50_us, r.p99_us, r.p999_us,
            r.p9999_us, r.max_us, opt(r.cpu_percent, 1), opt(r.allocs_per_tick, 2)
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
