//! `adsim demo`: the README's main job on the committed sample run.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::util::Adsim;

/// The bar for the street run: calibration makes the heading error at least 5× smaller.
const MIN_HEADING_IMPROVEMENT: f64 = 5.0;

#[test]
fn demo_calibrates_the_sample_run_and_fixes_the_heading() {
    let out = Adsim::new(["demo"]).ok();
    for needle in ["Table 1", "Table 2", "bias x", "uncalibrated", "calibrated"] {
        assert!(out.contains(needle), "demo output lacks {needle:?}:\n{out}");
    }
    let ratio: f64 = out
        .lines()
        .find_map(|l| {
            let rest = l.trim().strip_prefix("heading rms: calibrated is ")?;
            rest.split('x').next()?.trim().parse().ok()
        })
        .unwrap_or_else(|| panic!("no heading rms ratio in the demo output:\n{out}"));
    assert!(
        ratio >= MIN_HEADING_IMPROVEMENT,
        "calibrated heading only {ratio}x better:\n{out}"
    );
    // QUEST raw, QUEST calibrated and the gyro-aided filter side by side against the truth.
    let table: Vec<&str> = out
        .lines()
        .skip_while(|l| !l.starts_with("== 3. QUEST raw, QUEST calibrated and filtered"))
        .collect();
    assert!(table.len() >= 6, "no side-by-side table:\n{out}");
    assert_eq!(
        table[1].split_whitespace().collect::<Vec<_>>(),
        [
            "rms", "error", "(deg)", "QUEST", "raw", "QUEST", "cal", "filtered"
        ]
    );
    let total: Vec<f64> = table[5]
        .split_whitespace()
        .skip(1)
        .map(|w| w.parse().unwrap())
        .collect();
    assert!(
        table[5].trim_start().starts_with("total") && total.len() == 3,
        "{out}"
    );
    // Calibration is what matters on the slow street run; the filter keeps its accuracy.
    assert!(
        total[1] < total[0] / 5.0 && total[2] < total[0] / 5.0,
        "{out}"
    );
}
