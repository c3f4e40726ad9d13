//! `adsim demo`: the README's main job on the committed sample run.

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
}
