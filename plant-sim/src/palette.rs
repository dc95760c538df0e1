//! The colours of every Leash plot (plant-sim's figures, the sweep's heat maps, the benchmark
//! report): one palette, so that the same series looks the same everywhere.

use plotters::style::RGBColor;

/// Series colours, in order (the Tableau 10 hues).
pub const SERIES: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(90, 90, 90),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
];

/// The colour of series `i`, cycling.
pub fn series(i: usize) -> RGBColor {
    SERIES[i % SERIES.len()]
}

/// A heat-map colour for `t` in 0..=1 (blue-green at 0, red at 1); out of range is clamped.
pub fn heat(t: f64) -> RGBColor {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    RGBColor(
        (40.0 + 215.0 * t) as u8,
        (90.0 + 100.0 * (1.0 - t)) as u8,
        (200.0 * (1.0 - t)) as u8,
    )
}
